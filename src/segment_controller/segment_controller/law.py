"""The decentralized inverse-dynamics law of one segment (paper eqs. 10-11, DESIGN.md section 4).

A :class:`SegmentController` is built from its own :class:`SegmentDescription` alone (its nodes'
undeformed radii, the material, tau, dt, the BDF parameter and the actuation model). Gains at each
node come from that node's own current cross-section, which the controller computes from its own
*measured* stretch, as the plant's incompressible section does: A = pi r^2 / |v| and I, J scale
with (A/A0)^2 (no reference, no other segment). All arrays
have one row per node of the segment, 6 columns: strains x = (v, u) = ``[vx, vy, vz, ux, uy, uz]``
(1, 1/m) and actuation a = ``[fx, fy, fz, mx, my, mz]`` in the local frame.

With K = (Kse, Kbt), B = (Bse, Bbt) = tau K, x* = (0, 0, 1, 0, 0, 0) and the per-component
coefficients p = (p1, p1, p1, p2, p2, p2), v = (v1, ..., v2, ...), km = (km1, ..., km2, ...):

- ``active_stress`` (a = sigma: N and N m, the active stress of R^T n = Kse(v - v*) + Bse v_t -
  sigma_n and likewise for m):
  a = K (xbar - x*) + B xbar_t + km M xbar_tt + p K (xbar - x) + v B (xbar_t - x_t).
  The first two terms invert the constitutive law (the stress that holds xbar), the rest is the
  paper's PD (Kp = p K, Kv = v B) and its optional acceleration feedforward.
- ``distributed_load`` (paper-literal eq. 10 in the local frame, N/m and N m/m):
  a = km M xbar_tt + v B (xbar_t - x_t) + p K (xbar - x).
  The simulator, which knows R, applies f = R a[:3], l = R a[3:] and the paper's -f_l - f_e
  compensation (RodSimulator.set_environment_compensation); the controller does not see R.

M = (rho A, rho A, rho A, rho I, rho I, rho 2I) per unit length (kg/m, kg m): Km1 = km1 rho A and
Km2 = km2 rho J as the paper says. The paper leaves Km's units open; km carries whatever makes
km M xbar_tt a force/moment of the model (m^2 for active_stress, m for distributed_load).
km = 0 by default; p = v = 0 is allowed (feedforward only).

Timing: ``implicit`` (paper Algorithm 1) hands the simulator the law in affine form
a = offset - strain_gain * x - rate_gain * x_t (:meth:`SegmentController.affine_law`), which the
simulator solves inside its spatial sweep. ``sampled`` computes one command from the state at t_i
(:meth:`SegmentController.command`), held over t_i -> t_{i+1}: the feedforward terms use the
reference at t_{i+1} (when the command acts), the PD terms the error at t_i. Both evaluate the
same function (:meth:`SegmentController._law`).

Reference rates (``reference_rate='bdf'``, the default): the plant's Kelvin-Voigt damping sees
its BDF-alpha rate x_t(i) = c0 x(i) + c1 x(i-1) + c2 x(i-2) + d1 x_t(i-1), not the analytic one.
So the controller keeps its own reference history at the plant's step times and uses
xbar_t(i) = c0 xbar(i) + c1 xbar(i-1) + c2 xbar(i-2) + d1 xbar_t(i-1). The command that acts in
the simulator's solve at t_{i+1} uses xbar_t(i+1), formed from the references at t_{i+1}, t_i,
t_{i-1}: in both timings this is the rate of the reference passed for t_{i+1} (affine_law's
reference, command's reference_next), and when the plant's history equals the reference history
the feedforward holds x = xbar exactly. Command's PD compares x_t(i) with xbar_t(i), the rate
formed one step earlier. The history starts at rest on the first reference seen (or the one
given to :meth:`SegmentController.reset`): xbar(i-1) = xbar(i-2) = xbar(first), xbar_t = 0, the
same start as a simulator released from rest. In implicit timing the first affine_law is for
t_1, so call reset(reference at t_0) first, or the history starts one step late (at t_1).
In sampled timing the first command's reference_now (t_0) starts it. References must then
come at consecutive steps t, t + dt, ... (a repeated time reuses its entry): affine_law raises
on a gap; command, which runs in a distributed node that may miss a sample, restarts the
history at rest on reference_now instead and counts it (history_restarts).
``reference_rate='analytic'`` uses the reference's own strain_rate instead. Accelerations are
always the reference's analytic ones.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Mapping

import numpy as np

from arm_interface.description import (
    ACTUATION_MODELS,
    SegmentDescription,
    bdf_coefficients,
    segment_section_properties,
)

from .adaptation import FeedforwardAdaptation

if TYPE_CHECKING:
    from reference_gen.scenarios import SegmentReference

TIMINGS: tuple[str, ...] = ("sampled", "implicit")
REFERENCE_RATES: tuple[str, ...] = ("bdf", "analytic")
#: how command() does the bare law's arithmetic: "python" (numpy) or "compiled"
#: (segment_controller.law_kernel: the same floats in one call instead of about 30 numpy calls;
#: built ahead of time it loads without numba, just in time it costs numba's import once)
LAW_BACKENDS: tuple[str, ...] = ("python", "compiled")
UNDEFORMED_STRAIN = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class ControlGains:
    """Dimensionless gain coefficients of eq. 11: Kp1 = p1 Kse, Kv1 = v1 Bse, Kp2 = p2 Kbt,
    Kv2 = v2 Bbt (the paper uses 1), and Km1 = km1 rho A, Km2 = km2 rho J (default 0).
    All must be finite and >= 0; p = v = 0 is feedforward only."""

    p1: float = 1.0
    v1: float = 1.0
    p2: float = 1.0
    v2: float = 1.0
    km1: float = 0.0
    km2: float = 0.0
    #: integral gains (1/s): K_I1 = i1 Kse, K_I2 = i2 Kbt on the time integral of the strain error.
    #: Not in the paper (0 = the paper's law): it removes the error that internal actuators leave
    #: under loads they cannot cancel (gravity, drag), using only the segment's own strains.
    i1: float = 0.0
    i2: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                                 np.integer)):
                raise ValueError(f"ControlGains.{f.name} must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"ControlGains.{f.name} must be finite and >= 0, got {value}")
            object.__setattr__(self, f.name, value)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, float]) -> "ControlGains":
        """Gains from a config mapping (e.g. ROS parameters); unknown keys are an error."""
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(mapping) - set(names))
        if unknown:
            raise ValueError(f"unknown control gain(s) {unknown}; valid: {', '.join(names)}")
        return cls(**dict(mapping))

    @property
    def proportional(self) -> np.ndarray:
        """(6,) (p1, p1, p1, p2, p2, p2)."""
        return np.repeat([self.p1, self.p2], 3)

    @property
    def derivative(self) -> np.ndarray:
        """(6,) (v1, v1, v1, v2, v2, v2)."""
        return np.repeat([self.v1, self.v2], 3)

    @property
    def acceleration(self) -> np.ndarray:
        """(6,) (km1, km1, km1, km2, km2, km2)."""
        return np.repeat([self.km1, self.km2], 3)

    @property
    def integral(self) -> np.ndarray:
        """(6,) (i1, i1, i1, i2, i2, i2), 1/s."""
        return np.repeat([self.i1, self.i2], 3)


#: Named gain sets. "paper": eq. 11 with p = v = 1, no integral (the paper's law). "integral"
#: (our default): p = 1, v = 0.5, i = 1/s. With the one-sample delay of sampled timing, p = v = 1
#: leaves a closed-loop pole at z = -1 (an undamped alternating mode); v = 0.5 damps it, and the
#: integral removes the error under gravity and drag, which internal actuators cannot cancel
#: (measured by `soft-arm reproduce`: README).
GAIN_PRESETS: dict[str, "ControlGains"] = {}


@dataclass(frozen=True)
class LawMatrices:
    """Diagonal gain matrices of the law at a segment's nodes, each (n, 6) (their diagonals)."""

    stiffness: np.ndarray  #: (Kse, Kbt): N, N m^2
    damping: np.ndarray  #: (Bse, Bbt): N s, N m^2 s
    inertia: np.ndarray  #: (rho A x3, rho I, rho I, rho 2I): kg/m, kg m
    proportional: np.ndarray  #: Kp = p K
    derivative: np.ndarray  #: Kv = v B
    acceleration: np.ndarray  #: Km = km M
    integral: np.ndarray  #: K_I = i K: N/s, N m^2/s


GAIN_PRESETS.update(paper=ControlGains(),
                    integral=ControlGains(p1=1.0, v1=0.5, p2=1.0, v2=0.5, i1=1.0, i2=1.0))
DEFAULT_GAINS = "integral"


LAG_INVERSIONS: tuple[str, ...] = ("full", "feedforward")


@dataclass(frozen=True)
class LawOptions:
    """What the controller knows about its actuators (all off by default: the law as above).

    actuator_lag: tau_a (s) of a first-order actuator lag (cosserat_sim.actuators); > 0 turns on
    the lag-aware feedforward of sampled timing. With the held command u_i the actuator gives
    a(t_{i+1}) = phi a(t_i) + (1 - phi) u_i, phi = exp(-dt/tau_a), so the controller keeps a model
    a_hat of its own actuators' output (from its own past commands) and sends
    ``full``: u_i = (a_d - phi a_hat) / (1 - phi), which makes the lagged output equal the law's
    a_d at t_{i+1} (the reference preview xbar(t_{i+1}) is already in a_d's feedforward); or
    ``feedforward``: only the feedforward part is inverted (a_ff(t_{i+1}) - phi a_ff(t_i)) /
    (1 - phi), the feedback passes through lagged.
    adaptation_time: T_a (s) of the adaptive feedforward (segment_controller.adaptation; sampled
    timing, active_stress; 0: off): the controller learns its own section's modulus scale from
    its own tracking error and feeds forward (1 + theta) (K (xbar - x*) + B xbar_t).
    max_force (N), max_moment (N m): actuator saturation per component (0: none). The command is
    clamped to it, and the integral is not advanced at a node-component whose command is
    saturated in the direction the error would push it (conditional integration, anti-windup).
    """

    actuator_lag: float = 0.0
    lag_inversion: str = "full"
    max_force: float = 0.0
    max_moment: float = 0.0
    adaptation_time: float = 0.0

    def __post_init__(self) -> None:
        for name in ("actuator_lag", "max_force", "max_moment", "adaptation_time"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"LawOptions.{name} must be finite and >= 0, got {value}")
            object.__setattr__(self, name, value)
        if self.lag_inversion not in LAG_INVERSIONS:
            raise ValueError(f"LawOptions.lag_inversion must be one of {LAG_INVERSIONS}, got "
                             f"{self.lag_inversion!r}")

    def limits(self) -> np.ndarray:
        """(6,) saturation per component (inf: none)."""
        f = self.max_force if self.max_force > 0 else math.inf
        m = self.max_moment if self.max_moment > 0 else math.inf
        return np.repeat([f, m], 3)


_NO_OPTIONS = LawOptions()


@dataclass(frozen=True)
class _Sample:
    t: float
    strain: np.ndarray
    rate: np.ndarray
    #: the read-only array the strain was copied from (a cached reference sample's): the same
    #: object again is the same strain without a compare
    source: np.ndarray | None = None


def _same_strain(sample: _Sample, strain: np.ndarray) -> bool:
    return (strain is sample.source and not strain.flags.writeable) or np.array_equal(
        sample.strain, strain)


def _contiguous(a) -> np.ndarray:
    """A C-contiguous, aligned float64 array of ``a`` (itself when it is one: the compiled
    backend's inputs; views on received bytes are often unaligned)."""
    if (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.aligned):
        return a
    return np.array(a, dtype=np.float64, order="C")


def _is_segment_reference(value) -> bool:
    """A reference_gen SegmentReference (checked by name: the law does not import reference_gen)."""
    cls = type(value)
    return cls.__name__ == "SegmentReference" and cls.__module__ == "reference_gen.scenarios"


def _as_state(name: str, value, n: int) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (n, 6):
        raise ValueError(f"{name} must be ({n}, 6) for this segment's {n} nodes, got {a.shape}")
    # one reduction: the sum is finite iff every element is (barring an overflow of the sum,
    # which only values near 1e308 can cause: no strain or rate is that)
    if not math.isfinite(a.sum()):
        raise ValueError(f"{name} has non-finite values")
    return a


class SegmentController:
    """The law of one segment, from that segment's description alone (module docstring).

    segment: the segment's own SegmentDescription; gains: ControlGains; timing: 'sampled' or
    'implicit'; reference_rate: 'bdf' (default) or 'analytic'.
    """

    def __init__(self, segment: SegmentDescription, gains: ControlGains,
                 timing: str = "sampled", reference_rate: str = "bdf",
                 options: LawOptions | None = None, law_backend: str = "python") -> None:
        if not isinstance(segment, SegmentDescription):
            raise TypeError(f"segment must be a SegmentDescription, got {type(segment).__name__}")
        if not isinstance(gains, ControlGains):
            raise TypeError(f"gains must be ControlGains, got {type(gains).__name__}")
        if timing not in TIMINGS:
            raise ValueError(f"timing must be one of {TIMINGS}, got {timing!r}")
        if law_backend not in LAW_BACKENDS:
            raise ValueError(f"law_backend must be one of {LAW_BACKENDS}, got {law_backend!r}")
        if reference_rate not in REFERENCE_RATES:
            raise ValueError(f"reference_rate must be one of {REFERENCE_RATES}, got "
                             f"{reference_rate!r}")
        if segment.actuation_model not in ACTUATION_MODELS:
            raise ValueError(f"segment {segment.segment}: actuation_model must be one of "
                             f"{ACTUATION_MODELS}, got {segment.actuation_model!r}")
        n = len(segment.nodes)
        if n == 0 or len(segment.radius) != n:
            raise ValueError(f"segment {segment.segment}: needs one radius per node, got "
                             f"{len(segment.radius)} radii for {n} nodes")
        radius = np.asarray(segment.radius, dtype=float)
        if not np.all(np.isfinite(radius)) or np.any(radius <= 0.0):
            raise ValueError(f"segment {segment.segment}: radii must be finite and > 0")
        if not (math.isfinite(segment.damping_time) and segment.damping_time >= 0.0):
            raise ValueError(f"segment {segment.segment}: damping_time must be finite and >= 0, "
                             f"got {segment.damping_time}")
        options = options if options is not None else LawOptions()
        if not isinstance(options, LawOptions):
            raise TypeError(f"options must be LawOptions, got {type(options).__name__}")
        if options.actuator_lag > 0.0 and timing != "sampled":
            raise ValueError("the lag-aware feedforward (actuator_lag > 0) needs sampled timing")
        if options.adaptation_time > 0.0 and (timing != "sampled"
                                              or segment.actuation_model != "active_stress"):
            raise ValueError("the adaptive feedforward (adaptation_time > 0) needs sampled "
                             "timing and the active_stress actuation model")
        self._options = options
        self._plain = options == _NO_OPTIONS  #: no lag, limits or adaptation: the bare law
        self._phi = math.exp(-segment.dt / options.actuator_lag) if options.actuator_lag else 0.0
        self._limits = options.limits()
        self._limits_on = bool(np.any(np.isfinite(self._limits)))
        self._actuator_model = np.zeros((n, 6))  # a_hat: the actuators' output, N and N m
        self._previous_feedforward: np.ndarray | None = None
        self._segment = segment
        self._gains = gains
        self._timing = timing
        self._reference_rate = reference_rate
        self._bdf = bdf_coefficients(segment.dt, segment.bdf_alpha)
        self._time_tolerance = 1e-6 * segment.dt
        self._history: list[_Sample] = []
        self._history_restarts = 0
        self._error_integral = np.zeros((n, 6))
        self._integrated_until = -math.inf
        self._matrices_cache: tuple[bytes, LawMatrices] | None = None
        # the undeformed sections (n, 6): the law's matrices are these times powers of A/A0
        props = segment_section_properties(segment, 1.0)
        self._stiffness0 = np.hstack([props.shear_extension_stiffness,
                                      props.bending_torsion_stiffness])
        self._inertia0 = np.hstack([np.repeat(props.mass_per_length[:, None], 3, axis=1),
                                    props.inertia_per_length])
        self._gain_p, self._gain_v = gains.proportional, gains.derivative
        self._gain_km, self._gain_i = gains.acceleration, gains.integral
        self._feedback_scale = np.ones(6)  # g on p, v and on the integral's increments
        self._factor = np.empty((n, 6))
        self._has_acceleration_gain = bool(self._gain_km.any())
        self._adaptation = (FeedforwardAdaptation(options.adaptation_time, segment.dt,
                                                  self._gain_p, self._gain_i)
                            if options.adaptation_time > 0.0 else None)
        self._law_backend = law_backend
        self._kernel = None
        if law_backend == "compiled" and timing == "sampled":
            from . import law_kernel

            self._kernel, self._kernel_build = law_kernel.load()
            self._kernel_bdf = np.array([self._bdf.c0, self._bdf.c1, self._bdf.c2,
                                         self._bdf.d1])
            self._kernel_gains = np.empty((5, 6))
            self._refresh_kernel_gains()

    def set_feedback_scale(self, scale) -> None:
        """Scale the feedback by g (6,), 0 < g <= 1 per component, from now on: p and v, and the
        integral's increments (its held value stays: no bump when g changes). The estimator's
        noise level sets it (estimation.SegmentEstimator.feedback_scale); reset() keeps it."""
        g = np.asarray(scale, dtype=float)
        if g.shape != (6,) or not (np.all(np.isfinite(g)) and np.all(g > 0.0)
                                   and np.all(g <= 1.0)):
            raise ValueError(f"feedback scale must be (6,) in (0, 1], got {scale!r}")
        if np.array_equal(g, self._feedback_scale):
            return
        self._feedback_scale = g.copy()
        self._gain_p = self._gains.proportional * g
        self._gain_v = self._gains.derivative * g
        self._matrices_cache = None
        if self._adaptation is not None:
            self._adaptation.set_loop(self._gain_p, self._gains.integral * g)
        if self._kernel is not None:
            self._refresh_kernel_gains()

    def set_gains(self, gains: ControlGains) -> None:
        """Use ``gains`` from the next command on (a live retune); the feedback scale, the
        integral's held value and the reference history stay."""
        if not isinstance(gains, ControlGains):
            raise TypeError(f"gains must be ControlGains, got {type(gains).__name__}")
        self._gains = gains
        g = self._feedback_scale
        self._gain_p, self._gain_v = gains.proportional * g, gains.derivative * g
        self._gain_km, self._gain_i = gains.acceleration, gains.integral
        self._has_acceleration_gain = bool(self._gain_km.any())
        self._matrices_cache = None
        if self._adaptation is not None:
            self._adaptation.set_loop(self._gain_p, gains.integral * g)
        if self._kernel is not None:
            self._refresh_kernel_gains()

    def _refresh_kernel_gains(self) -> None:
        """The compiled backend's gain rows: p, v, i, km and the integral's dt * g, each as
        the Python law forms them."""
        rows = self._kernel_gains
        rows[0], rows[1], rows[2], rows[3] = (self._gain_p, self._gain_v, self._gain_i,
                                              self._gain_km)
        rows[4] = self._segment.dt * self._feedback_scale

    @property
    def feedback_scale(self) -> np.ndarray:
        """(6,) g in effect (set_feedback_scale; ones by default)."""
        return self._feedback_scale.copy()

    # ---- what the controller is -----------------------------------------------------------
    @property
    def segment(self) -> SegmentDescription:
        return self._segment

    @property
    def nodes(self) -> tuple[int, ...]:
        """Global node indices of this segment."""
        return self._segment.nodes

    @property
    def n_nodes(self) -> int:
        return len(self._segment.nodes)

    @property
    def gains(self) -> ControlGains:
        return self._gains

    @property
    def timing(self) -> str:
        return self._timing

    @property
    def reference_rate(self) -> str:
        return self._reference_rate

    @property
    def law_backend(self) -> str:
        """"python" or "compiled" (LAW_BACKENDS)."""
        return self._law_backend

    @property
    def law_build(self) -> str:
        """How command() computes the bare law: "python", or "compiled (ahead-of-time)" /
        "compiled (just-in-time)" (law_kernel.load)."""
        return "python" if self._kernel is None else f"compiled ({self._kernel_build})"

    @property
    def history_restarts(self) -> int:
        """How often command() restarted the BDF reference history because reference_now did
        not continue it (a missed or repeated-with-changes sample)."""
        return self._history_restarts

    @property
    def options(self) -> LawOptions:
        return self._options

    @property
    def actuation_model(self) -> str:
        return self._segment.actuation_model

    @property
    def adaptation(self) -> FeedforwardAdaptation | None:
        """The adaptive feedforward's learned scales (None: off). reset() keeps them: they are
        the segment's own material, not the trajectory's."""
        return self._adaptation

    def matrices(self, area_scale=1.0) -> LawMatrices:
        """The law's gain matrices at this segment's nodes for area_scale (scalar or (n,))."""
        n = self.n_nodes
        scale = np.asarray(area_scale, dtype=float)
        if scale.ndim == 0:
            scale = np.full(n, float(scale))
        if scale.shape != (n,):
            raise ValueError(f"area_scale must be a scalar or ({n},), got {scale.shape}")
        if not (np.isfinite(scale).all() and (scale > 0.0).all()):
            raise ValueError("area_scale must be finite and > 0")
        key = scale.tobytes()
        if self._matrices_cache is not None and self._matrices_cache[0] == key:
            return self._matrices_cache[1]  # sections change only with the measured stretch
        # K_se ~ A, K_bt ~ A^2 (isotropic radius); mass rho A0 conserved, rotary inertia ~ A
        # (arm_interface.description.section_properties, the plant's kernel.update_sections)
        factor = np.empty((n, 6))
        factor[:, :3] = scale[:, None]
        factor[:, 3:] = (scale * scale)[:, None]
        stiffness = self._stiffness0 * factor
        damping = self._segment.damping_time * stiffness
        factor[:, :3] = 1.0
        factor[:, 3:] = scale[:, None]
        inertia = self._inertia0 * factor
        mats = LawMatrices(stiffness=stiffness, damping=damping, inertia=inertia,
                           proportional=self._gain_p * stiffness,
                           derivative=self._gain_v * damping,
                           acceleration=self._gain_km * inertia,
                           integral=self._gain_i * stiffness)
        for a in (stiffness, damping, inertia, mats.proportional, mats.derivative,
                  mats.acceleration, mats.integral):
            a.setflags(write=False)
        self._matrices_cache = (key, mats)
        return mats

    # ---- reference history ----------------------------------------------------------------
    def reset(self, reference: "SegmentReference | None" = None) -> None:
        """Forget the reference history; with a reference, start it at rest on that sample
        (use the reference at the plant's initial time t_0)."""
        self._history = []
        self._error_integral[:] = 0.0
        self._integrated_until = -math.inf
        self._actuator_model[:] = 0.0
        self._previous_feedforward = None
        if reference is not None:
            self._check_reference("reference", reference)
            self._history.append(_Sample(reference.t, np.array(reference.strain, dtype=float),
                                         np.zeros((self.n_nodes, 6))))

    def law_rate(self, reference: "SegmentReference") -> np.ndarray:
        """The reference strain rate (n, 6), 1/s, the law uses at reference.t (BDF-consistent
        or analytic, per reference_rate); in 'bdf' mode this advances the history."""
        self._check_reference("reference", reference)
        return np.array(self._rate(reference))

    def _rate(self, reference) -> np.ndarray:
        if self._reference_rate == "analytic":
            return np.asarray(reference.strain_rate, dtype=float)
        t = reference.t
        strain = np.asarray(reference.strain, dtype=float)
        tol = self._time_tolerance
        for i, sample in enumerate(self._history):
            if abs(sample.t - t) <= tol:
                if _same_strain(sample, strain):
                    return sample.rate
                if i != len(self._history) - 1:
                    raise ValueError(
                        f"segment {self._segment.segment}: a different reference for t = {t} s, "
                        f"which is already in the history and followed by later samples")
                del self._history[i]
                break
        if not self._history:
            self._history.append(_Sample(t, strain.copy(), np.zeros((self.n_nodes, 6))))
            return self._history[-1].rate
        last = self._history[-1]
        expected = last.t + self._segment.dt
        if abs(t - expected) > tol:
            raise ValueError(
                f"segment {self._segment.segment}: BDF reference history is at t = {last.t} s; "
                f"the next reference must be at t = {expected} s (one dt = {self._segment.dt} s "
                f"later), got t = {t} s. Call reset() to restart the history.")
        previous = self._history[-2].strain if len(self._history) >= 2 else last.strain
        c = self._bdf
        rate = c.c0 * strain + c.c1 * last.strain + c.c2 * previous + c.d1 * last.rate
        self._history.append(_Sample(t, strain.copy(), rate,
                                     None if strain.flags.writeable else strain))
        del self._history[:-3]
        return rate

    # ---- the law --------------------------------------------------------------------------
    def _check_reference(self, name: str, reference) -> None:
        if _is_segment_reference(reference):
            # validated when it was made (reference_gen builds it from its own finite formulas)
            if reference.nodes != self.nodes:
                raise ValueError(f"{name} is for nodes {tuple(reference.nodes)}, but segment "
                                 f"{self._segment.segment} owns nodes {self.nodes}")
            return
        for attr in ("t", "nodes", "strain", "strain_rate", "strain_accel", "area_scale"):
            if not hasattr(reference, attr):
                raise TypeError(f"{name} must be a SegmentReference (missing .{attr})")
        if tuple(int(k) for k in reference.nodes) != self.nodes:
            raise ValueError(f"{name} is for nodes {tuple(reference.nodes)}, but segment "
                             f"{self._segment.segment} owns nodes {self.nodes}")
        if not math.isfinite(float(reference.t)):
            raise ValueError(f"{name}.t must be finite")
        n = self.n_nodes
        for attr in ("strain", "strain_rate", "strain_accel"):
            _as_state(f"{name}.{attr}", getattr(reference, attr), n)
        area = np.asarray(reference.area_scale, dtype=float)
        if area.shape != (n,) or not np.all(np.isfinite(area)) or np.any(area <= 0.0):
            raise ValueError(f"{name}.area_scale must be ({n},), finite and > 0")

    @staticmethod
    def measured_area_scale(strain: np.ndarray) -> np.ndarray:
        """(n,) A/A0 = 1/|v| of an incompressible section from a measured strain (n, 6)."""
        v = np.asarray(strain, dtype=float)[:, :3]
        return 1.0 / np.sqrt(np.einsum("ij,ij->i", v, v))

    def _law(self, feedforward, feedback, area_scale) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(offset, strain_gain, rate_gain) with the feedforward terms from ``feedforward``, the
        PD set point from ``feedback`` and the sections of area_scale (n,) (the measured
        stretch's: the sections the plant has while the actuation acts)."""
        mats = self.matrices(area_scale)
        ff_rate = self._rate(feedforward)
        fb_rate = ff_rate if feedback is feedforward else self._rate_at(feedback)
        offset = mats.acceleration * np.asarray(feedforward.strain_accel, dtype=float)
        if self.actuation_model == "active_stress":
            offset = offset + self._constitutive_feedforward(mats, feedforward, ff_rate)
        offset = (offset + mats.proportional * np.asarray(feedback.strain, dtype=float)
                  + mats.derivative * fb_rate + mats.integral * self._error_integral)
        return offset, mats.proportional.copy(), mats.derivative.copy()

    def _sampled_law(self, feedforward, feedback, area, x, xt) -> np.ndarray:
        """The sampled law in one pass over the segment's nodes (the hot path of command()):
        a = K (xbar' - x* + p (xbar - x) + i I) + B (xbar'_t + v (xbar_t - x_t)) + km M xbar'_tt
        with K, B, M of the measured sections (area (n,)); equal to _law's affine form."""
        scale = area[:, None]
        f = self._factor
        f[:, :3] = scale
        f[:, 3:] = scale * scale
        stiffness = self._stiffness0 * f
        ff_rate = self._rate(feedforward)
        fb_rate = self._rate_at(feedback)
        strain_terms = self._gain_p * (feedback.strain - x) + self._gain_i * self._error_integral
        rate_terms = self._gain_v * (fb_rate - xt)
        if self.actuation_model == "active_stress":
            strain_terms = strain_terms + (feedforward.strain - UNDEFORMED_STRAIN)
            rate_terms = rate_terms + ff_rate
        a = stiffness * (strain_terms + self._segment.damping_time * rate_terms)
        if self._has_acceleration_gain:
            f[:, :3] = 1.0
            f[:, 3:] = scale
            a = a + self._gain_km * (self._inertia0 * f) * feedforward.strain_accel
        return a

    @property
    def error_integral(self) -> np.ndarray:
        """(n, 6) time integral of the strain error xbar - x over the samples seen (s, 1/m s),
        each increment weighted by the feedback scale in effect (set_feedback_scale)."""
        return self._error_integral.copy()

    def _integrate(self, strain: np.ndarray, reference, adaptation_error=None) -> None:
        """Add dt (xbar(t_i) - x(t_i)) once per sample time (rectangle rule, causal), and
        adapt the feedforward on the same sample (on adaptation_error (n, 6) when given)."""
        if reference.t <= self._integrated_until + self._time_tolerance:
            return
        xbar = np.asarray(reference.strain, dtype=float)
        error = xbar - strain
        self._error_integral += self._segment.dt * self._feedback_scale * error
        self._integrated_until = float(reference.t)
        if self._adaptation is not None:
            if adaptation_error is not None:
                error = _as_state("adaptation_error", adaptation_error, self.n_nodes)
            self._adaptation.update(error, xbar - UNDEFORMED_STRAIN
                                    + self._segment.damping_time * self._rate_at(reference))

    def _rate_at(self, reference) -> np.ndarray:
        """Rate of a reference already in the history (the feedback set point at t_i)."""
        if self._reference_rate == "analytic":
            return np.asarray(reference.strain_rate, dtype=float)
        strain = np.asarray(reference.strain, dtype=float)
        for sample in self._history:
            if abs(sample.t - reference.t) <= self._time_tolerance:
                if not _same_strain(sample, strain):
                    raise ValueError(f"segment {self._segment.segment}: reference_now at "
                                     f"t = {reference.t} s differs from the one in the history")
                return sample.rate
        raise ValueError(f"segment {self._segment.segment}: reference_now at t = {reference.t} s "
                         f"is not in the BDF history")

    def affine_law(self, reference: "SegmentReference", *, strain_now=None,
                   reference_now: "SegmentReference | None" = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The law at reference.t as a = offset - strain_gain * x - rate_gain * x_t.

        strain_now, reference_now: the segment's measured strain (n, 6) and its reference at the
        previous step t_i, for the integral term and the sections (A/A0 = 1/|v| of strain_now).
        Without strain_now the sections are those of the reference strain (an arm held on it).

        reference: the reference at the time of the solve the actuation acts in (t_{i+1}).
        Returns offset (n, 6) (N, N m or N/m, N m/m), strain_gain (n, 6) (N, N m^2), rate_gain
        (n, 6) (N s, N m^2 s); strain_gain = p K and rate_gain = v B of those sections.
        """
        self._check_reference("reference", reference)
        if strain_now is not None:
            if reference_now is None:
                raise ValueError("strain_now needs its reference_now (the reference at t_i)")
            self._check_reference("reference_now", reference_now)
            x = _as_state("strain_now", strain_now, self.n_nodes)
            self._integrate(x, reference_now)
            area = self.measured_area_scale(x)
        else:
            area = np.asarray(reference.area_scale, dtype=float)
        return self._law(reference, reference, area)

    def command(self, strain, strain_rate, reference_now: "SegmentReference",
                reference_next: "SegmentReference", *, integrate: bool = True,
                adaptation_error=None) -> np.ndarray:
        """Sampled-timing actuation (n, 6) to hold over t_i -> t_{i+1}.

        strain, strain_rate: (n, 6) this segment's state at t_i (1, 1/m; per s);
        reference_now: the reference at t_i (PD set point); reference_next: at t_{i+1}
        (feedforward). The sections come from the measured stretch of ``strain``.
        integrate=False freezes the integral at this sample (anti-windup: pass it when the
        previous answer went out late, or the state is a prediction over a dropped sample).
        adaptation_error: (n, 6) the error xbar - x the adaptive feedforward learns from instead
        of reference_now - strain (an estimator's unfiltered error: the filter's lag would
        delay it; None: the law's own).
        With LawOptions the command is also clamped and lag-inverted (LawOptions).
        """
        if self._timing != "sampled":
            raise RuntimeError("command() is the sampled-timing law; in implicit timing pass "
                               "affine_law(reference) to the simulator")
        n = self.n_nodes
        x = _as_state("strain", strain, n)
        xt = _as_state("strain_rate", strain_rate, n)
        self._check_reference("reference_now", reference_now)
        self._check_reference("reference_next", reference_next)
        if reference_next.t < reference_now.t - self._time_tolerance:
            raise ValueError(f"reference_next (t = {reference_next.t} s) is before reference_now "
                             f"(t = {reference_now.t} s)")
        if self._kernel is not None and self._plain and self._reference_rate == "bdf":
            actuation = self._compiled_command(x, xt, reference_now, reference_next, integrate)
            if actuation is not None:
                return actuation
        if self._reference_rate == "bdf":
            try:
                self._rate(reference_now)
            except ValueError:
                # a missed sample (or a new trajectory): restart at rest rather than stall
                self.reset(reference_now)
                self._history_restarts += 1
        if integrate:
            before = self._error_integral.copy() if self._limits_on else None
            self._integrate(x, reference_now, adaptation_error)
        area = self.measured_area_scale(x)
        if self._plain:
            return self._sampled_law(reference_next, reference_now, area, x, xt)
        offset, strain_gain, rate_gain = self._law(reference_next, reference_now, area)
        a = offset - strain_gain * x - rate_gain * xt
        return self._actuate(a, reference_next, area, before if integrate else None, x)

    def _compiled_command(self, x, xt, reference_now, reference_next, integrate
                          ) -> np.ndarray | None:
        """command() of the bare law through law_kernel when the history is in its steady
        state: its newest sample is reference_now and reference_next is one dt later (what
        _rate would then append). None otherwise: the Python path handles starts, restarts
        and repeats."""
        history = self._history
        tol = self._time_tolerance
        if not history:
            return None
        last = history[-1]
        now_strain = np.asarray(reference_now.strain, dtype=float)
        if (abs(last.t - reference_now.t) > tol or abs(reference_next.t - last.t
                                                        - self._segment.dt) > tol
                or not _same_strain(last, now_strain)):
            return None
        next_strain = _contiguous(reference_next.strain)
        previous = history[-2].strain if len(history) >= 2 else last.strain
        add = integrate and reference_now.t > self._integrated_until + tol
        rate = np.empty((self.n_nodes, 6))
        out = np.empty((self.n_nodes, 6))
        # the sections by the Python law's own reduction, on x as given: einsum's summation
        # order depends on the memory layout (in the kernel, or on a copy of another layout,
        # A/A0 could differ in the last bit)
        area = self.measured_area_scale(x)
        self._kernel(
            _contiguous(x), _contiguous(xt), area, last.strain, last.rate, previous, next_strain,
            _contiguous(reference_next.strain_accel), self._stiffness0, self._inertia0,
            self._kernel_gains, self._kernel_bdf, float(self._segment.damping_time),
            self.actuation_model == "active_stress", self._has_acceleration_gain, add,
            self._error_integral, rate, out)
        if add:
            self._integrated_until = float(reference_now.t)
        history.append(_Sample(reference_next.t, next_strain.copy(), rate,
                               None if next_strain.flags.writeable else next_strain))
        del history[:-3]
        return out

    def set_actuator_estimate(self, actuation) -> None:
        """Set the lag model's actuator output a_hat (n, 6), N and N m (e.g. the actuation
        that holds the arm at the start; reset() sets it to zero)."""
        self._actuator_model = _as_state("actuation", actuation, self.n_nodes).copy()

    def _feedforward(self, reference, area) -> np.ndarray:
        """The law's feedforward terms at reference (n, 6) with the sections of area (n,)."""
        mats = self.matrices(area)
        ff = mats.acceleration * np.asarray(reference.strain_accel, dtype=float)
        if self.actuation_model == "active_stress":
            ff = ff + self._constitutive_feedforward(mats, reference, self._rate(reference))
        return ff

    def _constitutive_feedforward(self, mats, reference, rate) -> np.ndarray:
        """K (xbar - x*) + B xbar_t at reference (n, 6), each scaled by the adaptive
        feedforward's (1 + theta) when it is on."""
        deformation = np.asarray(reference.strain, dtype=float) - UNDEFORMED_STRAIN
        if self._adaptation is None:
            return mats.stiffness * deformation + mats.damping * rate
        return (mats.stiffness * deformation + mats.damping * rate) * (1.0
                                                                        + self._adaptation.scale)

    def _actuate(self, desired, reference_next, area, integral_before, x) -> np.ndarray:
        """Lag inversion, saturation and conditional integration of the law's output (n, 6)."""
        phi = self._phi
        if phi > 0.0:
            if self._options.lag_inversion == "full":
                u = (desired - phi * self._actuator_model) / (1.0 - phi)
            else:
                ff = self._feedforward(reference_next, area)
                previous = ff if self._previous_feedforward is None else self._previous_feedforward
                self._previous_feedforward = ff
                u = desired + (ff - phi * previous) / (1.0 - phi) - ff
        else:
            u = desired
        clamped = np.clip(u, -self._limits, self._limits)
        if integral_before is not None:
            # the last increment pushes a saturated command further out: undo it there
            increment = self._error_integral - integral_before
            windup = (clamped != u) & (increment * u > 0.0)
            if np.any(windup):
                self._error_integral[windup] = integral_before[windup]
        if phi > 0.0:
            self._actuator_model = phi * self._actuator_model + (1.0 - phi) * clamped
        return clamped
