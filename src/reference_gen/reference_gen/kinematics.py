"""Exact forward kinematics of per-segment constant strain fields, and their analytic Jacobians.

The planner's parameterization (docs/planner.md): segment k (1..n_segments) covers the arc
lengths s in [s_{k-1}, s_k] (s_k = k * nodes_per_segment * ds, the last one L) and carries one
constant strain x_k = [vx, vy, vz, ux, uy, uz] (1, 1/m) in its local frame. The frame is the
plant's and soft_arm.shape's: base clamped at p(0) = 0 with R(0) = I, the undeformed arm along
global +z, p' = R v and R' = R [u]x along s. Over a segment g = [[R, p], [0, 1]] obeys g' = g X
with X = [[[u]x, v], [0, 0]] constant, so g(s_k) = g(s_{k-1}) exp(l_k X): exact, no quadrature.

Jacobians. With the twist xi = l (v, u) (translation first) and the SE(3) left Jacobian
J_l(xi) (Barfoot, "State Estimation for Robotics", eqs. 7.83-7.86),
exp(xi + d) = exp(J_l(xi) d) exp(xi) to first order: a change dx_k of segment k's strain moves
everything beyond it by the base-frame twist Ad(G_{k-1}) J_l(l_k x_k) l_k dx_k, with G_{k-1}
the pose at s_{k-1}. A point p beyond moves by d_rho + d_phi x p, its frame turns by d_phi.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from arm_interface.description import ArmDescription

#: Undeformed strain x* = (v*, u*) (1, 1/m).
UNDEFORMED = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
#: Below this rotation angle (rad) the closed forms switch to their Taylor series, whose
#: truncation error there is below rounding.
_SMALL_ANGLE = 2e-2


def segment_bounds(arm: ArmDescription) -> np.ndarray:
    """(n_segments + 1,) arc lengths s_k (m) of the segment boundaries, s_0 = 0, the last L."""
    n = arm.n_segments
    bounds = np.arange(n + 1) * (arm.nodes_per_segment * arm.ds)
    bounds[-1] = arm.length
    return bounds


def hat(w: np.ndarray) -> np.ndarray:
    """[w]x of vectors (..., 3): (..., 3, 3), [w]x a = w x a."""
    w = np.asarray(w, dtype=float)
    z = np.zeros(w.shape[:-1])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    return np.stack([np.stack([z, -zz, y], -1), np.stack([zz, z, -x], -1),
                     np.stack([-y, x, z], -1)], -2)


@njit(cache=True)
def _mm(a, b):
    """a @ b of small matrices as plain loops (numba's @ calls BLAS, slow at 3x3 and 6x6)."""
    n, m, p = a.shape[0], a.shape[1], b.shape[1]
    out = np.zeros((n, p))
    for i in range(n):
        for k in range(m):
            aik = a[i, k]
            for j in range(p):
                out[i, j] += aik * b[k, j]
    return out


@njit(cache=True)
def _mv(a, v):
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            out[i] += a[i, k] * v[k]
    return out


@njit(cache=True)
def _exp(rho, phi, with_jac, rot, trans, jac):
    """exp of the twist (rho, phi) (3,) each into rot (3, 3), trans (3,) and, with_jac, its left
    Jacobian jac (6, 6) on (d_rho, d_phi): J_l = [[J, Q], [0, J]] (Barfoot eqs. 7.83-7.86)."""
    theta2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    if theta2 < _SMALL_ANGLE**2:
        a0 = 1 - theta2 / 6 * (1 - theta2 / 20)
        a1 = 0.5 - theta2 / 24 * (1 - theta2 / 30)
        a2 = 1 / 6 - theta2 / 120 * (1 - theta2 / 42)
        a3 = 1 / 24 - theta2 / 720 + theta2 * theta2 / 40320
        a4 = 1 / 120 - theta2 / 2520 + theta2 * theta2 / 120960
    else:
        t = math.sqrt(theta2)
        s, c = math.sin(t), math.cos(t)
        a0 = s / t
        a1 = (1 - c) / theta2
        a2 = (t - s) / (theta2 * t)
        a3 = (theta2 + 2 * c - 2) / (2 * theta2 * theta2)
        a4 = (2 * t - 3 * s + t * c) / (2 * theta2 * theta2 * t)
    P = np.zeros((3, 3))
    P[0, 1], P[0, 2], P[1, 2] = -phi[2], phi[1], -phi[0]
    P[1, 0], P[2, 0], P[2, 1] = phi[2], -phi[1], phi[0]
    P2 = _mm(P, P)
    left = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            rot[i, j] = e + a0 * P[i, j] + a1 * P2[i, j]
            left[i, j] = e + a1 * P[i, j] + a2 * P2[i, j]
    for i in range(3):
        trans[i] = left[i, 0] * rho[0] + left[i, 1] * rho[1] + left[i, 2] * rho[2]
    if not with_jac:
        return
    H = np.zeros((3, 3))
    H[0, 1], H[0, 2], H[1, 2] = -rho[2], rho[1], -rho[0]
    H[1, 0], H[2, 0], H[2, 1] = rho[2], -rho[1], rho[0]
    PH, HP = _mm(P, H), _mm(H, P)
    PHP = _mm(PH, P)
    q = (0.5 * H + a2 * (PH + HP + PHP) + a3 * (_mm(P, PH) + _mm(HP, P) - 3.0 * PHP)
         + a4 * (_mm(PHP, P) + _mm(P, PHP)))
    jac[:, :] = 0.0
    jac[:3, :3] = left
    jac[3:, 3:] = left
    jac[:3, 3:] = q


@njit(cache=True)
def _adjoint_into(rotation, position, ad):
    """Ad of the pose (rotation, position) on twists (rho, phi): [[R, [p]x R], [0, R]]."""
    ad[:, :] = 0.0
    ad[:3, :3] = rotation
    ad[3:, 3:] = rotation
    px = np.zeros((3, 3))
    px[0, 1], px[0, 2], px[1, 2] = -position[2], position[1], -position[0]
    px[1, 0], px[2, 0], px[2, 1] = position[2], -position[1], position[0]
    ad[:3, 3:] = _mm(px, rotation)


@njit(cache=True)
def _chain(lengths, x, with_jac, positions, rotations, twists):
    """Boundary poses of per-segment constant strains x (n, 6) and (with_jac) each segment's
    base-frame twists (n, 6, 6) per unit strain (module docstring)."""
    n = x.shape[0]
    rot = np.empty((3, 3))
    trans = np.empty(3)
    jac = np.empty((6, 6))
    ad = np.empty((6, 6))
    positions[0, :] = 0.0
    rotations[0] = np.eye(3)
    for k in range(n):
        rho = lengths[k] * x[k, :3]
        phi = lengths[k] * x[k, 3:]
        _exp(rho, phi, with_jac, rot, trans, jac)
        if with_jac:
            _adjoint_into(rotations[k], positions[k], ad)
            twists[k] = _mm(ad, jac) * lengths[k]
        positions[k + 1] = positions[k] + _mv(rotations[k], trans)
        rotations[k + 1] = _mm(rotations[k], rot)


@njit(cache=True)
def _points(lengths, x, seg, sigma, positions, rotations, twists, with_jac, points, frames,
            jac_out):
    """Points and frames at (segment seg, arc length sigma into it) (M,), and (with_jac) their
    position Jacobians jac_out (M, 3, 6 n)."""
    rot = np.empty((3, 3))
    trans = np.empty(3)
    jac = np.empty((6, 6))
    ad = np.empty((6, 6))
    for i in range(seg.size):
        k = seg[i]
        rho = sigma[i] * x[k, :3]
        phi = sigma[i] * x[k, 3:]
        _exp(rho, phi, with_jac, rot, trans, jac)
        points[i] = positions[k] + _mv(rotations[k], trans)
        frames[i] = _mm(rotations[k], rot)
        if not with_jac:
            continue
        jac_out[i, :, :] = 0.0
        p = points[i]
        for j in range(k + 1):
            if j < k:
                tw = twists[j]
            else:
                _adjoint_into(rotations[k], positions[k], ad)
                tw = _mm(ad, jac) * sigma[i]
            for c in range(6):  # d p = d_rho + d_phi x p
                jac_out[i, 0, 6 * j + c] = tw[0, c] + tw[4, c] * p[2] - tw[5, c] * p[1]
                jac_out[i, 1, 6 * j + c] = tw[1, c] + tw[5, c] * p[0] - tw[3, c] * p[2]
                jac_out[i, 2, 6 * j + c] = tw[2, c] + tw[3, c] * p[1] - tw[4, c] * p[0]


def _check(arm: ArmDescription, segment_strains) -> np.ndarray:
    x = np.asarray(segment_strains, dtype=float)
    if x.shape != (arm.n_segments, 6):
        raise ValueError(f"segment_strains must be ({arm.n_segments}, 6) [vx vy vz ux uy uz], "
                         f"got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("segment_strains must be finite")
    return np.ascontiguousarray(x)


def _run_chain(arm: ArmDescription, x: np.ndarray, with_jac: bool):
    n = arm.n_segments
    positions = np.empty((n + 1, 3))
    rotations = np.empty((n + 1, 3, 3))
    twists = np.empty((n, 6, 6))
    _chain(segment_lengths(arm), x, with_jac, positions, rotations, twists)
    return positions, rotations, twists


def segment_lengths(arm: ArmDescription) -> np.ndarray:
    """(n_segments,) segment lengths l_k = s_k - s_{k-1}, m."""
    return np.diff(segment_bounds(arm))


def forward(arm: ArmDescription, segment_strains) -> tuple[np.ndarray, np.ndarray]:
    """Pose at every segment boundary s_0 = 0 .. s_n = L of per-segment constant strains.

    segment_strains: (n_segments, 6) [vx vy vz ux uy uz] (1, 1/m). Returns positions
    (n_segments + 1, 3) m and rotations (n_segments + 1, 3, 3) (local -> base frame).
    """
    positions, rotations, _ = _run_chain(arm, _check(arm, segment_strains), False)
    return positions, rotations


def _locate(bounds: np.ndarray, s: np.ndarray):
    """Segment index (0-based) of each s and the arc length sigma (m) into it; s_k belongs to
    segment k (its end), as node k*nodes_per_segment belongs to segment k."""
    k = np.clip(np.searchsorted(bounds, s, side="left") - 1, 0, len(bounds) - 2)
    return k, s - bounds[k]


def _arc_lengths(arm: ArmDescription, s) -> np.ndarray:
    s = np.atleast_1d(np.asarray(s, dtype=float))
    if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < 0) or np.any(
            s > arm.length * (1 + 1e-12)):
        raise ValueError(f"s must be a 1-D array of arc lengths in [0, L = {arm.length}] m")
    return s


def _run_points(arm, segment_strains, s, with_jac):
    x = _check(arm, segment_strains)
    s = _arc_lengths(arm, s)
    positions, rotations, twists = _run_chain(arm, x, with_jac)
    seg, sigma = _locate(segment_bounds(arm), s)
    points = np.empty((s.size, 3))
    frames = np.empty((s.size, 3, 3))
    jac = np.empty((s.size, 3, 6 * arm.n_segments) if with_jac else (0, 3, 0))
    _points(segment_lengths(arm), x, seg, sigma, positions, rotations, twists, with_jac,
            points, frames, jac)
    return points, frames, jac


def backbone(arm: ArmDescription, segment_strains, s) -> tuple[np.ndarray, np.ndarray]:
    """Positions (M, 3) m and rotations (M, 3, 3) at arc lengths ``s`` (M,) m in [0, L]."""
    points, frames, _ = _run_points(arm, segment_strains, s, False)
    return points, frames


def segment_twists(arm: ArmDescription, segment_strains):
    """Base-frame twists of a unit change of each segment's strain, and the boundary poses.

    Returns twists (n_segments, 6, 6): twists[k] @ dx_k is the twist (d_rho, d_phi) (m, rad) in
    the base frame that a change dx_k (6,) of segment k+1's strain (1, 1/m) applies to every pose
    beyond s_{k+1}; and forward()'s positions, rotations.
    """
    positions, rotations, twists = _run_chain(arm, _check(arm, segment_strains), True)
    return twists, positions, rotations


def tip_jacobian(arm: ArmDescription, segment_strains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic Jacobian of the tip pose with respect to every segment's six strains.

    Returns jacobian (6, n_segments * 6): rows (d p_tip (3) m, d phi_tip (3) rad, the tip frame's
    rotation in the base frame: dR R^T = [d phi]x), columns segment-major [vx vy vz ux uy uz] per
    segment (1, 1/m); and the tip position (3,) m and rotation (3, 3).
    """
    return tip_jacobian_lengths(segment_lengths(arm), _check(arm, segment_strains))


def tip_jacobian_lengths(lengths: np.ndarray, x: np.ndarray):
    """tip_jacobian for segment lengths (n,) m and strains x (n, 6), C-contiguous and finite (the
    planner's inner loop, which has checked both once)."""
    n = x.shape[0]
    positions = np.empty((n + 1, 3))
    rotations = np.empty((n + 1, 3, 3))
    jac = np.empty((6, 6 * n))
    _tip(lengths, x, positions, rotations, jac)
    return jac, positions[-1], rotations[-1]


@njit(cache=True)
def _tip(lengths, x, positions, rotations, jac):
    n = x.shape[0]
    twists = np.empty((n, 6, 6))
    _chain(lengths, x, True, positions, rotations, twists)
    p = positions[n]
    for k in range(n):
        tw = twists[k]
        for c in range(6):  # d p = d_rho + d_phi x p
            jac[0, 6 * k + c] = tw[0, c] + tw[4, c] * p[2] - tw[5, c] * p[1]
            jac[1, 6 * k + c] = tw[1, c] + tw[5, c] * p[0] - tw[3, c] * p[2]
            jac[2, 6 * k + c] = tw[2, c] + tw[3, c] * p[1] - tw[4, c] * p[0]
            for r in range(3):
                jac[3 + r, 6 * k + c] = tw[3 + r, c]


def points_jacobian(arm: ArmDescription, segment_strains, s):
    """Jacobian of backbone points at arc lengths s (M,) m: (M, 3, n_segments * 6) (m per unit
    strain, columns as tip_jacobian's), and the points (M, 3) m."""
    points, _, jac = _run_points(arm, segment_strains, s, True)
    return jac, points


def rotation_log(rotation: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) rad of a rotation (3, 3), angle in [0, pi]."""
    return _rotation_log(np.ascontiguousarray(rotation, dtype=float))


@njit(cache=True)
def _rotation_log(r):
    axial = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    sin = math.sqrt(axial[0] ** 2 + axial[1] ** 2 + axial[2] ** 2)
    cos = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    angle = math.atan2(sin, cos)  # accurate at every angle, where arccos alone is not near 0
    if sin > 1e-7:
        return axial * (angle / sin)
    if cos > 0:  # near the identity the axial part is the vector to third order
        return axial
    # near pi: the axis from the symmetric part R + I = 2 n n^T
    sym = 0.5 * (r + np.eye(3))
    i = np.argmax(np.diag(sym))
    axis = sym[i] / math.sqrt(sym[i, 0] ** 2 + sym[i, 1] ** 2 + sym[i, 2] ** 2)
    if axis[0] * axial[0] + axis[1] * axial[1] + axis[2] * axial[2] < 0:
        axis = -axis
    return axis * angle


def quaternion_xyzw_to_rotation(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w) (the ROS order; normalized here) -> rotation (3, 3)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotation_to_quaternion_xyzw(r) -> np.ndarray:
    """Rotation (3, 3) -> unit quaternion (x, y, z, w) with w >= 0."""
    r = np.asarray(r, dtype=float)
    vec = rotation_log(r)
    angle = np.linalg.norm(vec)
    axis = vec / angle if angle > 0 else np.zeros(3)
    q = np.append(axis * np.sin(angle / 2), np.cos(angle / 2))
    return q if q[3] >= 0 else -q
