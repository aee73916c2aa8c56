"""Goals as a reference source: moves from the current reference to planned strain fields.

A GoalReference starts at rest (the undeformed strain). Each move (add_goal) starts at t_start
from the reference's own strain x0, rate v0 and acceleration a0 there (whatever the previous move
was doing, finished or not) and reaches the plan's per-segment strains x1 at rest at
t_end = t_start + T with the quintic in time that matches all six conditions, so strain, rate and
acceleration never jump. After t_end it holds x1 until the next move.

Duration rule (docs/planner.md): unless given, T is the shortest time in which a rest-to-rest
quintic keeps every segment's peak surface strain rate within ``max_surface_strain_rate``:
T = max(min_duration_s, 15/8 max |dx| r / rate), with dx the change of each strain component,
r the segment's largest undeformed radius for curvatures (|du| r is the surface strain) and 1 for
v (dimensionless already). 15/8 is the peak of the quintic smoothstep's derivative.

Evaluation is a pure function of the list of moves: a move only changes the reference at and
after its t_start, so a live node (adding goals as they come) and a report rebuilt from
description() give the same floats at every time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arm_interface.description import ArmDescription

from . import kinematics as kin
from .planner import Plan, PlanStatus
from .sources import SegmentSource

#: Peak of the quintic smoothstep's derivative 30 tau^2 (1 - tau)^2 (at tau = 1/2).
_SMOOTHSTEP_PEAK_RATE = 15.0 / 8.0


@dataclass(frozen=True)
class Goal:
    """What a user asks for. position (3,) m in the base frame; orientation_xyzw (4,) or None
    (position only); shape_points (M, 3) m or None (a backbone shape goal; then position is its
    last point) with shape_arc_lengths (M,) m or None (evenly along the arm); duration_s: s of
    the move, None for the duration rule."""

    position: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float] | None = None
    shape_points: tuple | None = None
    shape_arc_lengths: tuple | None = None
    duration_s: float | None = None

    def as_dict(self) -> dict:
        return {"position_m": list(self.position),
                "orientation_xyzw": None if self.orientation_xyzw is None
                else list(self.orientation_xyzw),
                "shape_points_m": None if self.shape_points is None
                else [list(p) for p in self.shape_points],
                "shape_arc_lengths_m": None if self.shape_arc_lengths is None
                else list(self.shape_arc_lengths),
                "duration_s": self.duration_s}


def plan_goal(planner, goal: Goal, initial=None) -> Plan:
    """The planner's answer to a goal (pose or shape)."""
    if goal.shape_points is not None:
        return planner.solve_shape(goal.shape_points, goal.shape_arc_lengths, initial)
    return planner.solve_pose(goal.position, goal.orientation_xyzw, initial)


@dataclass(frozen=True)
class Move:
    """One move: from t_start (s) over duration (s) to target (n_segments, 6) strains, with the
    quintic's coefficients (6, n_segments, 6) in tau = t - t_start (c0 + c1 tau + ... c5 tau^5)."""

    t_start: float
    duration: float
    target: np.ndarray
    coefficients: np.ndarray

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration


def _quintic(x0, v0, a0, x1, duration):
    """Coefficients (6, ...) of the quintic from (x0, v0, a0) at tau = 0 to (x1, 0, 0) at T."""
    T = duration
    h = x1 - x0
    c3 = (20.0 * h - 12.0 * v0 * T - 3.0 * a0 * T**2) / (2.0 * T**3)
    c4 = (-30.0 * h + 16.0 * v0 * T + 3.0 * a0 * T**2) / (2.0 * T**4)
    c5 = (12.0 * h - 6.0 * v0 * T - a0 * T**2) / (2.0 * T**5)
    return np.stack([x0, v0, 0.5 * a0, c3, c4, c5])


class GoalReference(SegmentSource):
    """The goal reference source on ``arm`` (reference_gen.sources.ReferenceSource).

    duration: s (None: the end of the last move); max_surface_strain_rate: 1/s and
    min_duration_s: s, the duration rule (module docstring).
    """

    name = "goal"
    ramp_time = 0.0

    def __init__(self, arm: ArmDescription, duration: float | None = None,
                 max_surface_strain_rate: float = 0.2, min_duration_s: float = 1.0) -> None:
        for label, value in (("max_surface_strain_rate", max_surface_strain_rate),
                             ("min_duration_s", min_duration_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be finite and > 0, got {value}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be finite and > 0 s, got {duration}")
        self.arm = arm
        self._duration = None if duration is None else float(duration)
        self.max_surface_strain_rate = float(max_surface_strain_rate)
        self.min_duration_s = float(min_duration_s)
        self.moves: list[Move] = []
        n = arm.n_segments
        self._rest = np.tile(kin.UNDEFORMED, (n, 1))
        # the strain scale of the duration rule: segment radius for u, 1 for v
        radius = np.array([float(np.max(arm.radius(arm.arc_length(arm.segment_nodes(k)))))
                           for k in range(1, n + 1)])
        self._rate_scale = np.ones((n, 6))
        self._rate_scale[:, 3:] = radius[:, None]
        self._bounds = kin.segment_bounds(arm)
        nps = arm.nodes_per_segment
        self._node_segment = np.minimum(np.maximum(np.arange(arm.n_nodes + 1) - 1, 0) // nps,
                                        n - 1)

    # ---- the source interface ---------------------------------------------------------------
    @property
    def duration(self) -> float:
        if self._duration is not None:
            return self._duration
        return self.moves[-1].t_end if self.moves else 0.0

    @duration.setter
    def duration(self, value: float) -> None:
        self._duration = float(value)

    def evaluate(self, times, nodes):
        """Strain, rate, acceleration (T, n, 6) at times (T,) s and global nodes (n,) (scalar
        time: (n, 6))."""
        k = np.atleast_1d(np.asarray(nodes))
        if k.ndim != 1 or k.size == 0 or np.any(k < 0) or np.any(k > self.arm.n_nodes):
            raise ValueError(f"nodes must be a non-empty 1-D array in 0..{self.arm.n_nodes}")
        x, xt, xtt = self.segment_state(times)
        seg = self._node_segment[k.astype(int)]
        return x[..., seg, :], xt[..., seg, :], xtt[..., seg, :]

    def strain_field(self, t, s) -> np.ndarray:
        """The strain at arc lengths s (M,) m: (M, 6) or (T, M, 6); constant within a segment,
        s_k (a segment's end) belonging to segment k as its last node does."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < -1e-12 * self.arm.length) \
                or np.any(s > self.arm.length * (1 + 1e-12)):
            raise ValueError(f"s must be a 1-D array in [0, L = {self.arm.length}] m")
        seg, _ = kin._locate(self._bounds, s)
        x, _, _ = self.segment_state(t)
        return x[..., seg, :]

    def without_ramp(self) -> "GoalReference":
        return self

    def description(self) -> dict:
        return {"kind": "goal", "duration": self.duration,
                "max_surface_strain_rate": self.max_surface_strain_rate,
                "min_duration_s": self.min_duration_s,
                "moves": [{"t_start": m.t_start, "duration": m.duration,
                           "segment_strains": m.target.tolist()} for m in self.moves]}

    @classmethod
    def from_description(cls, description: dict, arm: ArmDescription) -> "GoalReference":
        ref = cls(arm, float(description["duration"]) if description.get("duration") else None,
                  float(description.get("max_surface_strain_rate", 0.2)),
                  float(description.get("min_duration_s", 1.0)))
        for move in description.get("moves", []):
            ref.add_goal(float(move["t_start"]), np.asarray(move["segment_strains"], dtype=float),
                         float(move["duration"]))
        return ref

    # ---- goals ------------------------------------------------------------------------------
    @property
    def last_target(self) -> np.ndarray:
        """(n_segments, 6) the strains the reference holds after its last move (rest if none):
        the planner's initial guess for the next goal."""
        return (self.moves[-1].target if self.moves else self._rest).copy()

    def move_duration(self, t_start: float, target: np.ndarray) -> float:
        """s of a move from the reference at t_start to target by the duration rule."""
        x0, _, _ = self.segment_state(t_start)
        change = float(np.max(np.abs(target - x0) * self._rate_scale))
        return max(self.min_duration_s,
                   _SMOOTHSTEP_PEAK_RATE * change / self.max_surface_strain_rate)

    def add_goal(self, t_start: float, plan, duration_s: float | None = None):
        """Append a move at t_start (s, not before the last move's start) to a REACHED plan (or
        a strain field (n_segments, 6)); duration_s: s, None for the duration rule. Returns
        (t_start, t_end) s."""
        if isinstance(plan, Plan):
            if plan.status is not PlanStatus.REACHED:
                raise ValueError(f"only a reached plan becomes a move ({plan.reason})")
            target = plan.segment_strains
        else:
            target = plan
        target = np.array(target, dtype=float)
        if target.shape != self._rest.shape or not np.all(np.isfinite(target)):
            raise ValueError(f"target strains must be finite {self._rest.shape}, got "
                             f"{target.shape}")
        t_start = float(t_start)
        if not math.isfinite(t_start) or t_start < 0:
            raise ValueError(f"t_start must be finite and >= 0 s, got {t_start}")
        if self.moves and t_start < self.moves[-1].t_start:
            raise ValueError(f"t_start {t_start} s is before the last move's start "
                             f"{self.moves[-1].t_start} s")
        duration = self.move_duration(t_start, target) if duration_s is None else float(duration_s)
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration_s must be finite and > 0 s, got {duration_s}")
        x0, v0, a0 = self.segment_state(t_start)
        target.setflags(write=False)
        self.moves.append(Move(t_start, duration, target, _quintic(x0, v0, a0, target, duration)))
        return t_start, t_start + duration

    def segment_state(self, times):
        """Per-segment strain, rate, acceleration at times (T,) s: each (T, n_segments, 6), or
        (n_segments, 6) for a scalar time."""
        t = np.asarray(times, dtype=float)
        if t.ndim > 1 or not np.all(np.isfinite(t)):
            raise ValueError("times must be a finite scalar or 1-D array, s")
        tt = np.atleast_1d(t)
        n = self.arm.n_segments
        x = np.broadcast_to(self._rest, (tt.size, n, 6)).copy()
        xt = np.zeros((tt.size, n, 6))
        xtt = np.zeros((tt.size, n, 6))
        starts = [m.t_start for m in self.moves]
        # the move in force at t: the last one started at or before t
        index = np.searchsorted(np.asarray(starts), tt, side="right") - 1
        for i in np.unique(index[index >= 0]):
            m = self.moves[i]
            rows = index == i
            tau = np.minimum(tt[rows] - m.t_start, m.duration)[:, None, None]
            hold = (tt[rows] - m.t_start >= m.duration)[:, None, None]
            c = m.coefficients
            x[rows] = np.where(hold, m.target, c[0] + tau * (c[1] + tau * (c[2] + tau * (
                c[3] + tau * (c[4] + tau * c[5])))))
            rate = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
            accel = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
            xt[rows] = np.where(hold, 0.0, rate)
            xtt[rows] = np.where(hold, 0.0, accel)
        if t.ndim == 0:
            return x[0], xt[0], xtt[0]
        return x, xt, xtt
