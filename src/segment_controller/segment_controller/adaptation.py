"""Adaptive feedforward of one segment: it learns how much stiffer or softer its own section is
than its model, from its own tracking error (no ROS; nothing from any other segment).

The law's feedforward K (xbar - x*) + B xbar_t = K w inverts the *model's* constitutive law, with
w = xbar - x* + tau xbar_t (B = tau K). If the segment's real modulus is (1 + theta*) times the
model's (E off: K and B both scale), the feedforward leaves the stress theta* K w unbalanced, and
through the PI loop the tracking error becomes e = H[(theta* - theta) w], with H the loop's own
response to a stress error: (1 + p + i dt) e_k = d_k - i I_{k-1}, I_k = I_{k-1} + dt e_k. The
integral removes such an error only as fast as its own mode ((1 + p)/i = 2 s at the defaults), so
on a reference that keeps moving it lags; a feedforward scale does not. Per component c the
segment keeps theta[c] and, once per sample t_i, filters w and theta w through H (phi = H[w], the
error a unit scale error leaves, and psi = H[theta w]), forms the augmented error
eps = e + psi - theta phi = (theta* - theta) phi (the error theta would have left had it always
been the current one: without it, a theta that moves feeds H's memory of its own past back into
the step, which on a slow reference runs away) and takes a normalized least-mean-squares step

    theta[c] += (dt / T_a) sum_n eps[n,c] phi[n,c] / (<sum_n phi[n,c]^2> + k <sum_n eps[n,c]^2>)

with <.> fading means over T_a. A fast reference shortens T_a (REFERENCE_RADIANS): measured on the
shear scenario (22 rad/s, E x1.3), T_a = 8 s left vx at 9.1 % and 0.5 s at 0.56 %, while on the slow
ones (0.05 rad/s) 2 s ran away. Where phi explains the error this removes the share dt/T_a of the
scale error per sample; where it does not (the arm at rest, gravity's sag before the integral
removes it, sensor noise) the k <eps^2> term keeps the step small. Means, not instantaneous sums,
normalize the step: phi crosses zero with the reference, and a step normalized by its own size there
jumps. theta is kept within THETA_BOUNDS; the law feeds forward (1 + theta) K w.

One scale per component for K and B together (E enters both): a separate damping scale was
measured and not kept (with REFERENCE_RADIANS = 10: shear tau x2 6.3 % against 4.9 %, shear
E x1.3 1.7 % against 1.0 %).
"""
from __future__ import annotations

import math

import numpy as np

#: weight k of the unexplained error in the step's normalization
ERROR_WEIGHT = 1.0
#: theta is kept in [lo, hi]: the segment may be 4x softer to 4x stiffer than its model
THETA_BOUNDS = (-0.75, 3.0)
#: a fast reference brings the information of many cycles per second: the adaptation time is
#: shortened to T_a / (1 + omega T_a / REFERENCE_RADIANS), omega (rad/s) the demand's own
#: frequency, so that it spans at least about this many radians of the reference (0.8 periods):
#: fewer radians adapt faster on a mismatched plant but let more noise in (the choice is
#: measured in docs/robustness.md, "Design constants")
REFERENCE_RADIANS = 5.0
#: memory (s) of the running estimate of omega^2 = <sum_n w_t^2> / <sum_n w^2>
OMEGA_MEMORY_S = 1.0


class FeedforwardAdaptation:
    """The modulus scale theta (6,) of one segment's feedforward (module docstring).

    adaptation_time: T_a (s, > 0); dt: the sample step (s); proportional, integral: (6,) the
    law's p and i (1/s) per component, the closed loop the error model runs through.
    """

    def __init__(self, adaptation_time: float, dt: float, proportional: np.ndarray,
                 integral: np.ndarray) -> None:
        if not (math.isfinite(adaptation_time) and adaptation_time > 0.0):
            raise ValueError(f"adaptation_time must be finite and > 0 s, got {adaptation_time}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt}")
        p, i = (np.asarray(g, dtype=float) for g in (proportional, integral))
        if p.shape != (6,) or i.shape != (6,):
            raise ValueError(f"proportional and integral must be (6,), got {p.shape}, {i.shape}")
        self._dt, self._integral_gain = dt, i
        self._adaptation_time = float(adaptation_time)
        self._omega_memory = math.exp(-dt / OMEGA_MEMORY_S)
        self._loop = 1.0 + p + i * dt
        self.scale = np.zeros(6)  #: theta (6,), dimensionless: the modulus is (1 + theta) E
        self._filter_integrals: np.ndarray | None = None  # J of phi and psi (2, n, 6)
        self._powers = np.zeros((2, 6))  # fading means of sum_n phi^2 and sum_n eps^2
        self._weight = np.zeros(6)  # the fading means' normalization (1 - product of memories)
        self._previous_demand: np.ndarray | None = None
        self._omega_powers = np.zeros((2, 6))  # fading means of sum_n w_t^2 and sum_n w^2
        self.adaptation_times = np.full(6, self._adaptation_time)  #: T_eff (6,), s, as used
        self.updates = 0  #: samples adapted on

    def set_loop(self, proportional: np.ndarray, integral: np.ndarray) -> None:
        """The law's p and i (1/s) per component (6,) from now on (its feedback was rescaled)."""
        self._loop = 1.0 + np.asarray(proportional, dtype=float) + np.asarray(
            integral, dtype=float) * self._dt
        self._integral_gain = np.asarray(integral, dtype=float)

    def reset(self) -> None:
        """Forget the learned scale and the regressor filter."""
        self.scale[:] = 0.0
        self._filter_integrals = None
        self._powers[:] = 0.0
        self._weight[:] = 0.0
        self._previous_demand = None
        self._omega_powers[:] = 0.0
        self.adaptation_times[:] = self._adaptation_time
        self.updates = 0

    def _shortened_times(self, demand: np.ndarray) -> np.ndarray:
        """(6,) T_eff = T_a / (1 + omega T_a / REFERENCE_RADIANS) per component, omega from the
        demand's own running frequency (0 before two samples or without demand)."""
        if self._previous_demand is not None:
            mu = self._omega_memory
            rate = (demand - self._previous_demand) / self._dt
            self._omega_powers *= mu
            self._omega_powers[0] += (1.0 - mu) * np.einsum("ij,ij->j", rate, rate)
            self._omega_powers[1] += (1.0 - mu) * np.einsum("ij,ij->j", demand, demand)
        self._previous_demand = demand.copy()
        rate_power, power = self._omega_powers
        omega = np.sqrt(np.divide(rate_power, power, out=np.zeros(6), where=power > 0.0))
        ta = self._adaptation_time
        return ta / (1.0 + omega * ta / REFERENCE_RADIANS)

    def update(self, error: np.ndarray, demand: np.ndarray) -> None:
        """One sample. error: (n, 6) xbar - x at t_i; demand: (n, 6) w = xbar - x* + tau xbar_t
        at t_i (the feedforward's stress per unit K)."""
        if self._filter_integrals is None:
            self._filter_integrals = np.zeros((2,) + error.shape)
        theta = self.scale  # the scale the feedforward that acted at t_i was sent with
        # H on w and theta w at once: (1 + p + i dt) y_k = input_k - i J_{k-1}, J_k += dt y_k
        inputs = np.stack((demand, theta * demand))
        phi, psi = (inputs - self._integral_gain * self._filter_integrals) / self._loop
        self._filter_integrals[0] += self._dt * phi
        self._filter_integrals[1] += self._dt * psi
        error = error + psi - theta * phi
        times = self.adaptation_times = self._shortened_times(demand)
        lam = np.exp(-self._dt / times)
        self._weight = lam * self._weight + (1.0 - lam)
        powers = self._powers
        powers *= lam
        powers[0] += (1.0 - lam) * np.einsum("ij,ij->j", phi, phi)
        powers[1] += (1.0 - lam) * np.einsum("ij,ij->j", error, error)
        denominator = (powers[0] + ERROR_WEIGHT * powers[1]) / self._weight
        step = np.divide(np.einsum("ij,ij->j", error, phi), denominator, out=np.zeros(6),
                         where=denominator > 0.0)
        lo, hi = THETA_BOUNDS
        np.clip(self.scale + (self._dt / times) * step, lo, hi, out=self.scale)
        self.updates += 1
