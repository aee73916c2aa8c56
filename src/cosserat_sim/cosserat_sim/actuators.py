"""Actuator model between the controllers' commands and the plant's active stress (no ROS).

Off by default (:class:`ActuatorSettings` ``()`` passes the command through unchanged). Per node
and component, over one step t_i -> t_{i+1} with the command u_i held (zero-order hold):

1. *saturation*: u_i is clipped to +-max_force (fx fy fz, N) and +-max_moment (mx my mz, N m);
2. *first-order lag* tau_a a' = u - a, discretized exactly over dt for the held command:
   a(t_{i+1}) = phi a(t_i) + (1 - phi) u_i, phi = exp(-dt / tau_a) (tau_a = 0: a = u);
3. *rate limit*: |a(t_{i+1}) - a(t_i)| <= rate_limit dt per component (N/s, N m/s; 0: none).

The plant's implicit step evaluates its constitutive law at t_{i+1}, so a(t_{i+1}) is the
actuation handed to ``RodSimulator.set_actuation`` for that step. The actuators start at zero
(the arm starts at rest with zero actuation).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ActuatorSettings:
    lag: float = 0.0  #: tau_a, s (0: instantaneous)
    force_rate_limit: float = 0.0  #: N/s per force component (0: none)
    moment_rate_limit: float = 0.0  #: N m/s per moment component (0: none)
    max_force: float = 0.0  #: N per force component (0: no limit)
    max_moment: float = 0.0  #: N m per moment component (0: no limit)

    def __post_init__(self) -> None:
        for name in ("lag", "force_rate_limit", "moment_rate_limit", "max_force", "max_moment"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"ActuatorSettings.{name} must be finite and >= 0, got {value}")
            object.__setattr__(self, name, value)

    @property
    def ideal(self) -> bool:
        return self == ActuatorSettings()

    def limits(self) -> np.ndarray:
        """(6,) saturation per component (inf: none)."""
        f = self.max_force if self.max_force > 0 else math.inf
        m = self.max_moment if self.max_moment > 0 else math.inf
        return np.repeat([f, m], 3)

    def rate_limits(self) -> np.ndarray:
        """(6,) rate limit per component (inf: none)."""
        f = self.force_rate_limit if self.force_rate_limit > 0 else math.inf
        m = self.moment_rate_limit if self.moment_rate_limit > 0 else math.inf
        return np.repeat([f, m], 3)


def lag_factor(lag: float, dt: float) -> float:
    """phi = exp(-dt / tau_a) (0 for tau_a = 0): the share of a(t_i) left at t_{i+1}."""
    return math.exp(-dt / lag) if lag > 0.0 else 0.0


class ActuatorModel:
    """The actuators of all nodes: state a (rows, 6), N and N m (module docstring)."""

    def __init__(self, settings: ActuatorSettings, dt: float, rows: int) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.settings = settings
        self.dt = float(dt)
        self._phi = lag_factor(settings.lag, dt)
        self._limits = settings.limits()
        self._max_step = settings.rate_limits() * dt
        self.output = np.zeros((rows, 6))
        self.saturated_samples = 0  #: node-component samples clipped so far
        self.rate_limited_samples = 0  #: node-component samples slowed by the rate limit

    def step(self, command) -> np.ndarray:
        """Advance over one step with ``command`` (rows, 6) held; returns a(t_{i+1}) (a copy)."""
        u = np.asarray(command, dtype=float)
        if u.shape != self.output.shape:
            raise ValueError(f"command must be {self.output.shape}, got {u.shape}")
        clipped = np.clip(u, -self._limits, self._limits)
        self.saturated_samples += int(np.count_nonzero(clipped != u))
        target = self._phi * self.output + (1.0 - self._phi) * clipped
        wanted = target - self.output
        change = np.clip(wanted, -self._max_step, self._max_step)
        self.rate_limited_samples += int(np.count_nonzero(change != wanted))
        self.output = self.output + change
        return self.output.copy()
