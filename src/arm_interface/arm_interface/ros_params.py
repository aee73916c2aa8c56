"""Typed ROS parameters every node shares, one-line configuration errors, and the arm parameters
(the plant's, and each controller's model of it).

The arm parameters are all a plant needs (DESIGN.md section 1): a preset and its overrides.
What only the reference node knows (the scenario) is in reference_gen.ros; gains in
segment_controller.ros. Nothing here imports rclpy at module level, so the pure checks run
without ROS.

The executor and bounded spinning are in arm_interface.ros_executor, driver liveness in
arm_interface.ros_liveness, a process's start, stop, parent death, heap freezing and teardown
in arm_interface.ros_lifecycle. Importing this module has no side effects.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, fields

#: exit status of every executable for a bad parameter or arm description (before it starts)
EXIT_CONFIG = 2

#: Arm parameters (name -> default) of every node that models the arm. 0 / "" = the preset's.
ARM_PARAMETERS: dict[str, object] = {
    "arm": "hydrogel",  #: preset name or arm YAML path
    "actuation": "",  #: active_stress | distributed_load; "" = the preset's
    "n_nodes": 0,  #: N; 0 = the preset's
    "dt": 0.0,  #: s; 0 = the preset's
    "tip_radius": 0.0,  #: m; 0 = the preset's (the shear scenario's uniform arm: = base_radius)
    #: topic namespace of the wire contract; "" = the node's own (``-r __ns:=/arm2``), /arm for
    #: a node in the root namespace; "/" = the root
    "namespace": "",
}

#: what each arm parameter is (its --help and ``ros2 param describe``)
ARM_PARAMETER_TEXT: dict[str, str] = {
    "arm": "a preset name (config/arms: hydrogel, silicone_paper, silicone_rubber) or the path "
           "of an arm YAML",
    "actuation": "active_stress or distributed_load ('': the preset's)",
    "n_nodes": "an integer >= 0: the rod's nodes N (0: the preset's)",
    "dt": "a number >= 0: the time step (s; 0: the preset's)",
    "tip_radius": "a number >= 0: the tip radius (m; 0: the preset's)",
    "namespace": "the wire namespace ('': the node's own, /arm at the root; '/': the root)",
}

@dataclass(frozen=True)
class ArmParameters:
    """The arm parameters of one node (see ARM_PARAMETERS)."""

    arm: str = "hydrogel"
    actuation: str = ""
    n_nodes: int = 0
    dt: float = 0.0
    tip_radius: float = 0.0
    namespace: str = "/arm"


#: preset keys that the arm parameters override -> the parameter's name
_OVERRIDE_PARAMETERS = {"actuation_model": "actuation", "n_nodes": "n_nodes", "dt": "dt",
                        "tip_radius": "tip_radius"}


def check_arm_parameters(p) -> None:
    """Checks that need no arm (``p``: anything with ArmParameters' fields); ParameterError."""
    from arm_interface.config import ParameterError

    if not str(p.arm).strip():
        raise ParameterError("arm", "expected a preset name or an arm YAML path, got ''")
    if p.n_nodes < 0:
        raise ParameterError("n_nodes", f"expected an integer >= 1 (0 = the preset's), "
                                        f"got {p.n_nodes}")
    if p.dt < 0.0 or p.dt != p.dt:
        raise ParameterError("dt", f"expected a number > 0 (s; 0 = the preset's), got {p.dt}")
    if p.tip_radius < 0.0 or p.tip_radius != p.tip_radius:
        raise ParameterError("tip_radius", f"expected a number > 0 (m; 0 = the preset's), "
                                           f"got {p.tip_radius}")


def arm_from_parameters(p):
    """The ArmDescription of a preset with its overrides (actuation, N, dt, tip radius),
    validated by arm_interface.config.load_arm. A bad override or an unknown preset is a
    ParameterError naming the parameter; other errors a ConfigError naming the preset key."""
    from arm_interface.config import ConfigError, ParameterError, load_arm

    check_arm_parameters(p)
    overrides: dict[str, object] = {}
    if p.actuation:
        overrides["actuation_model"] = p.actuation
    if p.n_nodes != 0:
        overrides["n_nodes"] = int(p.n_nodes)
    if p.dt != 0.0:
        overrides["dt"] = float(p.dt)
    if p.tip_radius != 0.0:
        overrides["tip_radius"] = float(p.tip_radius)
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


_KINDS = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}


def has_kind(value, kind: type) -> bool:
    """Whether ``value`` is of ``kind`` (bool, int, float or str) as a parameter: an integer is
    a float, a bool is no number."""
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, kind)


def declare_typed(node, name: str, default, expected: str = "", tunable: bool = False):
    """Declare parameter ``name`` and return its value, checked against ``default``'s type
    (an integer is accepted for a float parameter: ``-p duration:=10``). ParameterError (one
    line) otherwise, rather than rclpy's type exception; ``expected`` completes the message and
    is the parameter's description (``ros2 param describe``). Read-only (``ros2 param set``
    refuses it) unless ``tunable``: the node then validates and applies a change itself."""
    from rcl_interfaces.msg import ParameterDescriptor

    from arm_interface.config import ParameterError

    kind = type(default)
    description = (expected or _KINDS.get(kind, kind.__name__)) + (
        "" if tunable else " (read-only: set at start-up)")
    value = node.declare_parameter(name, default, ParameterDescriptor(
        dynamic_typing=True, read_only=not tunable, description=description)).value
    if not has_kind(value, kind):
        shown = "not set" if value is None else f"{value!r} ({type(value).__name__})"
        raise ParameterError(name, f"expected {expected or _KINDS.get(kind, kind.__name__)}, "
                                   f"got {shown}")
    return kind(value) if kind in (int, float) else value


def declare_numbers(node, name: str, default: list[float], expected: str = "a list of numbers"):
    """Declare a list-of-numbers parameter that also takes integers (``[100, 0, 0]``); returns
    a list of floats. ParameterError (one line) otherwise."""
    from rcl_interfaces.msg import ParameterDescriptor

    from arm_interface.config import ParameterError

    value = node.declare_parameter(name, list(default), ParameterDescriptor(
        dynamic_typing=True, read_only=True,
        description=f"{expected} (read-only: set at start-up)")).value
    if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ParameterError(name, f"expected {expected}, got {value!r}")
    return [float(v) for v in value]


def resolve_namespace(node, declared: str) -> str:
    """The wire namespace of ``node`` (normalized, "" = the root): ``declared`` when set ("/":
    the root), else the node's own namespace, so ``-r __ns:=/arm2`` moves its topics too; /arm
    for a node in the root namespace (``ros2 run`` without ``__ns``)."""
    from arm_interface import wire

    if declared.strip():
        return wire.normalize_namespace(declared)
    own = node.get_namespace()
    return wire.normalize_namespace(wire.DEFAULT_NAMESPACE if own in ("", "/") else own)


def declare_arm_parameters(node) -> ArmParameters:
    """Declare ARM_PARAMETERS on an rclpy node and return their values (types checked; the
    namespace resolved, resolve_namespace)."""
    values = {f.name: declare_typed(node, f.name, ARM_PARAMETERS[f.name],
                                    ARM_PARAMETER_TEXT[f.name])
              for f in fields(ArmParameters)}
    values["namespace"] = resolve_namespace(node, values["namespace"])
    return ArmParameters(**values)


def ros_parameter_args(p) -> list[str]:
    """``-p name:=value`` arguments that reproduce the dataclass ``p`` on a command line."""
    out: list[str] = []
    for f in fields(p):
        value = getattr(p, f.name)
        if isinstance(value, str):
            # quoted so ROS parses it as a string even when it looks like a number or is empty
            text = "'" + value.replace("'", "") + "'"
        elif isinstance(value, float):
            text = repr(float(value))
        else:
            text = str(int(value))
        out += ["-p", f"{f.name}:={text}"]
    return out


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

