"""Inverse kinematics: a tip pose or a backbone shape -> per-segment constant strains.

Bounded Levenberg-Marquardt on the free strain components (docs/planner.md), with the exact
forward kinematics and analytic Jacobian of reference_gen.kinematics. The unknowns are scaled to
z = l_k u per segment for the curvatures (rad of the segment's bending) and z = v - v* for the
shear and stretch, so that one trust region, one damping scale and one regularization weight fit
all of them.

Regularization acts in the null space of the goal: each step solves the linearized goal exactly
(up to the damping) and, among the steps that do, takes the one closest to the target
z_ref = (w_s * 0 + w_p * z_prev) / (w_s + w_p) (small strain, and the previous solution so that
consecutive goals move smoothly). A reachable goal is therefore met to rounding, not traded
against the regularization; the regularization only picks which of the redundant strain fields
meets it.
"""
from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass

import numpy as np

from arm_interface.description import ArmDescription

from . import kinematics as kin
from . import planner_kernel

#: Free strain components per parameterization (columns of [vx vy vz ux uy uz]).
FREE_COMPONENTS: dict[str, tuple[int, ...]] = {
    "bending": (3, 4),
    "bending_twist": (3, 4, 5),
    "bending_twist_extension": (2, 3, 4, 5),
}
#: The stretch vz is kept above this (1) whatever the actuator bound: a rod of length >= 0.
MIN_STRETCH = 0.05


class PlanStatus(enum.Enum):
    REACHED = "reached"
    UNREACHABLE = "unreachable"
    INVALID = "invalid"


@dataclass(frozen=True)
class PlannerSettings:
    """free: one of FREE_COMPONENTS. Tolerances as fractions of L (position) and in rad."""

    free: str = "bending_twist"
    #: iterations stop once the goal is met to this (fraction of L; rad) and the step is small
    position_tolerance_L: float = 1e-12
    orientation_tolerance_rad: float = 1e-12
    #: the verdict: REACHED when the best solution is within this of the goal
    reach_tolerance_L: float = 1e-6
    reach_tolerance_rad: float = 1e-6
    #: the null-space pull stops once its steps are shorter than this (rad of segment bending);
    #: any step shorter than step_tolerance ends the iterations
    null_step_tolerance: float = 1e-3
    step_tolerance: float = 1e-14
    #: trust region: no step bends a segment by more than this, rad
    max_step_rad: float = 0.5
    max_iterations: int = 100
    #: initial LM damping, as a fraction of L^2 (the scale of J J^T)
    damping: float = 1e-6
    #: regularization toward zero strain and toward the previous solution (relative weights)
    small_strain_weight: float = 0.1
    previous_weight: float = 1.0
    #: m of position error that weigh as much as one rad of orientation error; None: L
    orientation_weight_m_per_rad: float | None = None

    def validate(self) -> None:
        if self.free not in FREE_COMPONENTS:
            raise ValueError(f"PlannerSettings.free must be one of {sorted(FREE_COMPONENTS)}, "
                             f"got {self.free!r}")
        for name in ("position_tolerance_L", "orientation_tolerance_rad", "reach_tolerance_L",
                     "reach_tolerance_rad", "null_step_tolerance", "step_tolerance", "damping",
                     "max_step_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PlannerSettings.{name} must be finite and > 0, got {value}")
        for name in ("small_strain_weight", "previous_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"PlannerSettings.{name} must be finite and >= 0, got {value}")
        if self.max_iterations < 1:
            raise ValueError(f"PlannerSettings.max_iterations must be >= 1, got "
                             f"{self.max_iterations}")
        w = self.orientation_weight_m_per_rad
        if w is not None and not (math.isfinite(w) and w > 0):
            raise ValueError(f"PlannerSettings.orientation_weight_m_per_rad must be > 0, got {w}")


@dataclass(frozen=True)
class Plan:
    """The planner's answer. segment_strains (n_segments, 6) [vx vy vz ux uy uz] (1, 1/m);
    tip_position (3,) m and tip_rotation (3, 3) of that strain field; position_error_m: the tip's
    distance to the goal (shape goals: the largest point distance); orientation_error_rad (0 when
    no orientation was asked); planning_s: wall time of the solve, s."""

    status: PlanStatus
    segment_strains: np.ndarray
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    position_error_m: float
    orientation_error_rad: float
    iterations: int
    planning_s: float
    reason: str
    #: CPU time of the solve, s (planning_s is wall time, which a loaded machine stretches)
    planning_cpu_s: float = 0.0

    @property
    def reached(self) -> bool:
        return self.status is PlanStatus.REACHED

    def as_dict(self) -> dict:
        """JSON-able summary (SI units)."""
        return {"status": self.status.value, "reason": self.reason,
                "segment_strains": self.segment_strains.tolist(),
                "tip_position_m": self.tip_position.tolist(),
                "tip_quaternion_xyzw": kin.rotation_to_quaternion_xyzw(self.tip_rotation).tolist(),
                "position_error_m": self.position_error_m,
                "orientation_error_rad": self.orientation_error_rad,
                "iterations": self.iterations, "planning_s": self.planning_s,
                "planning_cpu_s": self.planning_cpu_s}


class _Invalid(ValueError):
    """A goal the planner refuses before solving (its message is the Plan's reason)."""


class StrainPlanner:
    """IK on one arm. Bounds: per segment and free component, |u| r0 <= eps and |v - v*| <= eps
    (eps = arm.max_actuator_strain, r0 the largest undeformed radius of the segment's nodes), the
    per-component box the simulator's actuator limits derive from (command_intake)."""

    def __init__(self, arm: ArmDescription, settings: PlannerSettings = PlannerSettings()) -> None:
        settings.validate()
        self.arm = arm
        self.settings = settings
        self.free = FREE_COMPONENTS[settings.free]
        n = arm.n_segments
        self.lengths = np.diff(kin.segment_bounds(arm))
        #: column index into the (6, 6 n) Jacobian of each unknown, segment-major
        self.columns = (6 * np.arange(n)[:, None] + np.array(self.free)[None, :]).ravel()
        # z = l u for the curvatures (rad of a segment's bending), v - v* for the shear/stretch
        self.scale = np.array([[lk if j >= 3 else 1.0 for j in self.free]
                               for lk in self.lengths]).ravel()
        lower, upper = strain_bounds(arm)
        self.lower_strain, self.upper_strain = lower, upper
        free = list(self.free)
        self.z_lower = (lower[:, free] - kin.UNDEFORMED[free]).ravel() * self.scale
        self.z_upper = (upper[:, free] - kin.UNDEFORMED[free]).ravel() * self.scale
        w = settings.orientation_weight_m_per_rad
        self.orientation_weight = arm.length if w is None else float(w)
        self._free = np.array(self.free, dtype=np.int64)
        # the compiled kernels load (or compile, once per machine) here, not in the first solve
        self.solve_pose(arm.length * np.array([0.0, 0.1, 0.99]))

    # ---- public API -------------------------------------------------------------------------
    def solve_pose(self, position, orientation_xyzw=None, initial=None) -> Plan:
        """Strains that put the tip at ``position`` (3,) m (base frame) and, when given, its frame
        at ``orientation_xyzw`` (4,) (x, y, z, w; all zeros: position only). initial: the
        previous solution (n_segments, 6), the start and the regularization's anchor."""
        start = (time.perf_counter(), time.process_time())
        try:
            goal_p = _finite_vector(position, 3, "position")
            goal_r = None
            if orientation_xyzw is not None:
                q = _finite_vector(orientation_xyzw, 4, "orientation")
                norm = float(np.linalg.norm(q))
                if norm != 0.0:
                    if abs(norm - 1.0) > 1e-3:
                        raise _Invalid(f"orientation quaternion must have unit norm, got "
                                       f"{norm:.6g}")
                    goal_r = kin.quaternion_xyzw_to_rotation(q)
            z0 = self._initial(initial)
        except _Invalid as error:
            return self._invalid(str(error), start)
        problem = (planner_kernel.POSE, goal_p, np.eye(3) if goal_r is None else goal_r,
                   goal_r is not None, self.orientation_weight, np.zeros((0, 3)),
                   np.zeros(0, dtype=np.int64), np.zeros(0))
        return self._solve(problem, z0, start,
                           lambda x: self._pose_errors(x, goal_p, goal_r))

    def solve_shape(self, points, arc_lengths=None, initial=None) -> Plan:
        """Strains whose backbone passes through ``points`` (M, 3) m at ``arc_lengths`` (M,) m
        (None: evenly along the arm, s_i = (i + 1) L / M), least squares when no field fits."""
        start = (time.perf_counter(), time.process_time())
        try:
            pts = np.asarray(points, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
                raise _Invalid(f"shape points must be (M, 3) m, got shape {pts.shape}")
            if not np.all(np.isfinite(pts)):
                raise _Invalid("shape points must be finite")
            m = pts.shape[0]
            if arc_lengths is None:
                s = self.arm.length * np.arange(1, m + 1) / m
            else:
                s = np.asarray(arc_lengths, dtype=float)
                if s.shape != (m,) or not np.all(np.isfinite(s)):
                    raise _Invalid(f"arc_lengths must be ({m},) finite m, got shape {s.shape}")
                if np.any(s < 0) or np.any(s > self.arm.length):
                    raise _Invalid(f"arc_lengths must be in [0, L = {self.arm.length}] m")
            z0 = self._initial(initial)
        except _Invalid as error:
            return self._invalid(str(error), start)
        seg, sigma = kin._locate(kin.segment_bounds(self.arm), s)
        problem = (planner_kernel.SHAPE, np.zeros(3), np.eye(3), False, 1.0,
                   np.ascontiguousarray(pts), seg.astype(np.int64), np.ascontiguousarray(sigma))
        return self._solve(problem, z0, start,
                           lambda x: self._shape_errors(x, pts, s))

    # ---- parameterization -------------------------------------------------------------------
    def strains(self, z: np.ndarray) -> np.ndarray:
        """(n_segments, 6) strain field of the scaled unknowns z."""
        x = np.tile(kin.UNDEFORMED, (self.arm.n_segments, 1))
        x[:, list(self.free)] += (z / self.scale).reshape(self.arm.n_segments, len(self.free))
        return x

    def unknowns(self, segment_strains) -> np.ndarray:
        """The scaled unknowns z of a strain field (its free components; the rest is dropped)."""
        x = np.asarray(segment_strains, dtype=float)
        return (x[:, list(self.free)] - kin.UNDEFORMED[list(self.free)]).ravel() * self.scale

    def _initial(self, initial) -> np.ndarray:
        if initial is None:
            return np.zeros(self.scale.size)
        x = np.asarray(initial, dtype=float)
        if x.shape != (self.arm.n_segments, 6) or not np.all(np.isfinite(x)):
            raise _Invalid(f"initial must be finite ({self.arm.n_segments}, 6) strains, got "
                           f"shape {x.shape}")
        return np.clip(self.unknowns(x), self.z_lower, self.z_upper)

    # ---- errors of a solution (m, rad) --------------------------------------------------------
    def _pose_errors(self, x, goal_p, goal_r):
        positions, rotations = kin.forward(self.arm, x)
        err_p = float(np.linalg.norm(goal_p - positions[-1]))
        err_r = 0.0 if goal_r is None else float(
            np.linalg.norm(kin.rotation_log(goal_r @ rotations[-1].T)))
        return positions[-1], rotations[-1], err_p, err_r

    def _shape_errors(self, x, pts, s):
        points, _ = kin.backbone(self.arm, x, s)
        positions, rotations = kin.forward(self.arm, x)
        return (positions[-1], rotations[-1],
                float(np.linalg.norm(pts - points, axis=1).max()), 0.0)

    # ---- the solver -------------------------------------------------------------------------
    def _solve(self, problem, z0, start, errors) -> Plan:
        st = self.settings
        w_s, w_p = st.small_strain_weight, st.previous_weight
        z_ref = z0 * (w_p / (w_s + w_p)) if w_s + w_p > 0 else None
        z, iterations = self._iterate(problem, z0, z_ref, st.max_iterations)
        x = self.strains(z)
        tip_p, tip_r, err_p, err_r = errors(x)
        if not self._meets(err_p, err_r) and np.any(z0 != 0.0) and iterations < st.max_iterations:
            # a warm start can sit in the basin of a worse local minimum: try from rest too
            z_cold, more = self._iterate(problem, np.zeros_like(z0), z_ref,
                                         st.max_iterations - iterations)
            iterations += more
            cold = errors(self.strains(z_cold))
            if _better(cold, (err_p, err_r), self.orientation_weight):
                z, x = z_cold, self.strains(z_cold)
                tip_p, tip_r, err_p, err_r = cold
        length = self.arm.length
        if self._meets(err_p, err_r):
            status = PlanStatus.REACHED
            reason = (f"reached in {iterations} iterations: tip error {err_p * 1e3:.3g} mm, "
                      f"{math.degrees(err_r):.3g} deg")
        else:
            status = PlanStatus.UNREACHABLE
            reason = (f"outside the workspace: the nearest reachable pose has its tip at "
                      f"({tip_p[0]:.6g}, {tip_p[1]:.6g}, {tip_p[2]:.6g}) m, "
                      f"{err_p * 1e3:.4g} mm ({100 * err_p / length:.3g} % L) from the goal"
                      + (f", orientation {math.degrees(err_r):.3g} deg off" if err_r else ""))
        return Plan(status, x, tip_p, tip_r, err_p, err_r, iterations,
                    time.perf_counter() - start[0], reason, time.process_time() - start[1])

    def _meets(self, err_p: float, err_r: float) -> bool:
        st = self.settings
        return (err_p <= st.reach_tolerance_L * self.arm.length
                and err_r <= st.reach_tolerance_rad)

    def _iterate(self, problem, z, z_ref, max_iterations: int):
        """planner_kernel.lm from z on ``problem`` (the goal's arrays); returns (z, iterations)."""
        st = self.settings
        length = self.arm.length
        has_ref = z_ref is not None
        z, iterations = planner_kernel.lm(
            problem[0], np.ascontiguousarray(z, dtype=float),
            np.ascontiguousarray(z_ref if has_ref else z, dtype=float), has_ref, self.z_lower,
            self.z_upper, self.lengths, self._free, self.scale, *problem[1:],
            (st.position_tolerance_L * length) ** 2, st.damping * length**2,
            1e-15 * length**2, 1e6 * length**2, max_iterations, st.null_step_tolerance,
            st.step_tolerance, st.max_step_rad)
        return z, int(iterations)

    def _invalid(self, reason: str, start: tuple[float, float]) -> Plan:
        x = np.tile(kin.UNDEFORMED, (self.arm.n_segments, 1))
        positions, rotations = kin.forward(self.arm, x)
        return Plan(PlanStatus.INVALID, x, positions[-1], rotations[-1], math.nan, math.nan, 0,
                    time.perf_counter() - start[0], f"invalid goal: {reason}",
                    time.process_time() - start[1])


def _better(a, b, weight: float) -> bool:
    """True when errors a = (..., err_p, err_r) are smaller than b = (err_p, err_r) (m, rad)."""
    return a[2] ** 2 + (weight * a[3]) ** 2 < b[0] ** 2 + (weight * b[1]) ** 2


def strain_bounds(arm: ArmDescription) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment strain bounds (n_segments, 6) each, lower and upper [vx vy vz ux uy uz]
    (1, 1/m): x* +- eps for v (vz also >= MIN_STRETCH), +- eps / r0 for u, with
    eps = arm.max_actuator_strain and r0 the largest undeformed radius of the segment's nodes."""
    eps = float(arm.max_actuator_strain)
    r0 = np.array([float(np.max(arm.radius(arm.arc_length(arm.segment_nodes(k)))))
                   for k in range(1, arm.n_segments + 1)])
    half = np.empty((arm.n_segments, 6))
    half[:, :3] = eps
    half[:, 3:] = (eps / r0)[:, None]
    lower, upper = kin.UNDEFORMED - half, kin.UNDEFORMED + half
    lower[:, 2] = np.maximum(lower[:, 2], MIN_STRETCH)
    return lower, upper


def _finite_vector(value, size: int, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise _Invalid(f"{name} must be {size} numbers, got {value!r}") from None
    if v.shape != (size,):
        raise _Invalid(f"{name} must be {size} numbers, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise _Invalid(f"{name} must be finite, got {v.tolist()}")
    return v
