"""Tracking metrics (DESIGN.md section 5): NRMSE per spatial node, averaged over nodes, and the
metrics of one run (scored_metrics: live in soft_arm.experiment, from a bag in soft_arm.report).

NRMSE of one component at one node = RMSE over the run / (max - min of that node's reference);
the scenario's figure is the mean over the nodes whose reference range is non-zero.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from arm_interface.wire import ACTUATION_COMPONENTS, STRAIN_COMPONENTS  # noqa: F401 (re-export)

from .shape import off_axis_rms, shape_metrics

if TYPE_CHECKING:
    from arm_interface.description import ArmDescription

#: a reference range below this (in strain units, 1 or 1/m) counts as constant
RANGE_FLOOR = 1e-12

#: the issues' NRMSE targets, %, per component: half the paper's figures (bending 5.0 / 5.3,
#: torsion 4.54, shear 6.15 / 6.3, extension 1.3), vx rounded to 3.1 as the issues state it
TARGET_NRMSE_PERCENT = {"ux": 2.5, "uy": 2.65, "uz": 2.27, "vx": 3.1, "vy": 3.15, "vz": 0.65}

#: Declared settling time, s: runs start at rest (passive equilibrium), and the scored metrics
#: skip the first SETTLING_TIME_S while the controllers bring the arm onto the reference (the
#: integral mode's time constant is (1 + p)/i = 2 s with the default gains; 5 s is 2.5 of them).
#: A run shorter than 6 settling times (shear, 12 s) skips its first sixth instead.
SETTLING_TIME_S = 5.0


def default_settling_time(duration: float, initial: str = "rest") -> float:
    """Settling time (s) the scored metrics skip: 0 for a run started on the reference, else
    SETTLING_TIME_S or a sixth of a shorter run (duration s)."""
    if initial == "reference":
        return 0.0
    return min(SETTLING_TIME_S, duration / 6.0)


@dataclass(frozen=True)
class ComponentNrmse:
    """NRMSE of one strain component."""

    component: str
    mean_percent: float  #: mean over nodes with a non-zero reference range, %
    per_node_percent: dict[int, float]  #: node index -> NRMSE %, nodes with non-zero range only

    def as_dict(self) -> dict:
        return {"mean_percent": self.mean_percent,
                "per_node_percent": {str(k): v for k, v in self.per_node_percent.items()}}


def nrmse(strain: np.ndarray, reference: np.ndarray,
          nodes: np.ndarray) -> dict[str, ComponentNrmse]:
    """NRMSE of every strain component whose reference varies.

    strain, reference: (T, M, 6) time series at M nodes; nodes: (M,) their global indices.
    Returns {component name: ComponentNrmse} for the components with at least one node whose
    reference range is non-zero.
    """
    strain = np.asarray(strain, dtype=float)
    reference = np.asarray(reference, dtype=float)
    if strain.shape != reference.shape or strain.ndim != 3 or strain.shape[2] != 6:
        raise ValueError(f"strain and reference must both be (T, M, 6), got {strain.shape} and "
                         f"{reference.shape}")
    if strain.shape[0] == 0:
        raise ValueError("no samples: the run has zero length")
    rmse = np.sqrt(np.mean((strain - reference) ** 2, axis=0))  # (M, 6)
    span = reference.max(axis=0) - reference.min(axis=0)  # (M, 6)
    out: dict[str, ComponentNrmse] = {}
    for c, name in enumerate(STRAIN_COMPONENTS):
        varying = span[:, c] > RANGE_FLOOR
        if not varying.any():
            continue
        per_node = 100.0 * rmse[varying, c] / span[varying, c]
        out[name] = ComponentNrmse(
            component=name,
            mean_percent=float(per_node.mean()),
            per_node_percent={int(n): float(v)
                              for n, v in zip(np.asarray(nodes)[varying], per_node)},
        )
    return out


def nrmse_by_segment(strain: np.ndarray, reference: np.ndarray, nodes: np.ndarray,
                     segment_of_node) -> dict[int, dict[str, float]]:
    """Mean NRMSE (%) per segment and component: {segment: {component: percent}}."""
    nodes = np.asarray(nodes)
    segments = np.array([segment_of_node(int(n)) for n in nodes])
    out: dict[int, dict[str, float]] = {}
    for k in sorted(set(segments.tolist())):
        sel = segments == k
        out[int(k)] = {c: v.mean_percent
                       for c, v in nrmse(strain[:, sel], reference[:, sel], nodes[sel]).items()}
    return out


def scored_metrics(time, strain, reference, positions, quaternions, mass, arm: "ArmDescription",
                   scenario, settling_time: float) -> dict:
    """The tracking metrics of one run, live or from a bag.

    time (T,) s with t_0 = time[0] the initial condition (not scored); strain, reference
    (T, N+1, 6); positions (T, N+1, 3) m; quaternions (T, N+1, 4) or (T, 4) of the tip, or None;
    mass (T,) kg or None; settling_time s. Returns nrmse_percent (after settling_time, the paper's
    metric), nrmse_percent_whole_run, per node and per segment (after settling), shape (after
    settling) and shape_whole_run, off_axis_rms (after settling), mass_drift_relative.
    """
    nodes = np.arange(1, arm.n_nodes + 1)
    time = np.asarray(time, dtype=float)
    controlled = slice(1, None)
    scored = np.flatnonzero(time[1:] >= time[0] + settling_time - 1e-9 * arm.dt) + 1
    if scored.size == 0:
        raise ValueError(f"no samples after the settling time {settling_time} s (the run ends "
                         f"at {time[-1]} s)")
    x, ref = strain[:, controlled], reference[:, controlled]
    whole = nrmse(x[1:], ref[1:], nodes)
    per = nrmse(x[scored], ref[scored], nodes)
    seg = nrmse_by_segment(x[scored], ref[scored], nodes, arm.segment_of_node)
    out = {
        "nrmse_percent": {c: v.mean_percent for c, v in per.items()},
        "nrmse_percent_whole_run": {c: v.mean_percent for c, v in whole.items()},
        "nrmse_percent_per_node": {c: v.as_dict()["per_node_percent"] for c, v in per.items()},
        "nrmse_percent_per_segment": {str(k): v for k, v in seg.items()},
        "off_axis_rms": off_axis_rms(x[scored], ref[scored]),
    }
    if quaternions is not None and scenario is not None:
        out["shape"] = shape_metrics(scenario, time[scored], positions[scored],
                                     np.asarray(quaternions)[scored])
        out["shape_whole_run"] = shape_metrics(scenario, time[1:], positions[1:],
                                               np.asarray(quaternions)[1:])
    if mass is not None:
        m = np.asarray(mass, dtype=float)
        out["mass_drift_relative"] = float(np.max(np.abs(m - m[0])) / m[0])
    return out
