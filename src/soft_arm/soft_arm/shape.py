"""Shape metrics: the arm's backbone and tip frame against the reference strain field integrated
from the clamped base (DESIGN.md section 5, metric 2), and the off-axis strain errors (metric 3).

Pure numpy, no ROS. Conventions are the plant's (DESIGN.md section 2): the base is clamped at
p(0) = 0 with R(0) = I, the undeformed arm along global +z, and along the arc length s
p' = R v, R' = R [u]x with the strains v (1) and u (1/m) in the local frame. Rotations map local
to global; quaternions are (w, x, y, z), as the simulator reports them.

The reference curve. p and R together form g = [[R, p], [0, 1]] in SE(3) with g' = g X(s),
X = [[[u]x, v], [0, 0]]: a linear ODE on a Lie group, so we integrate it with the 4th-order
Magnus method on two Gauss-Legendre points per sub-step and the closed-form SE(3) exponential.
Every step is an exact rigid motion (R stays a rotation to rounding) and the strain field is
sampled only *inside* the sub-steps, so a field that jumps at a node (bending, at s = L/2) is
integrated piecewise without any special case. A field that is constant (or, for the rotation,
of fixed direction and linear in s) over a sub-step is integrated exactly.
"""
from __future__ import annotations

import math

import numpy as np

COMPONENTS: tuple[str, ...] = ("vx", "vy", "vz", "ux", "uy", "uz")

#: Gauss-Legendre nodes on [0, 1] and the Magnus commutator weight (sqrt(3)/12).
_GAUSS = (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0)
_MAGNUS_C = math.sqrt(3.0) / 12.0
#: Time samples integrated at once (bounds the working memory to a few tens of MB).
_TIME_CHUNK = 32


def _cross(a, b) -> np.ndarray:
    """a x b over the *first* axis (3, ...): components first keeps the arithmetic contiguous."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _se3_exp(nu: np.ndarray, om: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """exp of the twist [[[om]x, nu], [0, 0]] for nu, om of shape (3, ...): rotation
    (..., 3, 3) and translation (..., 3).

    R = I + a [om]x + b [om]x^2, translation = (I + b [om]x + c [om]x^2) nu, with
    a = sin(th)/th, b = (1 - cos th)/th^2, c = (th - sin th)/th^3 (series for small th).
    """
    x, y, z = om
    theta2 = x * x + y * y + z * z
    theta = np.sqrt(theta2)
    small = theta < 1e-2
    ts = np.where(small, 1.0, theta)  # safe divisor; the series covers the small angles
    a = np.where(small, 1 - theta2 / 6 * (1 - theta2 / 20), np.sin(ts) / ts)
    b = np.where(small, 0.5 - theta2 / 24 * (1 - theta2 / 30), (1 - np.cos(ts)) / ts**2)
    c = np.where(small, 1 / 6 - theta2 / 120 * (1 - theta2 / 42), (ts - np.sin(ts)) / ts**3)
    # [om]x^2 = om om^T - th^2 I
    diag = 1 - b * theta2
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    rot = np.stack([diag + b * x * x, bxy - az, bxz + ay,
                    bxy + az, diag + b * y * y, byz - ax,
                    bxz - ay, byz + ax, diag + b * z * z], -1)
    om_nu = _cross(om, nu)
    trans = nu + b * om_nu + c * _cross(om, om_nu)
    return rot.reshape(rot.shape[:-1] + (3, 3)), np.moveaxis(trans, 0, -1)


def reference_backbone(scenario, times, substeps: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The reference backbone: the reference strain field integrated from the clamped base.

    scenario: anything with ``.arm`` (length L in m, n_nodes N, ds = L/N) and
    ``.strain_field(t, s)`` returning [vx, vy, vz, ux, uy, uz] (1, 1/m) of shape (T, M, 6) for
    times (T,) s and arc lengths (M,) m (reference_gen.scenarios.Scenario). The field may jump at
    sub-step boundaries (e.g. at a node), never inside a sub-step.
    times: (T,) s (a scalar counts as T = 1). substeps: Magnus steps per node interval (>= 1).

    Returns positions (T, N+1, 3) m and rotations (T, N+1, 3, 3) (local -> global) at the nodes
    s = j ds, j = 0..N. Global error O((ds/substeps)^4).
    """
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    times = np.atleast_1d(np.asarray(times, dtype=float))
    if times.ndim != 1 or times.size == 0 or not np.all(np.isfinite(times)):
        raise ValueError(f"times must be a non-empty finite 1-D array, got shape {times.shape}")
    n = int(scenario.arm.n_nodes)
    h = float(scenario.arm.length) / (n * substeps)
    steps = np.arange(n * substeps, dtype=float)
    s_gauss = np.concatenate([(steps + _GAUSS[0]) * h, (steps + _GAUSS[1]) * h])
    positions = np.empty((times.size, n + 1, 3))
    rotations = np.empty((times.size, n + 1, 3, 3))
    for start in range(0, times.size, _TIME_CHUNK):
        chunk = slice(start, start + _TIME_CHUNK)
        positions[chunk], rotations[chunk] = _integrate(
            scenario, times[chunk], s_gauss, h, n, substeps)
    return positions, rotations


def _integrate(scenario, times, s_gauss, h, n, substeps):
    field = np.asarray(scenario.strain_field(times, s_gauss), dtype=float)
    m = n * substeps
    if field.shape != (times.size, 2 * m, 6) or not np.all(np.isfinite(field)):
        raise ValueError(f"strain_field must return finite values of shape "
                         f"{(times.size, 2 * m, 6)}, got {field.shape}")
    f = np.moveaxis(field, -1, 0)
    v1, u1, v2, u2 = f[:3, :, :m], f[3:, :, :m], f[:3, :, m:], f[3:, :, m:]
    # 4th-order Magnus for g' = g X: Omega = h/2 (X1 + X2) + sqrt(3)/12 h^2 [X1, X2].
    om = 0.5 * h * (u1 + u2) + _MAGNUS_C * h**2 * _cross(u1, u2)
    nu = 0.5 * h * (v1 + v2) + _MAGNUS_C * h**2 * (_cross(u1, v2) - _cross(u2, v1))
    rot, trans = _se3_exp(nu, om)
    # Compose the sub-steps of each node interval (vectorized over intervals), then the intervals.
    rot = rot.reshape(times.size, n, substeps, 3, 3)
    trans = trans.reshape(times.size, n, substeps, 3)
    r_int, p_int = rot[:, :, 0], trans[:, :, 0]
    for k in range(1, substeps):
        p_int = p_int + np.einsum("...ij,...j->...i", r_int, trans[:, :, k])
        r_int = r_int @ rot[:, :, k]
    positions = np.zeros((times.size, n + 1, 3))
    rotations = np.empty((times.size, n + 1, 3, 3))
    rotations[:, 0] = np.eye(3)
    for j in range(n):
        positions[:, j + 1] = positions[:, j] + np.einsum(
            "tij,tj->ti", rotations[:, j], p_int[:, j])
        rotations[:, j + 1] = rotations[:, j] @ r_int[:, j]
    return positions, rotations


def rotations_from_quaternions(q) -> np.ndarray:
    """Quaternions (..., 4) (w, x, y, z; local -> global; normalized here) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0.0):
        raise ValueError("quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def rotation_angle(rotations) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) of rotation matrices (..., 3, 3).

    atan2(|axial part|, (trace - 1)/2) = atan2(sin, cos): accurate to rounding at every angle,
    where arccos alone loses half the digits near 0 and arcsin near pi.
    """
    r = np.asarray(rotations, dtype=float)
    axial = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                      r[..., 1, 0] - r[..., 0, 1]], -1)
    sin = 0.5 * np.linalg.norm(axial, axis=-1)
    cos = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(sin, cos)


def _as_rotations(r, name: str, t: int) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    if r.shape == (t, 4):
        return rotations_from_quaternions(r)
    if r.shape != (t, 3, 3):
        raise ValueError(f"{name} must be ({t}, 3, 3) rotations or ({t}, 4) quaternions "
                         f"(w, x, y, z), got {r.shape}")
    return r


def shape_errors(positions, rotations_tip, ref_positions, ref_rotations_tip,
                 length: float) -> dict:
    """Backbone and tip errors of the arm against the reference backbone.

    positions, ref_positions: (T, N+1, 3) m, nodes 0..N. rotations_tip, ref_rotations_tip:
    (T, 3, 3) local -> global, or (T, 4) quaternions (w, x, y, z). length: L, m.

    Returns ``backbone_max_error_percent_L`` (max over time and nodes of |p - p_ref| / L, %),
    ``backbone_rms_error_percent_L`` (RMS over time and nodes of the same, %),
    ``tip_position_error_max_mm`` (max over time of |p_tip - p_ref_tip|, mm) and
    ``tip_orientation_error_max_deg`` (max over time of the angle of R_tip^T R_ref_tip, deg).
    """
    p = np.asarray(positions, dtype=float)
    pr = np.asarray(ref_positions, dtype=float)
    if p.ndim != 3 or p.shape[-1] != 3 or p.shape[0] == 0 or p.shape != pr.shape:
        raise ValueError(f"positions and ref_positions must both be (T, N+1, 3), got {p.shape} "
                         f"and {pr.shape}")
    length = float(length)
    if not math.isfinite(length) or length <= 0.0:
        raise ValueError(f"length must be finite and > 0, got {length}")
    t = p.shape[0]
    r = _as_rotations(rotations_tip, "rotations_tip", t)
    rr = _as_rotations(ref_rotations_tip, "ref_rotations_tip", t)
    dist = np.linalg.norm(p - pr, axis=-1)
    angle = rotation_angle(np.swapaxes(r, -1, -2) @ rr)
    return {
        "backbone_max_error_percent_L": float(100.0 * dist.max() / length),
        "backbone_rms_error_percent_L": float(100.0 * math.sqrt(np.mean(dist**2)) / length),
        "tip_position_error_max_mm": float(1e3 * dist[:, -1].max()),
        "tip_orientation_error_max_deg": float(np.degrees(angle.max())),
    }


def off_axis_rms(strain, reference) -> dict:
    """RMS error of every strain component the reference holds constant.

    strain, reference: (T, N, 6) [vx, vy, vz, ux, uy, uz] (1, 1/m) at the controlled nodes.
    A component counts as off-axis when its reference range (max - min over time and nodes) is
    <= 1e-12 max(1, max |reference|). Returns {name: RMS over time and nodes} in the component's
    own units (1 for v, 1/m for u), only for those components.
    """
    x = np.asarray(strain, dtype=float)
    ref = np.asarray(reference, dtype=float)
    if x.ndim != 3 or x.shape[-1] != 6 or x.shape != ref.shape or x.shape[0] == 0:
        raise ValueError(f"strain and reference must both be (T, N, 6), got {x.shape} and "
                         f"{ref.shape}")
    out = {}
    for c, name in enumerate(COMPONENTS):
        span = np.ptp(ref[..., c])
        if span <= 1e-12 * max(1.0, float(np.abs(ref[..., c]).max())):
            out[name] = float(np.sqrt(np.mean((x[..., c] - ref[..., c]) ** 2)))
    return out


def shape_metrics(scenario, times, positions, quaternions, skip_before: float = 0.0,
                  substeps: int = 8) -> dict:
    """shape_errors of a run against ``scenario``'s reference backbone, for times >= skip_before.

    times: (T,) s. positions: (T, N+1, 3) m. quaternions: (T, N+1, 4) of every node or (T, 4) of
    the tip (w, x, y, z; local -> global). skip_before: s (the settling time). Returns the
    shape_errors dict.
    """
    times = np.atleast_1d(np.asarray(times, dtype=float))
    p = np.asarray(positions, dtype=float)
    q = np.asarray(quaternions, dtype=float)
    if q.ndim == 3:
        q = q[:, -1]
    if times.ndim != 1 or p.shape[:1] != times.shape or q.shape[:1] != times.shape:
        raise ValueError(f"times (T,), positions (T, N+1, 3) and quaternions must agree in T, got "
                         f"{times.shape}, {p.shape}, {np.shape(quaternions)}")
    keep = times >= skip_before
    if not np.any(keep):
        raise ValueError(f"no samples at or after skip_before = {skip_before} s "
                         f"(last sample {times.max()} s)")
    ref_p, ref_r = reference_backbone(scenario, times[keep], substeps)
    return shape_errors(p[keep], q[keep], ref_p, ref_r[:, -1], scenario.arm.length)
