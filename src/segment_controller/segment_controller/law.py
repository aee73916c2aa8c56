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
same function (:meth:`SegmentController._law`) when LawOptions are on; the bare sampled law
(no options) is one pass, :func:`segment_controller.law_kernel.sampled_law_step` compiled
(``law_backend='compiled'``) or its numpy form (``'python'``), the same floats.

Reference rates (``reference_rate='bdf'``, the default): the law forms the reference's rate as
the plant's BDF-alpha rate from its own history of references (segment_controller.
reference_history: what that means for the two timings, starts, restarts and gaps).
``reference_rate='analytic'`` uses the reference's own strain_rate instead. Accelerations are
always the reference's analytic ones.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from arm_interface.description import (
    SegmentDescription,
    bdf_coefficients,
    segment_section_properties,
)

from .actuator_inversion import ActuatorInversion
from .adaptation import FeedforwardAdaptation
from .bare_law import CompiledSampledLaw, sampled_law_numpy
from .law_inputs import as_state, check_law_arguments, check_reference, contiguous
from .law_settings import (
    DEFAULT_GAINS,
    GAIN_PRESETS,
    LAG_INVERSIONS,
    LAW_BACKENDS,
    NO_OPTIONS,
    REFERENCE_RATES,
    TIMINGS,
    UNDEFORMED_STRAIN,
    ControlGains,
    LawMatrices,
    LawOptions,
)
from .reference_history import ReferenceHistory, ReferenceSample

if TYPE_CHECKING:
    from reference_gen.scenarios import SegmentReference

#: the settings' names, imported from here by the law's users (law_settings holds them)
__all__ = ["DEFAULT_GAINS", "GAIN_PRESETS", "LAG_INVERSIONS", "LAW_BACKENDS", "REFERENCE_RATES",
           "TIMINGS", "UNDEFORMED_STRAIN", "ControlGains", "LawMatrices", "LawOptions",
           "SegmentController"]


class SegmentController:
    """The law of one segment, from that segment's description alone (module docstring).

    segment: the segment's own SegmentDescription; gains: ControlGains; timing: 'sampled' or
    'implicit'; reference_rate: 'bdf' (default) or 'analytic'.
    """

    def __init__(self, segment: SegmentDescription, gains: ControlGains,
                 timing: str = "sampled", reference_rate: str = "bdf",
                 options: LawOptions | None = None, law_backend: str = "python") -> None:
        options = check_law_arguments(segment, gains, timing, reference_rate, options,
                                      law_backend)
        n = len(segment.nodes)
        self._options = options
        self._plain = options == NO_OPTIONS  #: no lag, limits or adaptation: the bare law
        self._inversion = ActuatorInversion(options, segment.dt, n)
        self._segment = segment
        self._gains = gains
        self._timing = timing
        self._reference_rate = reference_rate
        self._bdf = bdf_coefficients(segment.dt, segment.bdf_alpha)
        self._history = ReferenceHistory(segment.segment, n, segment.dt, self._bdf)
        self._time_tolerance = self._history.tolerance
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
            self._compiled = CompiledSampledLaw(self._bdf)
            self._kernel = self._compiled.kernel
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
        self._use_gains(self._gains)

    def set_gains(self, gains: ControlGains) -> None:
        """Use ``gains`` from the next command on (a live retune); the feedback scale, the
        integral's held value and the reference history stay."""
        if not isinstance(gains, ControlGains):
            raise TypeError(f"gains must be ControlGains, got {type(gains).__name__}")
        self._use_gains(gains)

    def _use_gains(self, gains: ControlGains) -> None:
        """The law's gains (6,) from ``gains`` and the feedback scale g in effect."""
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
        """The compiled backend's gain rows (CompiledSampledLaw.set_gains)."""
        self._compiled.set_gains(self._gain_p, self._gain_v, self._gain_i, self._gain_km,
                                 self._segment.dt * self._feedback_scale)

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
        return "python" if self._kernel is None else f"compiled ({self._compiled.build})"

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
        mats = LawMatrices.of_sections(scale, self._stiffness0, self._inertia0,
                                       self._segment.damping_time, self._gain_p, self._gain_v,
                                       self._gain_km, self._gain_i)
        self._matrices_cache = (key, mats)
        return mats

    # ---- reference history ----------------------------------------------------------------
    def reset(self, reference: "SegmentReference | None" = None) -> None:
        """Forget the reference history; with a reference, start it at rest on that sample
        (use the reference at the plant's initial time t_0)."""
        self._history.start()
        self._error_integral[:] = 0.0
        self._integrated_until = -math.inf
        self._inversion.reset()
        if reference is not None:
            self._check_reference("reference", reference)
            self._history.start(reference.t, reference.strain)

    def law_rate(self, reference: "SegmentReference") -> np.ndarray:
        """The reference strain rate (n, 6), 1/s, the law uses at reference.t (BDF-consistent
        or analytic, per reference_rate); in 'bdf' mode this advances the history."""
        self._check_reference("reference", reference)
        return np.array(self._rate(reference))

    def _rate(self, reference) -> np.ndarray:
        """The law's rate (n, 6) of a reference: analytic, or the BDF history's (advancing it)."""
        if self._reference_rate == "analytic":
            return np.asarray(reference.strain_rate, dtype=float)
        return self._history.rate(reference.t, np.asarray(reference.strain, dtype=float))

    # ---- the law --------------------------------------------------------------------------
    def _check_reference(self, name: str, reference) -> None:
        check_reference(name, reference, self.nodes, self._segment.segment)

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
        offset = self._feedforward_terms(mats, feedforward, ff_rate)
        offset = (offset + mats.proportional * np.asarray(feedback.strain, dtype=float)
                  + mats.derivative * fb_rate + mats.integral * self._error_integral)
        return offset, mats.proportional.copy(), mats.derivative.copy()

    def _sampled_law(self, feedforward, feedback, area, x, xt) -> np.ndarray:
        """The sampled law in one pass over the segment's nodes (the hot path of command()):
        a = K (xbar' - x* + p (xbar - x) + i I) + B (xbar'_t + v (xbar_t - x_t)) + km M xbar'_tt
        with K, B, M of the measured sections (area (n,)); equal to _law's affine form
        (bare_law; law_kernel is its compiled form)."""
        ff_rate = self._rate(feedforward)
        fb_rate = self._rate_at(feedback)
        return sampled_law_numpy(
            x, xt, area, feedback.strain, fb_rate, feedforward.strain, ff_rate,
            feedforward.strain_accel, self._stiffness0, self._inertia0, self._gain_p,
            self._gain_v, self._gain_i, self._gain_km, self._segment.damping_time,
            self.actuation_model == "active_stress", self._has_acceleration_gain,
            self._error_integral, self._factor)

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
                error = as_state("adaptation_error", adaptation_error, self.n_nodes)
            self._adaptation.update(error, xbar - UNDEFORMED_STRAIN
                                    + self._segment.damping_time * self._rate_at(reference))

    def _rate_at(self, reference) -> np.ndarray:
        """Rate of a reference already in the history (the feedback set point at t_i)."""
        if self._reference_rate == "analytic":
            return np.asarray(reference.strain_rate, dtype=float)
        return self._history.rate_at(reference.t, np.asarray(reference.strain, dtype=float))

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
            x = as_state("strain_now", strain_now, self.n_nodes)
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
        x = as_state("strain", strain, n)
        xt = as_state("strain_rate", strain_rate, n)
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
            before = self._error_integral.copy() if self._inversion.limits_on else None
            self._integrate(x, reference_now, adaptation_error)
        area = self.measured_area_scale(x)
        if self._plain:
            return self._sampled_law(reference_next, reference_now, area, x, xt)
        offset, strain_gain, rate_gain = self._law(reference_next, reference_now, area)
        a = offset - strain_gain * x - rate_gain * xt
        # lag inversion, saturation and conditional integration of the law's output
        return self._inversion.command(a, lambda: self._feedforward(reference_next, area),
                                       self._error_integral, before if integrate else None)

    def _compiled_command(self, x, xt, reference_now, reference_next, integrate
                          ) -> np.ndarray | None:
        """command() of the bare law through law_kernel when the history is in its steady
        state: its newest sample is reference_now and reference_next is one dt later (what
        _rate would then append). None otherwise: the Python path handles starts, restarts
        and repeats."""
        steady = self._history.steady(reference_now.t, np.asarray(reference_now.strain,
                                                                  dtype=float), reference_next.t)
        if steady is None:
            return None
        last, previous = steady
        next_strain = contiguous(reference_next.strain)
        add = integrate and reference_now.t > self._integrated_until + self._time_tolerance
        # the sections by the Python law's own reduction, on x as given: einsum's summation
        # order depends on the memory layout (in the kernel, or on a copy of another layout,
        # A/A0 could differ in the last bit)
        area = self.measured_area_scale(x)
        rate, out = self._compiled.step(
            self._kernel, x, xt, area, last, previous, next_strain, reference_next.strain_accel,
            self._stiffness0, self._inertia0, self._segment.damping_time,
            self.actuation_model == "active_stress", self._has_acceleration_gain, add,
            self._error_integral)
        if add:
            self._integrated_until = float(reference_now.t)
        self._history.append(ReferenceSample(reference_next.t, next_strain.copy(), rate,
                                             None if next_strain.flags.writeable
                                             else next_strain))
        return out

    def set_actuator_estimate(self, actuation) -> None:
        """Set the lag model's actuator output a_hat (n, 6), N and N m (e.g. the actuation
        that holds the arm at the start; reset() sets it to zero)."""
        self._inversion.actuator_model = as_state("actuation", actuation, self.n_nodes).copy()

    def _feedforward(self, reference, area) -> np.ndarray:
        """The law's feedforward terms at reference (n, 6) with the sections of area (n,)."""
        mats = self.matrices(area)
        active = self.actuation_model == "active_stress"
        return self._feedforward_terms(mats, reference, self._rate(reference) if active else None)

    def _feedforward_terms(self, mats, reference, rate) -> np.ndarray:
        """km M xbar_tt, plus for active_stress K (xbar - x*) + B xbar_t (rate: xbar_t (n, 6)),
        scaled by the adaptive feedforward's (1 + theta) when it is on, at reference (n, 6)."""
        ff = mats.acceleration * np.asarray(reference.strain_accel, dtype=float)
        if self.actuation_model == "active_stress":
            deformation = np.asarray(reference.strain, dtype=float) - UNDEFORMED_STRAIN
            constitutive = mats.stiffness * deformation + mats.damping * rate
            if self._adaptation is not None:
                constitutive = constitutive * (1.0 + self._adaptation.scale)
            ff = ff + constitutive
        return ff
