"""RodSimulator: a clamped-free Cosserat rod stepped with BDF-alpha in time, RK4 in arc length and
shooting on the base wrench (Till, Aloi & Rucker 2019; the paper's eqs. 1-9). Imports no ROS.

API: docs/interfaces.md. Node arrays have N+1 rows (node 0 = clamped base); strains
[vx, vy, vz, ux, uy, uz] and actuation [fx, fy, fz, mx, my, mz] in the local frame.

The plant is hardware's stand-in: it takes an arm description, actuator commands and loads, and
nothing else. What a real arm does by itself it computes from its own state:
- its cross-section follows its own stretch (incompressible, A/A0 = 1/|v| at every stage point),
  updated from the last committed step (kernel.update_sections): within a step the sections are
  those of t_i, which is also what a sampled controller measures at t_i, and the shooting
  Jacobian stays that of a fixed constitutive law; mass per reference length stays rho A0;
- node j's actuation shapes the material it owns (``actuation_profile``): by default its
  command is an active strain K_j^-1 sigma_j, interpolated linearly between the nodes of the
  node's own segment (never across a segment boundary) and applied as K(s) times that strain, so
  the strain between nodes follows the commanded field whatever the taper.
Interval j (node j-1 -> node j) uses node j's external load; the tapered radius is evaluated at
each stage's own s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arm_interface.description import ArmDescription, bdf_coefficients, section_properties

from . import kernel as K
from .errors import InputError, SolveStatus, SolverError

__all__ = ["RodSimulator", "StepReport", "SolveStatus", "SolverError"]

_STAGE_OFFSETS = np.array([0.0, 0.5, 0.5, 1.0, 1.0])
#: sub-step counts tried (backward Euler) when a step does not converge
_SUBSTEP_RETRIES = (2, 4, 8)
#: load-stepping homotopies tried when a static solve does not converge
_LOAD_STEPS = (4, 16, 64)
#: how node j's command acts over its interval (RodSimulator actuation_profile)
#: interpolated: active strain, linear within the node's own segment (the default);
#: active_strain: active strain held over interval j; node: stress sigma_j held over interval j
ACTUATION_PROFILES: tuple[str, ...] = ("interpolated", "active_strain", "node")


@dataclass
class StepReport:
    """Outcome of one solve. residual is the scaled max-norm tip residual (dimensionless)."""

    status: SolveStatus
    iterations: int
    residual: float
    sweeps: int
    retries: int
    time: float


@dataclass
class _Snapshot:
    time: float
    step_index: int
    arrays: dict


def _quat_to_rot(h: np.ndarray) -> np.ndarray:
    """(M, 4) unit quaternions (w, x, y, z) -> (M, 3, 3) rotation matrices."""
    w, x, y, z = h[:, 0], h[:, 1], h[:, 2], h[:, 3]
    r = np.empty((h.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


class RodSimulator:
    """Dynamic Cosserat rod of an ArmDescription, clamped at s = 0 along global +z.

    tolerance: on the scaled tip residual (force / (EI/L^2), moment / (EI/L), base EI), max-norm.
    max_iterations: Newton/LM iterations per attempt. extrapolate: warm start of the base wrench,
    0: the previous step's, 1: linear extrapolation of the last two, 2: quadratic of the last
    three. refresh_ratio: the
    reused Jacobian is refreshed when an iteration reduces the residual by less than this factor.
    actuation_profile: one of ACTUATION_PROFILES (module docstring); the distributed_load model
    always holds each node's load over its interval (the paper's literal eq. 10).
    """

    def __init__(self, arm: ArmDescription, *, tolerance: float = 1e-10, max_iterations: int = 30,
                 extrapolate: int = 2, refresh_ratio: float = 0.5,
                 actuation_profile: str = "interpolated"):
        if not isinstance(arm, ArmDescription):
            raise InputError(f"arm must be an ArmDescription, got {type(arm).__name__}")
        if arm.n_nodes < 1:
            raise InputError(f"n_nodes must be >= 1, got {arm.n_nodes}")
        if not (arm.length > 0 and arm.base_radius > 0 and arm.tip_radius > 0):
            raise InputError("length and radii must be > 0 m")
        if arm.actuation_model not in ("active_stress", "distributed_load"):
            raise InputError(f"unknown actuation_model {arm.actuation_model!r}")
        if not tolerance > 0:
            raise InputError(f"tolerance must be > 0, got {tolerance}")
        if max_iterations < 1:
            raise InputError(f"max_iterations must be >= 1, got {max_iterations}")
        if actuation_profile not in ACTUATION_PROFILES:
            raise InputError(f"unknown actuation_profile {actuation_profile!r}; expected one of "
                             f"{ACTUATION_PROFILES}")
        if arm.actuation_model == "distributed_load":
            actuation_profile = "node"
        self.actuation_profile = actuation_profile
        self._arm = arm
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        if int(extrapolate) not in (0, 1, 2):
            raise InputError(f"extrapolate must be 0, 1 or 2, got {extrapolate}")
        self.extrapolate = int(extrapolate)
        self.refresh_ratio = float(refresh_ratio)
        n = arm.n_nodes
        self._n = n
        self._dt = float(arm.dt)
        c = bdf_coefficients(arm.dt, arm.bdf_alpha)
        self._coef = np.array([c.c0, c.c1, c.c2, c.d1])
        self._tau = arm.resolved_damping_time
        if not self._tau >= 0:
            raise InputError(f"damping time must be >= 0 s, got {self._tau}")
        self._s_stage = (np.arange(n)[:, None] + _STAGE_OFFSETS[None, :]).ravel() * arm.ds
        self._r_stage = arm.radius(self._s_stage)
        self._stage_node = np.repeat(np.arange(1, n + 1), K.STAGES_PER_INTERVAL)
        # node j is reported from the end point of interval j, node 0 from stage 0 of interval 1
        self._node_rows = np.concatenate([[0], np.arange(n) * K.STAGES_PER_INTERVAL + 4])
        mat = arm.material
        r0 = arm.base_radius
        ei = mat.youngs_modulus * 0.25 * math.pi * r0**4
        self._prm = np.zeros(K.N_PRM)
        self._prm[K.P_DS] = arm.ds
        self._prm[K.P_SCALE_N] = ei / arm.length**2
        self._prm[K.P_SCALE_M] = ei / arm.length
        self._prm[K.P_TIP_MASS] = arm.tip_mass
        self._prm[K.P_GRAVITY:K.P_GRAVITY + 3] = arm.environment.gravity
        self._prm[K.P_LOAD_SCALE] = 1.0
        self._prm[K.P_DIST] = 1.0 if arm.actuation_model == "distributed_load" else 0.0
        self._prm[K.P_STRAIN_PROFILE] = 0.0 if actuation_profile == "node" else 1.0
        self._compensation = 0
        rows = n * K.STAGES_PER_INTERVAL
        self._act = np.zeros((n + 1, 18))
        self._sact = np.zeros((rows, 18))
        self._amap, self._afrac = self._actuation_map(actuation_profile)
        self._node_sp_row = np.concatenate([[0], np.arange(n) * K.STAGES_PER_INTERVAL + 4]
                                           ).astype(np.int64)
        self._ext = np.zeros((n + 1, 6))
        self._sp0 = np.zeros((rows, K.N_SP))
        self._sp = np.zeros((rows, K.N_SP))
        self._stage_scale = np.ones(rows)
        self._build_sections()
        self._sd = np.zeros((rows, K.N_SD))
        self._xs = np.zeros((rows, K.N_STAGE_VALUES))
        self._xc = np.zeros((rows, K.N_STAGE_VALUES))  # v - v*, u, q, w: zero at rest
        self._xp = self._xc.copy()
        self._xt = np.zeros((rows, K.N_STAGE_VALUES))
        self._y = np.zeros((n + 1, K.N_STATE))
        self._y[:, 2] = np.arange(n + 1) * arm.ds
        self._y[:, 3] = 1.0
        self._ys = self._y.copy()  # sweep scratch; _y holds the committed state
        self._z = np.zeros(6)
        self._zhist = np.zeros((3, 6))
        self._nhist = np.zeros(1, dtype=np.int64)
        self._jac = np.zeros((6, 6))
        self._jstate = np.zeros(1, dtype=np.int64)
        self._work, self._nw = K.new_work_arrays()
        self._update_sections()
        self._time = 0.0
        self._step_index = 0
        self.last_report: StepReport | None = None

    # ---- configuration --------------------------------------------------------------------
    @property
    def arm(self) -> ArmDescription:
        return self._arm

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._time

    @property
    def step_index(self) -> int:
        """Number of time steps taken."""
        return self._step_index

    @property
    def n_nodes(self) -> int:
        """N (node arrays have N+1 rows)."""
        return self._n

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def damping_time(self) -> float:
        """Kelvin-Voigt tau in use, s."""
        return self._tau

    def _actuation_map(self, profile: str) -> tuple[np.ndarray, np.ndarray]:
        """Stage point -> (two nodes, two weights) of the actuation it takes (kernel
        stage_actuation): amap (5N, 2) int, afrac (5N, 2)."""
        arm, n = self._arm, self._n
        amap = np.zeros((n * K.STAGES_PER_INTERVAL, 2), dtype=np.int64)
        afrac = np.zeros((n * K.STAGES_PER_INTERVAL, 2))
        per = max(arm.nodes_per_segment, 1)
        for j in range(1, n + 1):
            # the nodes of j's segment (nodes past the last whole segment form a group of their own)
            first = (j - 1) // per * per + 1
            last = min(first + per - 1, n)
            for k, f in enumerate(_STAGE_OFFSETS):
                row = (j - 1) * K.STAGES_PER_INTERVAL + k
                if profile != "interpolated" or first == last:
                    amap[row], afrac[row] = (j, j), (1.0, 0.0)
                elif j > first:  # both ends of the interval are this segment's nodes
                    amap[row], afrac[row] = (j - 1, j), (1.0 - f, f)
                else:  # the segment's first interval: continue its own first two nodes' line
                    amap[row], afrac[row] = (j, j + 1), (2.0 - f, f - 1.0)
        return amap, afrac

    def _build_sections(self) -> None:
        """Undeformed sections at the stage points (sp0); _update_sections scales them."""
        arm = self._arm
        props = section_properties(arm.material, self._r_stage, self._tau, 1.0)
        env = arm.environment
        sp = self._sp0
        sp[:, K.SP_KSE:K.SP_KSE + 3] = props.shear_extension_stiffness
        sp[:, K.SP_KBT:K.SP_KBT + 3] = props.bending_torsion_stiffness
        sp[:, K.SP_BSE:K.SP_BSE + 3] = props.shear_extension_damping
        sp[:, K.SP_BBT:K.SP_BBT + 3] = props.bending_torsion_damping
        sp[:, K.SP_RHOA] = props.mass_per_length
        sp[:, K.SP_RHOJ:K.SP_RHOJ + 3] = props.inertia_per_length
        diameter = 2.0 * self._r_stage
        sp[:, K.SP_DRAG:K.SP_DRAG + 3] = (0.5 * env.fluid_density * diameter[:, None]
                                          * np.asarray(env.drag_coefficients)[None, :])
        buoyant = (arm.material.density - env.fluid_density) * props.area
        sp[:, K.SP_WEIGHT:K.SP_WEIGHT + 3] = buoyant[:, None] * np.asarray(env.gravity)[None, :]

    def _update_sections(self) -> None:
        K.update_sections(self._sp0, self._xc, self._sp, self._stage_scale, self._n)

    def _node_array(self, value, cols: int | None, name: str) -> np.ndarray:
        shape = (self._n + 1,) if cols is None else (self._n + 1, cols)
        a = np.asarray(value, dtype=float)
        if a.shape != shape:
            raise InputError(f"{name} must have shape {shape}, got {a.shape}")
        return a

    def set_actuation(self, offset, strain_gain=None, rate_gain=None) -> None:
        """Per-node affine actuation a = offset - strain_gain * x - rate_gain * x_t, each (N+1, 6)
        (row 0 ignored). active_stress: a = (sigma_n N, sigma_m N m); distributed_load: local
        force N/m and moment N m/m."""
        self._act[:, 0:6] = self._node_array(offset, 6, "actuation offset")
        self._act[:, 6:12] = 0.0 if strain_gain is None else self._node_array(
            strain_gain, 6, "strain gain")
        self._act[:, 12:18] = 0.0 if rate_gain is None else self._node_array(
            rate_gain, 6, "rate gain")

    def set_environment_compensation(self, on: bool) -> None:
        """Cancel gravity and drag inside the sweep (paper-literal -f_e of distributed_load)."""
        self._compensation = 1 if on else 0

    def set_tip_load(self, force, moment) -> None:
        """Point force (3,) N and moment (3,) N m at the tip, global frame."""
        f = np.asarray(force, dtype=float)
        m = np.asarray(moment, dtype=float)
        if f.shape != (3,) or m.shape != (3,):
            raise InputError(f"tip force and moment must have shape (3,), got {f.shape}, {m.shape}")
        self._prm[K.P_TIP_F:K.P_TIP_F + 3] = f
        self._prm[K.P_TIP_M:K.P_TIP_M + 3] = m

    def set_external_load(self, force, moment) -> None:
        """Distributed external force (N+1, 3) N/m and moment (N+1, 3) N m/m, global, per interval
        (row j acts on interval j, row 0 ignored)."""
        self._ext[:, 0:3] = self._node_array(force, 3, "external force")
        self._ext[:, 3:6] = self._node_array(moment, 3, "external moment")

    # ---- solving ---------------------------------------------------------------------------
    def _run(self, coef: np.ndarray, max_iter: int, extrapolate: int):
        status, it, sweeps, res = K.advance(
            coef, self._sp, self._act, self._amap, self._afrac, self._node_sp_row, self._sact,
            self._ext, self._xc, self._xp, self._xt, self._sd,
            self._prm, self._n, self._compensation, self._z, self._zhist, self._nhist,
            self._jac, self._jstate, self._xs, self._ys, self._y, self._work, self._nw,
            self.tolerance,
            max_iter, self.refresh_ratio, int(extrapolate))
        return int(status), int(it), int(sweeps), float(res)

    def step(self) -> StepReport:
        """Advance one dt. Retries (fresh Jacobian with LM and max(3 max_iterations, 50)
        iterations, from a linear warm start and then from the last base wrench, then
        backward-Euler sub-steps dt/2, dt/4, dt/8) before raising SolverError."""
        status, it, sweeps, res = self._run(self._coef, self.max_iterations, self.extrapolate)
        retries = 0
        if status != K.CONVERGED:
            status, it, sweeps, res, retries = self._retry_step(status, it, sweeps, res)
        self._update_sections()
        self._time += self._dt
        self._step_index += 1
        rep = StepReport(SolveStatus(status), it, res, sweeps, retries, self._time)
        self.last_report = rep
        return rep

    @property
    def _retry_iterations(self) -> int:
        return max(3 * self.max_iterations, 50)

    def _bad_inputs(self) -> str | None:
        """Name of the first non-finite input, if any (checked only after a failure)."""
        checks = (("tip load", self._prm[K.P_TIP_F:K.P_TIP_MASS + 1]),
                  ("actuation", self._act[1:]), ("external load", self._ext[1:]))
        for name, a in checks:
            if not np.all(np.isfinite(a)):
                return name
        return None

    def _retry_step(self, status, it, sweeps, res):
        bad = self._bad_inputs() if status == K.NOT_FINITE else None
        if bad is not None:
            raise SolverError(step=self._step_index + 1, time=self._time + self._dt,
                              residual=res, iterations=it,
                              reason=f"non-finite input ({bad}); not retried",
                              status=SolveStatus(status), retries=0)
        total_sweeps = sweeps
        retries = 0
        # the same scheme from the other warm starts first: the sub-steps below are backward
        # Euler, whose damping rate is not the BDF-alpha rate a controller feeds forward (shear
        # on a plant with 0.7 E: where a linear warm start converges, the sub-steps answered with
        # twice the reference's shear; tests/test_robustness.py)
        for warm_start in range(min(self.extrapolate, 1), -1, -1):
            retries += 1
            status, it, sweeps, res = self._run(self._coef, self._retry_iterations, warm_start)
            total_sweeps += sweeps
            if status == K.CONVERGED:
                return status, it, total_sweeps, res, retries
        saved = self.snapshot()
        for n_sub in _SUBSTEP_RETRIES:
            retries += 1
            self.restore(saved)
            h = self._dt / n_sub
            coef = np.array([1.0 / h, -1.0 / h, 0.0, 0.0])
            start = self._xc.copy()
            ok = True
            for _ in range(n_sub):
                self._nhist[0] = 0
                status, it, sweeps, res = self._run(coef, self._retry_iterations, 0)
                total_sweeps += sweeps
                if status != K.CONVERGED:
                    ok = False
                    break
            if ok:
                self._xp[:] = start
                self._zhist[1:] = saved.arrays["_zhist"][:2]
                self._nhist[0] = saved.arrays["_nhist"][0] + 1
                self._jstate[0] = 0
                return status, it, total_sweeps, res, retries
        self.restore(saved)
        raise SolverError(step=self._step_index + 1, time=self._time + self._dt, residual=res,
                          iterations=it, reason=SolveStatus(status).reason,
                          status=SolveStatus(status), retries=retries)

    def _static_attempt(self, lam: float, max_iter: int):
        self._prm[K.P_LOAD_SCALE] = lam
        zeros = np.zeros(4)
        status, it, sweeps, res = self._run(zeros, max_iter, 0)
        return status, it, sweeps, res

    def solve_static(self, max_section_rounds: int = 50) -> StepReport:
        """Equilibrium with no inertia and no damping (c0 = 0, no history), warm-started from the
        current base wrench; falls back to load stepping (4, 16, 64 steps). The sections follow
        the equilibrium's own stretch: the solve is repeated with the sections of the last
        solution until they change by less than 1e-14 (a fixed point; at most
        max_section_rounds). Sets the history so that the following step() starts at rest from
        this equilibrium. Time is unchanged."""
        rep = self._solve_static_once()
        for _ in range(max_section_rounds):
            before = self._stage_scale.copy()
            self._update_sections()
            if np.max(np.abs(self._stage_scale - before)) < 1e-14:
                break
            again = self._solve_static_once()
            rep = StepReport(again.status, again.iterations, again.residual,
                             rep.sweeps + again.sweeps, rep.retries + again.retries, self._time)
        self.last_report = rep
        return rep

    def _solve_static_once(self) -> StepReport:
        """One static solve with the sections in force (solve_static)."""
        saved = self.snapshot(with_sections=False)
        total_sweeps = 0
        retries = 0
        try:
            status, it, sweeps, res = self._static_attempt(1.0, self.max_iterations)
            total_sweeps += sweeps
            for n_load in _LOAD_STEPS:
                if status == K.CONVERGED or self._bad_inputs() is not None:
                    break
                retries += 1
                self.restore(saved)
                self._z[:] = 0.0
                self._jstate[0] = 0
                for k in range(1, n_load + 1):
                    status, it, sweeps, res = self._static_attempt(k / n_load,
                                                                   self._retry_iterations)
                    total_sweeps += sweeps
                    if status != K.CONVERGED:
                        break
        finally:
            self._prm[K.P_LOAD_SCALE] = 1.0
        if status != K.CONVERGED:
            self.restore(saved)
            bad = self._bad_inputs()
            reason = SolveStatus(status).reason if bad is None else f"non-finite input ({bad})"
            raise SolverError(step=-1, time=self._time, residual=res, iterations=it,
                              reason=reason, status=SolveStatus(status), retries=retries)
        # advance() committed a dynamic-style history; make it a state at rest
        K.commit_static(self._xs, self._xc, self._xp, self._xt, self._n)
        self._zhist[:] = self._z
        self._nhist[0] = 3
        return StepReport(SolveStatus(status), it, res, total_sweeps, retries, self._time)

    # ---- state -----------------------------------------------------------------------------
    _STATE_ARRAYS = ("_xc", "_xp", "_xt", "_y", "_z", "_zhist", "_nhist", "_jac", "_jstate",
                     "_xs")

    def snapshot(self, with_sections: bool = True) -> _Snapshot:
        """Exact copy of the dynamic state (time, history, solution, solver warm start, and the
        sections in force). Loads and actuation are inputs and are not part of it."""
        names = self._STATE_ARRAYS + (("_sp", "_stage_scale") if with_sections else ())
        return _Snapshot(self._time, self._step_index,
                         {k: getattr(self, k).copy() for k in names})

    def restore(self, snap: _Snapshot) -> None:
        """Return to a snapshot() state."""
        self._time = snap.time
        self._step_index = snap.step_index
        for k, v in snap.arrays.items():
            getattr(self, k)[...] = v

    @property
    def strains(self) -> np.ndarray:
        """(N+1, 6) [v, u] local, at the nodes (v dimensionless, u 1/m)."""
        x = self._xc[self._node_rows, 0:6].copy()
        x[:, 2] += 1.0
        return x

    @property
    def strain_rates(self) -> np.ndarray:
        """(N+1, 6) BDF-alpha rates of the strains, 1/s (v_t) and 1/(m s) (u_t)."""
        return self._xt[self._node_rows, 0:6].copy()

    @property
    def positions(self) -> np.ndarray:
        """(N+1, 3) backbone positions p, global, m."""
        return self._y[:, 0:3].copy()

    @property
    def quaternions(self) -> np.ndarray:
        """(N+1, 4) unit quaternions (w, x, y, z) of R (local -> global)."""
        return self._y[:, 3:7].copy()

    @property
    def rotations(self) -> np.ndarray:
        """(N+1, 3, 3) rotation matrices R (columns: local axes in the global frame)."""
        return _quat_to_rot(self._y[:, 3:7])

    @property
    def internal_force(self) -> np.ndarray:
        """(N+1, 3) n, global, N."""
        return self._y[:, 7:10].copy()

    @property
    def internal_moment(self) -> np.ndarray:
        """(N+1, 3) m, global, N m."""
        return self._y[:, 10:13].copy()

    @property
    def velocities(self) -> np.ndarray:
        """(N+1, 3) q, local, m/s."""
        return self._y[:, 13:16].copy()

    @property
    def angular_velocities(self) -> np.ndarray:
        """(N+1, 3) w, local, rad/s."""
        return self._y[:, 16:19].copy()

    @property
    def base_wrench(self) -> np.ndarray:
        """(6,) n(0) N, m(0) N m, global (the shooting unknowns, unscaled)."""
        z = self._z.copy()
        z[:3] *= self._prm[K.P_SCALE_N]
        z[3:] *= self._prm[K.P_SCALE_M]
        return z

    @property
    def area_scale(self) -> np.ndarray:
        """(N+1,) A/A0 = 1/|v| at the nodes, from the plant's own stretch (the sections in force
        for the next step)."""
        return self._stage_scale[self._node_rows].copy()

    @property
    def total_mass(self) -> float:
        """Mass of the rod, kg: the integral of the mass per reference length over the reference
        length (RK4 stage weights, exact for the linear taper's quadratic rho A0), plus the tip
        mass."""
        rho_a = self._sp[:, K.SP_RHOA].reshape(self._n, K.STAGES_PER_INTERVAL)
        per_interval = (rho_a[:, 0] + 2.0 * rho_a[:, 1] + 2.0 * rho_a[:, 2] + rho_a[:, 3]) / 6.0
        return float(per_interval.sum() * self._arm.ds + self._arm.tip_mass)

    def section_properties_at_nodes(self):
        """arm_interface SectionProperties at the nodes 0..N with the current area scale."""
        scale = self.area_scale
        s = self._arm.arc_length(np.arange(self._n + 1))
        return section_properties(self._arm.material, self._arm.radius(s), self._tau, scale)
