"""What a segment's law does with its output for the actuators it knows (LawOptions): the
first-order lag's inversion, the saturation and the integral's anti-windup. Arrays are (n, 6),
one row per node, ``[fx, fy, fz, mx, my, mz]`` (N, N m, or per metre)."""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .law_settings import LawOptions


class ActuatorInversion:
    """The lag model a_hat of the segment's own actuators (from its own past commands) and the
    command that makes the lagged output deliver the law (LawOptions' docstring).

    options: the LawOptions; dt: the sample period (s); n_nodes: the segment's nodes.
    """

    def __init__(self, options: LawOptions, dt: float, n_nodes: int) -> None:
        self._full = options.lag_inversion == "full"
        self.phi = math.exp(-dt / options.actuator_lag) if options.actuator_lag else 0.0
        self.limits = options.limits()
        self.limits_on = bool(np.any(np.isfinite(self.limits)))
        self.actuator_model = np.zeros((n_nodes, 6))  # a_hat: the actuators' output, N and N m
        self._previous_feedforward: np.ndarray | None = None

    def reset(self) -> None:
        """a_hat = 0 and no previous feedforward (a restarted trajectory)."""
        self.actuator_model[:] = 0.0
        self._previous_feedforward = None

    def command(self, desired: np.ndarray, feedforward: Callable[[], np.ndarray],
                error_integral: np.ndarray, integral_before: np.ndarray | None) -> np.ndarray:
        """The command (n, 6) to send for the law's output ``desired`` (n, 6).

        feedforward: gives the law's feedforward terms at t_{i+1} (n, 6) (called only for the
        ``feedforward`` lag inversion); error_integral (n, 6): the law's integral, advanced
        this sample from integral_before (None: not advanced); where the command saturates in
        the direction of the last increment, that increment is undone in place.
        """
        phi = self.phi
        if phi > 0.0:
            if self._full:
                u = (desired - phi * self.actuator_model) / (1.0 - phi)
            else:
                ff = feedforward()
                previous = ff if self._previous_feedforward is None else self._previous_feedforward
                self._previous_feedforward = ff
                u = desired + (ff - phi * previous) / (1.0 - phi) - ff
        else:
            u = desired
        clamped = np.clip(u, -self.limits, self.limits)
        if integral_before is not None:
            # the last increment pushes a saturated command further out: undo it there
            increment = error_integral - integral_before
            windup = (clamped != u) & (increment * u > 0.0)
            if np.any(windup):
                error_integral[windup] = integral_before[windup]
        if phi > 0.0:
            self.actuator_model = phi * self.actuator_model + (1.0 - phi) * clamped
        return clamped
