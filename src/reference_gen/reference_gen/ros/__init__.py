"""ROS side of reference_gen: the reference node, and the one place the nodes turn their
parameters into a scenario.

The simulator, the segment controllers and the reference node must build the *same* arm from the
same parameters (preset, actuation model, N, dt, the scenario's taper); ``run_scenario`` does it
exactly as the in-process loop (soft_arm.experiment.ClosedLoop) does, so the distributed and
in-process runs see identical section properties.
"""
from __future__ import annotations

from dataclasses import dataclass

#: Node parameters every node of a run shares (name -> default). 0 / "" mean "the preset's".
RUN_PARAMETERS: dict[str, object] = {
    "arm": "hydrogel",  #: preset name or arm YAML path
    "scenario": "bending",  #: one of reference_gen.scenarios.SCENARIOS
    "actuation": "",  #: active_stress | distributed_load; "" = the preset's
    "n_nodes": 0,  #: N; 0 = the preset's
    "dt": 0.0,  #: s; 0 = the preset's
    "amplitude_scale": 0.0,  #: 0 = the scenario's default
    "namespace": "/arm",  #: topic namespace of the wire contract
}


@dataclass(frozen=True)
class RunParameters:
    """The shared parameters of one run (see RUN_PARAMETERS)."""

    arm: str = "hydrogel"
    scenario: str = "bending"
    actuation: str = ""
    n_nodes: int = 0
    dt: float = 0.0
    amplitude_scale: float = 0.0
    namespace: str = "/arm"


def run_scenario(p: RunParameters):
    """The Scenario (reference_gen.scenarios.Scenario) of a run; ``.arm`` is the arm to simulate
    and to hand (one segment at a time) to the controllers. Raises ConfigError / ValueError."""
    from arm_interface.config import load_arm
    from reference_gen.scenarios import get_scenario

    overrides = {"actuation_model": p.actuation} if p.actuation else {}
    base = load_arm(p.arm, **overrides)
    if p.n_nodes > 0:
        base = base.replace(n_nodes=int(p.n_nodes))
    if p.dt > 0.0:
        base = base.replace(dt=float(p.dt))
    kwargs = {"amplitude_scale": float(p.amplitude_scale)} if p.amplitude_scale > 0.0 else {}
    return get_scenario(p.scenario, base, **kwargs)


def declare_run_parameters(node) -> RunParameters:
    """Declare RUN_PARAMETERS on an rclpy node and return their values."""
    values = {}
    for name, default in RUN_PARAMETERS.items():
        values[name] = node.declare_parameter(name, default).value
    return RunParameters(
        arm=str(values["arm"]),
        scenario=str(values["scenario"]),
        actuation=str(values["actuation"]),
        n_nodes=int(values["n_nodes"]),
        dt=float(values["dt"]),
        amplitude_scale=float(values["amplitude_scale"]),
        namespace=str(values["namespace"]),
    )


def ros_parameter_args(p: RunParameters) -> list[str]:
    """``-p name:=value`` arguments that reproduce ``p`` on a node's command line."""
    out: list[str] = []
    for name in RUN_PARAMETERS:
        value = getattr(p, name)
        if isinstance(value, str):
            # quoted so ROS parses it as a string even when it looks like a number or is empty
            text = "'" + value.replace("'", "") + "'"
        elif isinstance(value, float):
            text = repr(float(value))
        else:
            text = str(int(value))
        out += ["-p", f"{name}:={text}"]
    return out
