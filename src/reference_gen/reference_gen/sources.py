"""The one interface every reference source has, and the inverse of its description().

A source is a strain field of time and arc length with analytic rates and accelerations: the
paper's scenarios (reference_gen.scenarios.Scenario), a trajectory file
(reference_gen.trajectory.TrajectorySource) and goals through the planner
(reference_gen.goals.GoalReference). The loop, the reference node and the bag report only speak
this interface; ``description()`` is what a run records so that it can rebuild its reference.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from arm_interface.description import ArmDescription

from .scenarios import SCENARIOS, SegmentReference, get_scenario

#: Source kinds besides the paper's scenarios.
KINDS: tuple[str, ...] = (*SCENARIOS, "trajectory", "goal")


@runtime_checkable
class ReferenceSource(Protocol):
    """A reference strain field [vx vy vz ux uy uz] (1, 1/m) of time t (s) and arc length s (m).

    name: "bending", ..., "trajectory", "goal"; duration: s; arm: the arm it is defined on;
    ramp_time: s of the ramp-in from rest (0 for sources that start from rest by construction).
    """

    name: str
    duration: float
    arm: ArmDescription
    ramp_time: float

    def evaluate(self, times, nodes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Strain, rate (per s), acceleration (per s^2) at times (T,) s and global nodes (n,):
        each (T, n, 6), or (n, 6) for a scalar time."""

    def strain_field(self, t, s) -> np.ndarray:
        """The strain at arc lengths s (M,) m: (M, 6), or (T, M, 6) for times (T,) s."""

    def without_ramp(self) -> "ReferenceSource":
        """What a run is scored against."""

    def description(self) -> dict:
        """JSON-able; build_source(description, arm) rebuilds the source exactly."""


def build_source(description: dict, arm: ArmDescription):
    """The source a ``description()`` describes, on ``arm`` (the nominal arm: get_scenario
    shapes it as the scenario needs, e.g. uniform for shear)."""
    if not isinstance(description, dict) or "kind" not in description:
        raise ValueError("a reference description is a dict with a 'kind' "
                         f"(one of {', '.join(KINDS)})")
    kind = description["kind"]
    if kind in SCENARIOS:
        scenario = get_scenario(kind, arm, duration=float(description["duration"]),
                                amplitude_scale=float(description["amplitude_scale"]),
                                ramp_time=float(description.get("ramp_time", 0.0)))
        frequency = description.get("frequency")
        if frequency is not None and float(frequency) != scenario.frequency:
            scenario = scenario.replace(frequency=float(frequency))  # a frequency_scale
        return scenario
    if kind == "trajectory":
        from .trajectory import TrajectorySource

        return TrajectorySource.from_description(description, arm)
    if kind == "goal":
        from .goals import GoalReference

        return GoalReference.from_description(description, arm)
    raise ValueError(f"unknown reference kind {kind!r}; valid: {', '.join(KINDS)}")


class SegmentSource:
    """What the Scenario class offers beyond the protocol, for the other sources: per-segment and
    whole-arm SegmentReference windows (the reference node's and the loop's unit)."""

    def reference(self, t: float, nodes) -> SegmentReference:
        """The reference at time t (s, scalar) for global node indices ``nodes`` (n,)."""
        if np.ndim(t) != 0:
            raise ValueError("reference() takes a scalar time; use evaluate() for a series")
        k = tuple(int(j) for j in np.atleast_1d(np.asarray(nodes)))
        strain, rate, accel = self.evaluate(float(t), np.asarray(k))
        area = 1.0 / np.linalg.norm(strain[:, :3], axis=1)
        return SegmentReference(float(t), k, strain, rate, accel, area)

    def segment_reference(self, segment: int, t: float) -> SegmentReference:
        """The reference of segment 1..n_segments at time t (s)."""
        return self.reference(t, self.arm.segment_nodes(segment))

    def arm_reference(self, t: float) -> SegmentReference:
        """Whole-arm reference at time t: N+1 rows, nodes 0..N."""
        return self.reference(t, np.arange(self.arm.n_nodes + 1))

    def area_scale(self, t, nodes) -> np.ndarray:
        """A/A0 = 1/|v_bar| at time t (s) for nodes (n,): (n,) (or (T, n) for times (T,))."""
        strain, _, _ = self.evaluate(t, nodes)
        return 1.0 / np.linalg.norm(strain[..., :3], axis=-1)
