"""The settings of a segment's law (segment_controller.law): its gain coefficients and named
presets, the diagonal gain matrices it forms from them, what it knows about its actuators, and
the names of its timings, reference rates and backends.

Strains x = (v, u) = ``[vx, vy, vz, ux, uy, uz]`` (1, 1/m); per-component arrays are (6,) in that
order, per-node arrays (n, 6) with one row per node of the segment.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np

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
GAIN_PRESETS: dict[str, "ControlGains"] = {
    "paper": ControlGains(),
    "integral": ControlGains(p1=1.0, v1=0.5, p2=1.0, v2=0.5, i1=1.0, i2=1.0),
}
DEFAULT_GAINS = "integral"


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

    @classmethod
    def of_sections(cls, scale: np.ndarray, stiffness0: np.ndarray, inertia0: np.ndarray,
                    damping_time: float, gain_p: np.ndarray, gain_v: np.ndarray,
                    gain_km: np.ndarray, gain_i: np.ndarray) -> "LawMatrices":
        """The matrices (read-only) of sections with A/A0 = scale (n,), from the undeformed
        (Kse, Kbt) stiffness0 (n, 6) (N, N m^2), the inertia M0 inertia0 (n, 6) (kg/m, kg m),
        tau = damping_time (s) and the per-component gains p, v, km, i (6,)."""
        n = scale.shape[0]
        # K_se ~ A, K_bt ~ A^2 (isotropic radius); mass rho A0 conserved, rotary inertia ~ A
        # (arm_interface.description.section_properties, the plant's kernel_law.update_sections)
        factor = np.empty((n, 6))
        factor[:, :3] = scale[:, None]
        factor[:, 3:] = (scale * scale)[:, None]
        stiffness = stiffness0 * factor
        damping = damping_time * stiffness
        factor[:, :3] = 1.0
        factor[:, 3:] = scale[:, None]
        inertia = inertia0 * factor
        mats = cls(stiffness=stiffness, damping=damping, inertia=inertia,
                   proportional=gain_p * stiffness, derivative=gain_v * damping,
                   acceleration=gain_km * inertia, integral=gain_i * stiffness)
        for a in (stiffness, damping, inertia, mats.proportional, mats.derivative,
                  mats.acceleration, mats.integral):
            a.setflags(write=False)
        return mats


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


#: the bare law (no lag, saturation or adaptation): SegmentController's fast path
NO_OPTIONS = LawOptions()
