"""Scores that leave nothing out, beside the paper's (issue 23): no ROS.

The paper's NRMSE (soft_arm.metrics.nrmse) divides each node's RMSE by that node's reference
range and skips a component whose reference does not vary: shear's curvature error, whose
reference is zero, never shows in it. ``nrmse_all_components`` scores every component: a node
and component with no reference range of its own is divided instead by the largest range of its
kind (v: components 0-2, u: 3-5) over the whole arm, as the robustness cases' noise sigma is
(soft_arm.robustness.noise_sigma). Where no component of the kind varies anywhere (shear's and
extension's u, bending's and torsion's v), the largest range of the other kind is taken in this
kind's units, through the arm's length L: a shear strain v tilts the centreline by about v, a
curvature u turns it by u L over the arm, so a u range R_u stands for a v range R_u L and a v range
R_v for a u range R_v / L. These figures go under their own key; the paper's stays as it is.

The scored shape (soft_arm.shape, after the settling time) says nothing of the start;
``shape_settling`` is the same shape metrics over the samples inside the settling window,
against the reference as the reference node published it, ramp-in included (soft_arm.report
passes that one): inside the window that is what the arm is asked to follow, while the paper's
reference from t_0 asks an arm at rest to be bent at once.
"""
from __future__ import annotations

import numpy as np

from .metrics import RANGE_FLOOR, STRAIN_COMPONENTS

KINDS = {"v": slice(0, 3), "u": slice(3, 6)}


def _kind_of(c: int) -> str:
    return "v" if c < 3 else "u"


def zero_range_divisors(ranges: np.ndarray, length: float | None) -> dict[str, tuple]:
    """Per kind ("v", "u"): (divisor, what it is) for the node-components without a reference
    range of their own, from ``ranges`` (M, 6), each node's reference range per component, and
    the arm's length L (m; None: unknown). The divisor is None (with the reason) when neither
    kind varies, or when L is needed and unknown."""
    top = {kind: float(np.nanmax(ranges[:, cols], initial=0.0)) for kind, cols in KINDS.items()}
    out: dict[str, tuple] = {}
    for kind, other in (("v", "u"), ("u", "v")):
        if top[kind] > RANGE_FLOOR:
            out[kind] = (top[kind], f"the largest {kind} range")
        elif top[other] <= RANGE_FLOOR:
            out[kind] = (None, "no component varies: a constant reference has no range")
        elif length is None or not length > 0.0:
            out[kind] = (None, f"no {kind} component varies and the arm's length is unknown")
        elif kind == "v":
            out[kind] = (top["u"] * length, "the largest u range x L (no v component varies)")
        else:
            out[kind] = (top["v"] / length, "the largest v range / L (no u component varies)")
    return out


def nrmse_all_components(strain, reference, length: float | None) -> dict:
    """NRMSE (%) of every strain component, the zero-range ones included (module docstring).

    strain, reference: (T, M, 6) at M nodes or sensed channels over the scored samples (NaN: a
    sample not recorded, left out of that node's RMSE and range); length: L (m) or None.
    Per node: RMSE over its samples / its reference range where that exceeds RANGE_FLOOR, else /
    the divisor of its kind; a component's figure is the mean over its nodes. Returns
    ``nrmse_percent_all_components`` {component: % or None} and
    ``nrmse_all_components_normalization`` {component: {nodes_with_own_range, zero_range_divisor,
    zero_range_divisor_is}} (the divisor in the component's units, 1 or 1/m).
    """
    x = np.asarray(strain, dtype=float)
    r = np.asarray(reference, dtype=float)
    if x.shape != r.shape or x.ndim != 3 or x.shape[2] != 6 or x.shape[0] == 0:
        raise ValueError(f"strain and reference must both be (T, M, 6) with T > 0, got "
                         f"{x.shape} and {r.shape}")
    both = np.isfinite(x) & np.isfinite(r)
    count = both.sum(axis=0)  # (M, 6) samples per node and component
    sampled_any = count > 0
    error = np.where(both, x - r, 0.0)
    rmse = np.where(sampled_any, np.sqrt((error**2).sum(axis=0) / np.maximum(count, 1)), np.nan)
    ranges = np.where(sampled_any, np.where(both, r, -np.inf).max(axis=0)
                      - np.where(both, r, np.inf).min(axis=0), np.nan)
    divisors = zero_range_divisors(ranges, length)
    percent: dict[str, float | None] = {}
    normalization: dict[str, dict] = {}
    for c, name in enumerate(STRAIN_COMPONENTS):
        divisor, what = divisors[_kind_of(c)]
        sampled = count[:, c] > 0
        own = sampled & (ranges[:, c] > RANGE_FLOOR)
        normalization[name] = {"nodes_with_own_range": int(own.sum()),
                               "zero_range_divisor": divisor, "zero_range_divisor_is": what}
        if not sampled.any() or (divisor is None and not own[sampled].all()):
            percent[name] = None
            continue
        scale = np.where(own, ranges[:, c], divisor if divisor is not None else np.nan)
        percent[name] = float(100.0 * np.mean(rmse[sampled, c] / scale[sampled]))
    return {"nrmse_percent_all_components": percent,
            "nrmse_all_components_normalization": normalization}


def settling_rows(time, settling: float, dt: float) -> np.ndarray:
    """(T,) bool: the samples inside the settling window, t_0 (the initial condition) excluded;
    the complement of the scored samples of soft_arm.metrics.scored_metrics."""
    t = np.asarray(time, dtype=float)
    inside = t < t[0] + settling - 1e-9 * dt
    inside[0] = False
    return inside


def shape_settling(scenario, time, positions, quaternions, settling: float, dt: float
                   ) -> tuple[dict | None, str | None]:
    """(shape metrics over the samples inside the settling window, None) or (None, the reason):
    the same metrics as ``shape`` (soft_arm.shape.shape_metrics) for the window it skips.
    positions (T, N+1, 3) and quaternions (T, N+1, 4) or (T, 4) at ``time`` (T,) (NaN: not
    recorded at that sample, left out)."""
    from .shape import shape_metrics

    inside = settling_rows(time, settling, dt)
    p, q = np.asarray(positions, dtype=float), np.asarray(quaternions, dtype=float)
    have = np.isfinite(p).reshape(len(p), -1).all(axis=1) & np.isfinite(q).reshape(
        len(q), -1).all(axis=1)
    rows = inside & have
    if not inside.any():
        return None, f"no settling window (settling time {settling:g} s)"
    if not rows.any():
        return None, "no sample inside the settling window has the whole backbone"
    return shape_metrics(scenario, np.asarray(time, dtype=float)[rows], p[rows], q[rows]), None
