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


EXECUTORS = ("events", "single")


def make_executor(node):
    """The executor named by the node's ``executor`` parameter (declared here): ``events``
    (rclpy.experimental.EventsExecutor, about 2x the default executor's lockstep throughput,
    DESIGN.md section 7; the default) or ``single`` (SingleThreadedExecutor)."""
    kind = str(node.declare_parameter("executor", "events").value)
    if kind not in EXECUTORS:
        raise ValueError(f"parameter 'executor' must be one of {EXECUTORS}, got {kind!r}")
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
    executor.add_node(node)
    return executor


def spin_until(executor, future=None, timeout_s: float | None = None, slice_s: float = 0.25) -> bool:
    """Run callbacks until ``future`` is done (None: until shutdown), ``timeout_s`` passes or the
    context shuts down (SIGINT/SIGTERM). Returns whether the future is done.

    Always spins in bounded slices: on this install (rclpy 7.1.5) EventsExecutor.spin() and
    spin_until_future_complete() without a timeout busy-wait and never run a callback.
    """
    import time

    import rclpy
    from rclpy.task import Future

    target = future if future is not None else Future()
    end = None if timeout_s is None else time.monotonic() + timeout_s
    while rclpy.ok() and not target.done():
        step = slice_s if end is None else min(slice_s, end - time.monotonic())
        if step <= 0.0:
            break
        executor.spin_until_future_complete(target, timeout_sec=step)
    return target.done()
