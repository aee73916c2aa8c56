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


#: preset keys that the run parameters override -> the parameter's name
_OVERRIDE_PARAMETERS = {"actuation_model": "actuation", "n_nodes": "n_nodes", "dt": "dt"}

#: exit status of every executable for a bad parameter or arm description (before it starts)
EXIT_CONFIG = 2


def check_run_parameters(p: RunParameters) -> None:
    """Checks of the run parameters that need no arm; ParameterError (one line) otherwise."""
    from arm_interface.config import ParameterError
    from reference_gen.scenarios import SCENARIOS

    if p.scenario not in SCENARIOS:
        raise ParameterError("scenario", f"unknown scenario {p.scenario!r}; expected one of "
                                         f"{', '.join(SCENARIOS)}")
    if not p.arm.strip():
        raise ParameterError("arm", "expected a preset name or an arm YAML path, got ''")
    if p.n_nodes < 0:
        raise ParameterError("n_nodes", f"expected an integer >= 1 (0 = the preset's), "
                                        f"got {p.n_nodes}")
    if p.dt < 0.0 or p.dt != p.dt:
        raise ParameterError("dt", f"expected a number > 0 (s; 0 = the preset's), got {p.dt}")
    if p.amplitude_scale < 0.0 or p.amplitude_scale != p.amplitude_scale:
        raise ParameterError("amplitude_scale", f"expected a number > 0 (0 = the scenario's "
                                                f"default), got {p.amplitude_scale}")


def run_arm(p: RunParameters):
    """The arm preset of a run with its overrides (actuation, N, dt), validated by
    arm_interface.config.load_arm. Raises ConfigError; a bad override or an unknown preset is a
    ParameterError naming the parameter."""
    from arm_interface.config import ConfigError, ParameterError, load_arm

    overrides: dict[str, object] = {}
    if p.actuation:
        overrides["actuation_model"] = p.actuation
    if p.n_nodes != 0:
        overrides["n_nodes"] = int(p.n_nodes)
    if p.dt != 0.0:
        overrides["dt"] = float(p.dt)
    try:
        return load_arm(p.arm, **overrides)
    except ParameterError:
        raise
    except ConfigError as error:
        if error.source.endswith("(override)") and error.key in _OVERRIDE_PARAMETERS:
            raise ParameterError(_OVERRIDE_PARAMETERS[error.key],
                                 f"{error.message} (arm {p.arm!r})") from None
        if error.key is None and error.message.startswith("unknown; available presets"):
            raise ParameterError("arm", f"unknown arm preset {p.arm!r}; expected one of the "
                                        f"{error.message[len('unknown; '):]}") from None
        if error.key is None and error.message == "no such arm description file":
            raise ParameterError("arm", f"no such arm description file: {p.arm}") from None
        raise


def run_scenario(p: RunParameters):
    """The Scenario (reference_gen.scenarios.Scenario) of a run; ``.arm`` is the arm to simulate
    and to hand (one segment at a time) to the controllers. Raises ConfigError (a ValueError,
    one line naming the parameter or the preset key)."""
    from arm_interface.config import ParameterError
    from reference_gen.scenarios import get_scenario

    check_run_parameters(p)
    base = run_arm(p)
    kwargs = {"amplitude_scale": float(p.amplitude_scale)} if p.amplitude_scale > 0.0 else {}
    try:
        return get_scenario(p.scenario, base, **kwargs)
    except ValueError as error:
        if "amplitude_scale" in str(error):
            raise ParameterError("amplitude_scale", str(error)) from None
        raise


def declare_typed(node, name: str, default, expected: str = ""):
    """Declare parameter ``name`` and return its value, checked against ``default``'s type
    (an integer is accepted for a float parameter). ParameterError (one line) otherwise, rather
    than rclpy's type exception; ``expected`` completes the message ("an integer >= 1")."""
    from arm_interface.config import ParameterError
    from rcl_interfaces.msg import ParameterDescriptor

    value = node.declare_parameter(name, default,
                                   ParameterDescriptor(dynamic_typing=True)).value
    kinds = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}
    kind = type(default)
    ok = (isinstance(value, bool) if kind is bool else
          isinstance(value, int) and not isinstance(value, bool) if kind is int else
          isinstance(value, (int, float)) and not isinstance(value, bool) if kind is float else
          isinstance(value, kind))
    if not ok:
        shown = "not set" if value is None else f"{value!r} ({type(value).__name__})"
        raise ParameterError(name, f"expected {expected or kinds.get(kind, kind.__name__)}, "
                                   f"got {shown}")
    return kind(value) if kind in (int, float) else value


def declare_run_parameters(node) -> RunParameters:
    """Declare RUN_PARAMETERS on an rclpy node and return their values (types checked:
    ParameterError; the values themselves are checked by run_scenario)."""
    values = {name: declare_typed(node, name, default) for name, default in RUN_PARAMETERS.items()}
    return RunParameters(
        arm=str(values["arm"]),
        scenario=str(values["scenario"]),
        actuation=str(values["actuation"]),
        n_nodes=int(values["n_nodes"]),
        dt=float(values["dt"]),
        amplitude_scale=float(values["amplitude_scale"]),
        namespace=str(values["namespace"]),
    )


def one_line(error: BaseException) -> str:
    """``str(error)`` on one line (whitespace runs collapsed)."""
    text = " ".join(str(error).split())
    return text or type(error).__name__


def config_errors() -> tuple[type[BaseException], ...]:
    """What a bad parameter or arm description raises while a node starts: ValueError (with
    ConfigError, ParameterError) and rclpy's parameter exceptions."""
    try:
        from rclpy.exceptions import ParameterException
    except ImportError:  # pragma: no cover - the pure-library use without rclpy
        return (ValueError,)
    return (ValueError, ParameterException)


def exit_on_config_error(prog: str, build):
    """``build()`` (a node's constructor, or any start-up check); on a configuration error print
    one line ``<prog>: error: <message naming the key>`` to stderr, shut rclpy down and exit
    with EXIT_CONFIG, before the node ever steps or publishes."""
    import sys

    try:
        return build()
    except config_errors() as error:
        print(f"{prog}: error: {one_line(error)}", file=sys.stderr, flush=True)
        try:
            import rclpy

            rclpy.try_shutdown()
        except ImportError:  # pragma: no cover
            pass
        raise SystemExit(EXIT_CONFIG) from None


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
