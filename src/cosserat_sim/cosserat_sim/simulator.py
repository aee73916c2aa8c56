"""RodSimulator: a clamped-free Cosserat rod stepped with BDF-alpha in time, RK4 in arc length and
shooting on the base wrench (Till, Aloi & Rucker 2019; the paper's eqs. 1-9). Imports no ROS.

API: docs/interfaces.md. Node arrays have N+1 rows (node 0 = clamped base); strains
[vx, vy, vz, ux, uy, uz] and actuation [fx, fy, fz, mx, my, mz] in the local frame.

The plant is hardware's stand-in: it takes an arm description, actuator commands and loads, and
nothing else. What a real arm does by itself it computes from its own state:
- its cross-section follows its own stretch (incompressible, A/A0 = 1/|v| at every stage point),
  updated from the last committed step (kernel_law.update_sections): within a step the sections are
  those of t_i, which is also what a sampled controller measures at t_i, and the shooting
  Jacobian stays that of a fixed constitutive law; mass per reference length stays rho A0;
- node j's actuation shapes the material it owns (``actuation_profile``): by default its
  command is an active strain K_j^-1 sigma_j, interpolated linearly between the nodes of the
  node's own segment (never across a segment boundary) and applied as K(s) times that strain, so
  the strain between nodes follows the commanded field whatever the taper.
Interval j (node j-1 -> node j) uses node j's external load; the tapered radius is evaluated at
each stage's own s.

This module holds the system assembly and the time scheme (one BDF-alpha step per step());
the retries and the statics are simulator_solve's, the outputs simulator_outputs', the compiled
physics the kernel modules' (kernel.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arm_interface.description import ArmDescription, bdf_coefficients, section_properties

from . import kernel_layout as lay
from .errors import InputError, SolverError, SolveStatus
from .kernel import advance, new_work_arrays
from .kernel_law import update_sections
from .simulator_outputs import RodOutputs
from .simulator_solve import RodSolve, StepReport

__all__ = ["RodSimulator", "StepReport", "SolveStatus", "SolverError"]

#: each stage point's position within its interval, in units of ds (kernel_layout)
_STAGE_OFFSETS = np.array([0.0, 0.5, 0.5, 1.0, 1.0])
#: how node j's command acts over its interval (RodSimulator actuation_profile)
#: interpolated: active strain, linear within the node's own segment (the default);
#: active_strain: active strain held over interval j; node: stress sigma_j held over interval j
ACTUATION_PROFILES: tuple[str, ...] = ("interpolated", "active_strain", "node")


@dataclass
class _Snapshot:
    time: float
    step_index: int
    arrays: dict


class RodSimulator(RodSolve, RodOutputs):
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
        self._stage_node = np.repeat(np.arange(1, n + 1), lay.STAGES_PER_INTERVAL)
        # node j is reported from the end point of interval j, node 0 from stage 0 of interval 1
        end_rows = np.arange(n) * lay.STAGES_PER_INTERVAL + lay.END_NODE
        self._node_rows = np.concatenate([[0], end_rows])
        mat = arm.material
        r0 = arm.base_radius
        ei = mat.youngs_modulus * 0.25 * math.pi * r0**4
        self._prm = np.zeros(lay.N_PRM)
        self._prm[lay.P_DS] = arm.ds
        self._prm[lay.P_SCALE_N] = ei / arm.length**2
        self._prm[lay.P_SCALE_M] = ei / arm.length
        self._prm[lay.P_TIP_MASS] = arm.tip_mass
        self._prm[lay.P_GRAVITY:lay.P_GRAVITY + 3] = arm.environment.gravity
        self._prm[lay.P_LOAD_SCALE] = 1.0
        self._prm[lay.P_DIST] = 1.0 if arm.actuation_model == "distributed_load" else 0.0
        self._prm[lay.P_STRAIN_PROFILE] = 0.0 if actuation_profile == "node" else 1.0
        self._compensation = 0
        rows = n * lay.STAGES_PER_INTERVAL
        self._act = np.zeros((n + 1, lay.N_ACT))
        self._sact = np.zeros((rows, lay.N_ACT))
        self._amap, self._afrac = self._actuation_map(actuation_profile)
        self._node_sp_row = np.concatenate([[0], end_rows]).astype(np.int64)
        self._ext = np.zeros((n + 1, lay.N_WRENCH))
        self._sp0 = np.zeros((rows, lay.N_SP))
        self._sp = np.zeros((rows, lay.N_SP))
        self._stage_scale = np.ones(rows)
        self._build_sections()
        self._sd = np.zeros((rows, lay.N_SD))
        self._xs = np.zeros((rows, lay.N_STAGE_VALUES))
        self._xc = np.zeros((rows, lay.N_STAGE_VALUES))  # v - v*, u, q, w: zero at rest
        self._xp = self._xc.copy()
        self._xt = np.zeros((rows, lay.N_STAGE_VALUES))
        self._y = np.zeros((n + 1, lay.N_STATE))
        self._y[:, lay.Y_P + 2] = np.arange(n + 1) * arm.ds
        self._y[:, lay.Y_H] = 1.0
        self._ys = self._y.copy()  # sweep scratch; _y holds the committed state
        self._z = np.zeros(lay.N_WRENCH)
        self._zhist = np.zeros((3, lay.N_WRENCH))
        self._nhist = np.zeros(1, dtype=np.int64)
        self._jac = np.zeros((lay.N_WRENCH, lay.N_WRENCH))
        self._jstate = np.zeros(1, dtype=np.int64)
        self._work, self._nw = new_work_arrays()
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
        amap = np.zeros((n * lay.STAGES_PER_INTERVAL, 2), dtype=np.int64)
        afrac = np.zeros((n * lay.STAGES_PER_INTERVAL, 2))
        per = max(arm.nodes_per_segment, 1)
        for j in range(1, n + 1):
            # the nodes of j's segment (nodes past the last whole segment form a group of their own)
            first = (j - 1) // per * per + 1
            last = min(first + per - 1, n)
            for k, f in enumerate(_STAGE_OFFSETS):
                row = (j - 1) * lay.STAGES_PER_INTERVAL + k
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
        sp[:, lay.SP_KSE:lay.SP_KSE + 3] = props.shear_extension_stiffness
        sp[:, lay.SP_KBT:lay.SP_KBT + 3] = props.bending_torsion_stiffness
        sp[:, lay.SP_BSE:lay.SP_BSE + 3] = props.shear_extension_damping
        sp[:, lay.SP_BBT:lay.SP_BBT + 3] = props.bending_torsion_damping
        sp[:, lay.SP_RHOA] = props.mass_per_length
        sp[:, lay.SP_RHOJ:lay.SP_RHOJ + 3] = props.inertia_per_length
        diameter = 2.0 * self._r_stage
        sp[:, lay.SP_DRAG:lay.SP_DRAG + 3] = (0.5 * env.fluid_density * diameter[:, None]
                                          * np.asarray(env.drag_coefficients)[None, :])
        buoyant = (arm.material.density - env.fluid_density) * props.area
        sp[:, lay.SP_WEIGHT:lay.SP_WEIGHT + 3] = buoyant[:, None] * np.asarray(env.gravity)[None, :]

    def _update_sections(self) -> None:
        update_sections(self._sp0, self._xc, self._sp, self._stage_scale, self._n)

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
        act = self._act
        act[:, lay.ACT_OFFSET:lay.ACT_OFFSET + 6] = self._node_array(offset, 6, "actuation offset")
        act[:, lay.ACT_STRAIN_GAIN:lay.ACT_STRAIN_GAIN + 6] = 0.0 if strain_gain is None else \
            self._node_array(strain_gain, 6, "strain gain")
        act[:, lay.ACT_RATE_GAIN:lay.ACT_RATE_GAIN + 6] = 0.0 if rate_gain is None else \
            self._node_array(rate_gain, 6, "rate gain")

    def set_environment_compensation(self, on: bool) -> None:
        """Cancel gravity and drag inside the sweep (paper-literal -f_e of distributed_load)."""
        self._compensation = 1 if on else 0

    def set_tip_load(self, force, moment) -> None:
        """Point force (3,) N and moment (3,) N m at the tip, global frame."""
        f = np.asarray(force, dtype=float)
        m = np.asarray(moment, dtype=float)
        if f.shape != (3,) or m.shape != (3,):
            raise InputError(f"tip force and moment must have shape (3,), got {f.shape}, {m.shape}")
        self._prm[lay.P_TIP_F:lay.P_TIP_F + 3] = f
        self._prm[lay.P_TIP_M:lay.P_TIP_M + 3] = m

    def set_external_load(self, force, moment) -> None:
        """Distributed external force (N+1, 3) N/m and moment (N+1, 3) N m/m, global, per interval
        (row j acts on interval j, row 0 ignored)."""
        self._ext[:, lay.W_N:lay.W_N + 3] = self._node_array(force, 3, "external force")
        self._ext[:, lay.W_M:lay.W_M + 3] = self._node_array(moment, 3, "external moment")

    # ---- solving ---------------------------------------------------------------------------
    def _run(self, coef: np.ndarray, max_iter: int, extrapolate: int):
        status, it, sweeps, res = advance(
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
        if status != lay.CONVERGED:
            status, it, sweeps, res, retries = self._retry_step(status, it, sweeps, res)
        self._update_sections()
        self._time += self._dt
        self._step_index += 1
        rep = StepReport(SolveStatus(status), it, res, sweeps, retries, self._time)
        self.last_report = rep
        return rep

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

