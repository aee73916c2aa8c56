"""Parameters of the simulator node's plant beyond the arm description (cosserat_sim.ros.
simulator_node): actuator limits, the test-only tip load, plant mismatch, and the sensor and
actuator models. A mixin of SimulatorNode; every value is checked here and a bad one raises
ParameterError naming its key (exit 2 before start-up)."""
from __future__ import annotations

import numpy as np

from arm_interface.config import ParameterError
from arm_interface.ros_params import declare_numbers, declare_typed
from cosserat_sim.actuators import ActuatorModel, ActuatorSettings
from cosserat_sim.sensors import SensorModel, SensorSettings


class SimulatorParameters:
    """The declarations SimulatorNode.__init__ calls."""

    def _declare_fault_parameters(self) -> None:
        """Actuator limits (max_force N, max_moment N m; 0 = none) and the test-only tip load."""
        self.max_force = declare_typed(self, "max_force", 0.0,
                                       "a number >= 0 (N; 0 = from the arm)")
        self.max_moment = declare_typed(self, "max_moment", 0.0,
                                        "a number >= 0 (N m; 0 = from the arm)")
        for name, value in (("max_force", self.max_force), ("max_moment", self.max_moment)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ParameterError(name, f"expected a finite number >= 0 (0 = from the arm's "
                                           f"max_actuator_strain), got {value}")
        force = declare_numbers(self, "test_tip_force", [0.0, 0.0, 0.0], "3 numbers (N)")
        self.test_tip_force_from_s = declare_typed(self, "test_tip_force_from_s", 0.0,
                                                   "a number: when test_tip_force starts (s)")
        force = np.asarray(list(force), dtype=float)
        if force.shape != (3,) or not np.isfinite(force).all():
            raise ParameterError("test_tip_force", f"expected 3 finite numbers (N), got "
                                                   f"{force.tolist()}")
        self.test_tip_force = force if np.any(force != 0.0) else None
        self.test_tip_force_applied = False

    def _plant_arm(self, arm):
        """The true arm: ``plant_youngs_scale`` on E, ``plant_damping_scale`` on the damping time
        (resolved before E is scaled), as soft_arm.experiment's plant mismatch; 1, 1 (the
        default): the described arm itself. Limits and description keep the described arm."""
        import dataclasses

        e = declare_typed(self, "plant_youngs_scale", 1.0, "a number > 0")
        tau = declare_typed(self, "plant_damping_scale", 1.0, "a number > 0")
        for name, value in (("plant_youngs_scale", e), ("plant_damping_scale", tau)):
            if not (np.isfinite(value) and value > 0.0):
                raise ParameterError(name, f"expected a finite number > 0, got {value}")
        if e == 1.0 and tau == 1.0:
            return arm
        material = dataclasses.replace(arm.material,
                                       youngs_modulus=arm.material.youngs_modulus * e)
        return arm.replace(material=material, damping_time=arm.resolved_damping_time * tau)

    def _declare_realism_parameters(self) -> None:
        """The sensor and actuator models (issue 9; cosserat_sim.sensors / .actuators), all off
        by default (then the states are the true strains and rates, as before). Per-component
        lists are [vx vy vz ux uy uz] (1 and 1/m; rates per s)."""
        six = "6 numbers >= 0 ([vx vy vz ux uy uz])"
        sensed = declare_typed(self, "sensed_nodes_per_segment", 0,
                               "an integer >= 0 (channels per segment; 0 = every node)")
        lag = declare_typed(self, "actuator_lag", 0.0, "a number >= 0 (s)")
        try:
            sensors = SensorSettings(
                noise_sigma=tuple(declare_numbers(self, "sensor_noise_sigma", [0.0] * 6, six)),
                rate_noise_sigma=tuple(declare_numbers(self, "sensor_rate_noise_sigma",
                                                       [0.0] * 6, six)),
                bias=tuple(declare_numbers(self, "sensor_bias", [0.0] * 6,
                                           "6 numbers: a constant offset ([vx vy vz ux uy uz])")),
                quantization=tuple(declare_numbers(self, "sensor_quantization", [0.0] * 6, six)),
                drop_probability=declare_typed(self, "sensor_drop_probability", 0.0,
                                               "a number in [0, 1)"),
                publish_rates=declare_typed(self, "publish_rates", True,
                                            "a boolean: states carry the strain rates too"),
                sensed_nodes_per_segment=sensed if sensed > 0 else None,
                seed=declare_typed(self, "sensor_seed", 0, "an integer: the sensor noise's seed"))
            actuators = ActuatorSettings(
                lag=lag,
                force_rate_limit=declare_typed(self, "actuator_force_rate_limit", 0.0,
                                               "a number >= 0 (N/s; 0 = none)"),
                moment_rate_limit=declare_typed(self, "actuator_moment_rate_limit", 0.0,
                                                "a number >= 0 (N m/s; 0 = none)"))
        except ValueError as exc:
            raise ParameterError("sensor/actuator parameters", str(exc)) from None
        if sensed < 0:
            raise ParameterError("sensed_nodes_per_segment",
                                 f"expected an integer >= 0, got {sensed}")
        # ONE model, measured once per sample: the same draws as in-process for the same seed
        try:
            self.sensors = None if sensors.ideal else SensorModel(
                sensors, [self.arm.segment_nodes(k) for k in self.segments])
        except ValueError as exc:
            raise ParameterError("sensed_nodes_per_segment", str(exc)) from None
        self.actuators = None if actuators.ideal else ActuatorModel(actuators, self.arm.dt,
                                                                    self.arm.n_nodes + 1)
