"""The bare sampled law (SegmentController.command() with no LawOptions): its numpy form, for
``law_backend='python'`` and for the compiled backend's starts, restarts and repeats (which
segment_controller.law_kernel does not take), and the compiled form's constant inputs.
law_kernel.sampled_law_step is the same arithmetic, operation for operation and in the same
order, so both give the same floats (tests/ros/test_law_kernel.py).

Arrays are (n, 6), one row per node of the segment, strains ``[vx, vy, vz, ux, uy, uz]``
(1, 1/m) and their rates (1/s, 1/(m s)); per-component gains are (6,).
"""
from __future__ import annotations

import numpy as np

from arm_interface.description import BdfCoefficients

from .law_inputs import contiguous
from .law_settings import UNDEFORMED_STRAIN
from .reference_history import ReferenceSample


def sampled_law_numpy(x, xt, area, now_strain, now_rate, next_strain, next_rate, next_accel,
                      stiffness0, inertia0, gain_p, gain_v, gain_i, gain_km, damping_time: float,
                      active_stress: bool, acceleration_on: bool, error_integral,
                      factor) -> np.ndarray:
    """The actuation (n, 6) (N, N m, or per metre) of the sampled law in one pass:
    a = K (xbar' - x* + p (xbar - x) + i I) + B (xbar'_t + v (xbar_t - x_t)) + km M xbar'_tt.

    x, xt: the measured strain and rate at t_i; area (n,): their sections' A/A0; now_strain,
    now_rate: the reference xbar and its rate at t_i (the PD set point); next_strain,
    next_rate, next_accel (1/s^2): xbar', xbar'_t, xbar'_tt at t_{i+1} (the feedforward);
    stiffness0 (Kse, Kbt) (N, N m^2) and inertia0 M (kg/m, kg m) of the undeformed sections;
    gain_p, gain_v, gain_i (1/s), gain_km (6,); damping_time tau (s, B = tau K); flags
    active_stress (the actuation model: the constitutive feedforward) and acceleration_on
    (km != 0); error_integral I (n, 6) (s, s/m); factor: an (n, 6) scratch array.
    """
    scale = area[:, None]
    f = factor
    f[:, :3] = scale
    f[:, 3:] = scale * scale
    stiffness = stiffness0 * f
    strain_terms = gain_p * (now_strain - x) + gain_i * error_integral
    rate_terms = gain_v * (now_rate - xt)
    if active_stress:
        strain_terms = strain_terms + (next_strain - UNDEFORMED_STRAIN)
        rate_terms = rate_terms + next_rate
    a = stiffness * (strain_terms + damping_time * rate_terms)
    if acceleration_on:
        f[:, :3] = 1.0
        f[:, 3:] = scale
        a = a + gain_km * (inertia0 * f) * next_accel
    return a


class CompiledSampledLaw:
    """law_kernel.sampled_law_step, loaded once per process (law_kernel.load), with the inputs
    that change only with the gains: the kernel's (5, 6) gain rows and (4,) BDF coefficients.

    bdf: the plant's BDF-alpha coefficients (arm_interface.description.bdf_coefficients).
    """

    def __init__(self, bdf: BdfCoefficients) -> None:
        from . import law_kernel

        self.kernel, self.build = law_kernel.load()
        self._bdf = np.array([bdf.c0, bdf.c1, bdf.c2, bdf.d1])
        self._gains = np.empty((5, 6))

    def set_gains(self, gain_p, gain_v, gain_i, gain_km, integral_weight) -> None:
        """The gain rows: p, v, i (1/s), km and the integral's weight dt * g (s), each (6,) as
        the numpy law forms them."""
        rows = self._gains
        rows[0], rows[1], rows[2], rows[3] = (gain_p, gain_v, gain_i, gain_km)
        rows[4] = integral_weight

    def step(self, kernel, x, xt, area, now: ReferenceSample, previous_strain, next_strain,
             next_accel, stiffness0, inertia0, damping_time: float, active_stress: bool,
             acceleration_on: bool, integrate: bool, error_integral
             ) -> tuple[np.ndarray, np.ndarray]:
        """(the BDF rate (n, 6) of next_strain, the actuation (n, 6)) from ``kernel`` (this
        object's, or a stand-in with its signature) on the arguments of sampled_law_numpy,
        with the reference at t_i given as the history's newest sample ``now`` and the strain
        before it; error_integral gets this sample's increment in place when integrate."""
        n = x.shape[0]
        rate = np.empty((n, 6))
        out = np.empty((n, 6))
        kernel(contiguous(x), contiguous(xt), area, now.strain, now.rate, previous_strain,
               next_strain, contiguous(next_accel), stiffness0, inertia0, self._gains,
               self._bdf, float(damping_time), active_stress, acceleration_on, integrate,
               error_integral, rate, out)
        return rate, out
