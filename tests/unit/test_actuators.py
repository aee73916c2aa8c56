"""Actuator model (cosserat_sim.actuators): exact first-order lag, rate limit, saturation."""
import math

import numpy as np
import pytest

from cosserat_sim.actuators import ActuatorModel, ActuatorSettings


def test_ideal_actuator_passes_the_command_through():
    model = ActuatorModel(ActuatorSettings(), 0.1, 3)
    u = np.arange(18.0).reshape(3, 6)
    np.testing.assert_array_equal(model.step(u), u)


def test_lag_is_the_exact_step_response_of_a_first_order_system():
    tau, dt = 0.7, 0.1
    model = ActuatorModel(ActuatorSettings(lag=tau), dt, 1)
    u = np.full((1, 6), 2.0)
    for i in range(1, 16):
        out = model.step(u)
        np.testing.assert_allclose(out, 2.0 * (1 - math.exp(-i * dt / tau)), rtol=1e-12)


def test_saturation_and_rate_limit_per_component_group():
    s = ActuatorSettings(max_force=1.0, max_moment=0.01, force_rate_limit=5.0,
                         moment_rate_limit=1.0)
    model = ActuatorModel(s, 0.1, 1)
    u = np.array([[3.0, -3.0, 0.2, 1.0, -1.0, 0.005]])
    first = model.step(u)
    np.testing.assert_allclose(first, [[0.5, -0.5, 0.2, 0.01, -0.01, 0.005]])  # 5 N/s x 0.1 s
    second = model.step(u)
    np.testing.assert_allclose(second, [[1.0, -1.0, 0.2, 0.01, -0.01, 0.005]])
    np.testing.assert_allclose(model.step(u), second)  # held at the saturation
    assert model.saturated_samples == 3 * 4
    assert model.rate_limited_samples == 2  # the two clipped forces, on the first step only


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError):
        ActuatorSettings(lag=-1.0)
    with pytest.raises(ValueError):
        ActuatorModel(ActuatorSettings(), 0.1, 2).step(np.zeros((3, 6)))
