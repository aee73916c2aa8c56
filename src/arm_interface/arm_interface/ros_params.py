"""ROS helpers every node shares: typed parameters, one-line configuration errors, the executor,
bounded spinning, and the arm parameters (the plant's, and each controller's model of it).

The arm parameters are all a plant needs (DESIGN.md section 1): a preset and its overrides.
What only the reference node knows (the scenario) is in reference_gen.ros; gains in
segment_controller.ros. Nothing here imports rclpy at module level, so the pure checks run
without ROS.
"""
from __future__ import annotations

import faulthandler
import sys
from dataclasses import dataclass, fields

# a native crash in a node (rclpy's EventsExecutor has known ones, ros2/rclpy#1644) prints the
# Python stack to the node's log instead of vanishing with signal 11 (not where stderr is no
# file, e.g. captured by a test runner)
try:
    faulthandler.enable()
except (OSError, ValueError, AttributeError):
    pass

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
    from arm_interface.config import ParameterError
    from rcl_interfaces.msg import ParameterDescriptor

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
    from arm_interface.config import ParameterError
    from rcl_interfaces.msg import ParameterDescriptor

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
    values = {f.name: declare_typed(node, f.name, ARM_PARAMETERS[f.name])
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


def spin_until(executor, future=None, timeout_s: float | None = None, slice_s: float = 0.25,
               between=None, stop: "StopSignal | None" = None) -> bool:
    """Run callbacks until ``future`` is done (None: until shutdown), ``timeout_s`` passes or the
    context shuts down (SIGINT/SIGTERM). ``between()`` (optional) runs after every slice: with
    the EventsExecutor timers do not fire on this install, so periodic checks go there.
    ``stop`` (a StopSignal): return as soon as a stop was requested. Returns whether the
    future is done.

    Always spins in bounded slices: on this install (rclpy 7.1.5) EventsExecutor.spin() and
    spin_until_future_complete() without a timeout busy-wait and never run a callback.
    """
    import time

    import rclpy
    from rclpy.task import Future

    target = future if future is not None else Future()
    end = None if timeout_s is None else time.monotonic() + timeout_s
    while rclpy.ok() and not target.done() and not (stop is not None and stop.requested):
        step = slice_s if end is None else min(slice_s, end - time.monotonic())
        if step <= 0.0:
            break
        executor.spin_until_future_complete(target, timeout_sec=step)
        if between is not None and not target.done():
            between()
            if target.done():
                break
    return target.done()


#: topic (under the namespace) of the driver's heartbeat: std_msgs/Empty, published every
#: DRIVER_HEARTBEAT_PERIOD_S of wall-clock time while the driver runs
DRIVER_ALIVE_SUFFIX = "/driver/alive"
DRIVER_LEASE_S = 1.0
DRIVER_HEARTBEAT_PERIOD_S = 0.25
#: s without a heartbeat after which a watcher takes the driver for gone (a driver stopped or
#: starved for this long is gone too: nothing it publishes can be trusted to come)
DRIVER_HEARTBEAT_TIMEOUT_S = 3.0


def leased_qos(depth: int = 10, lease_s: float = DRIVER_LEASE_S):
    """Reliable, volatile, KEEP_LAST ``depth`` with AUTOMATIC liveliness of ``lease_s``: a
    writer whose process dies lapses within ``lease_s`` (the graph takes ~20 s after SIGKILL).
    Used for the recorder's acknowledgements (cosserat_sim.ros.startup.RECORDER_ACK_SUFFIX)."""
    from rclpy.duration import Duration
    from rclpy.qos import LivelinessPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=Duration(seconds=lease_s))


def driver_alive_qos(lease_s: float = DRIVER_LEASE_S):
    """QoS of DRIVER_ALIVE_SUFFIX (driver and watchers alike): reliable, depth 1, AUTOMATIC
    liveliness of ``lease_s``."""
    return leased_qos(depth=1, lease_s=lease_s)


class DriverHeartbeat:
    """The driver's side of DriverWatch: ``beat()`` as often as convenient (it publishes at most
    every ``period_s`` of wall-clock time). A heartbeat, not only DDS liveliness: Fast DDS does
    not always deliver the liveliness-lost event (ros2/rmw_fastrtps#384; one loaded suite run
    waited 22 s for the graph instead), and event callbacks on an EventsExecutor can crash on
    teardown (ros2/rclpy#1644). A message's absence is seen by every watcher's own clock."""

    def __init__(self, node, namespace: str, period_s: float = DRIVER_HEARTBEAT_PERIOD_S):
        import time

        from std_msgs.msg import Empty

        from arm_interface import wire

        self._clock = time.monotonic
        self.period_s = period_s
        self.publisher = node.create_publisher(
            Empty, wire.normalize_namespace(namespace) + DRIVER_ALIVE_SUFFIX, driver_alive_qos())
        self._msg = Empty()
        self._next = 0.0
        self.beats = 0

    def beat(self) -> None:
        now = self._clock()
        if now >= self._next:
            self._next = now + self.period_s
            self.publisher.publish(self._msg)
            self.beats += 1


def advertise_driver(node, namespace: str) -> DriverHeartbeat:
    """The driver's heartbeat publisher (keep it; call ``beat()`` periodically)."""
    return DriverHeartbeat(node, namespace)


class DriverWatch:
    """Is the driver still there? Two signs, either suffices once the driver was seen:

    - the heartbeat (DriverHeartbeat): none for ``timeout_s`` after one arrived (measured
      ~3 s after a SIGKILL: the timeout plus one check period);
    - the graph (a driver that sends no heartbeat): no publisher left on ``topic`` for
      ``grace_s`` (quick after a clean exit; ~20 s after a crash, Fast DDS's participant lease).

    Call ``arm()`` once the driver's data arrived, then ``check()`` periodically (spin_until's
    ``between``); ``lost`` says the driver is gone.
    """

    def __init__(self, node, topic: str, namespace: str = "/arm", grace_s: float = 1.0,
                 period_s: float = 0.25, timeout_s: float = DRIVER_HEARTBEAT_TIMEOUT_S):
        import time

        from std_msgs.msg import Empty

        from arm_interface import wire

        self._clock = time.monotonic
        self.node, self.topic, self.grace_s, self.period_s = node, topic, grace_s, period_s
        self.timeout_s = timeout_s
        self.seen = False
        self.armed = False
        self.last_beat: float | None = None
        self.beats = 0
        self.absent_since: float | None = None
        self.lost = False
        self.reason = ""
        self._next = self._clock()
        self._alive_sub = node.create_subscription(
            Empty, wire.normalize_namespace(namespace) + DRIVER_ALIVE_SUFFIX, self._on_beat,
            driver_alive_qos())

    def arm(self) -> None:
        """Start judging: call once data from the driver arrived (a stale driver of another run
        on the same domain must not count)."""
        self.armed = True

    def _on_beat(self, _msg) -> None:
        self.last_beat = self._clock()
        self.beats += 1

    def check(self) -> bool:
        """True once the driver is lost (after the watch was armed and the driver seen)."""
        now = self._clock()
        if self.lost or not self.armed or now < self._next:
            return self.lost
        self._next = now + self.period_s
        if self.last_beat is not None and now - self.last_beat > self.timeout_s:
            self.lost = True
            self.reason = f"no heartbeat for {now - self.last_beat:.1f} s"
        elif self.node.count_publishers(self.topic) > 0:
            self.seen, self.absent_since = True, None
        elif self.seen:
            if self.absent_since is None:
                self.absent_since = now
            elif now - self.absent_since >= self.grace_s:
                self.lost = True
                self.reason = f"no publisher on {self.topic} for {now - self.absent_since:.1f} s"
        return self.lost


class StopSignal:
    """SIGINT/SIGTERM as a clean stop. Install before spinning (with rclpy's own handlers off:
    ``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)``): the first signal sets
    ``requested`` (the node finishes its work and exits 0); ``hard_exit_s`` after the first,
    a timer ends the process with ``os._exit`` whatever it is doing (a node must never outlive
    its launcher's stop). Later signals are ignored: the parent-death signal (die_with_parent)
    can arrive twice. ``done()`` is spin_until's ``future``-like check."""

    def __init__(self, hard_exit_s: float = 5.0, code: int = 0):
        import signal

        self.requested = False
        self.signal_name = ""
        self.hard_exit_s = hard_exit_s
        self.code = code
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    @staticmethod
    def block() -> None:
        """Ignore SIGINT/SIGTERM from here on (call when the node starts to exit, and again after
        rclpy's shutdown): rclpy's shutdown puts Python's default handlers back, and a
        launcher's SIGINT arriving during the teardown then killed nodes that were already
        ending cleanly (exit -2, at every normal end once the nodes watched their driver).
        (Blocking with pthread_sigmask is not enough: it holds the main thread only, and DDS's
        threads take the signal.)"""
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)

    def _on_signal(self, signum, _frame) -> None:
        import os
        import signal
        import threading

        if self.requested:
            return  # (a kernel parent-death signal can come twice; the timer bounds the stop)
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        timer = threading.Timer(self.hard_exit_s, os._exit, (self.code,))
        timer.daemon = True
        timer.start()


#: set by `soft-arm launch` to its PID: its children ask the kernel for SIGTERM when it dies
PARENT_PID_ENV = "SOFT_ARM_PARENT_PID"


def die_with_parent() -> None:
    """When started by `soft-arm launch` (PARENT_PID_ENV set): SIGTERM this process when the
    launcher dies, even by SIGKILL (Linux prctl PR_SET_PDEATHSIG); a clean stop follows
    (StopSignal). Without the variable, or off Linux, nothing happens."""
    import os
    import signal

    parent = os.environ.get(PARENT_PID_ENV, "")
    if not parent.isdigit():
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != int(parent):  # the launcher died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)
    _watch_parent(int(parent))


#: s a node may take to stop after its launcher died before it is ended outright
ORPHAN_EXIT_S = 10.0


def _watch_parent(parent: int) -> None:
    """A second line behind PR_SET_PDEATHSIG: a thread that polls the parent PID every 0.5 s.
    Once the launcher is gone it sends this process SIGTERM (the clean stop, should the death
    signal have gone missing) and, if the process is still here ORPHAN_EXIT_S later, prints its
    stacks and ends it (exit 1). Seen once in a loaded suite run: a simulator was still alive
    30 s after its launcher's SIGKILL, without having logged the stop."""
    import os
    import signal
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(ORPHAN_EXIT_S)
        print(f"the launcher is gone and this process did not stop within {ORPHAN_EXIT_S:g} s: "
              f"exiting (stacks follow)", file=sys.stderr, flush=True)
        try:
            faulthandler.dump_traceback(all_threads=True)
        except (OSError, ValueError, AttributeError):
            pass
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def freeze_heap() -> None:
    """Move every object alive now out of the garbage collector's sight (``gc.freeze``): call
    once a node holds its long-lived state (arm, reference, templates), before the run, so the
    collector's passes on the per-step path do not traverse objects that live for the whole
    run; per-step garbage is still collected."""
    import gc

    gc.collect()
    gc.freeze()


def close_node(node, stop: "StopSignal | None" = None, executor=None, code: int = 0,
               hard_exit_s: float = 5.0) -> None:
    """The end of every node's main(): signals are ignored from here on (StopSignal.block), the
    executor lets go of the node before its entities are destroyed (destroying entities an
    EventsExecutor still holds can crash the process, ros2/rclpy#1644), then the node and the
    context go. ``node`` None (the constructor failed): only the context.

    A teardown that takes longer than ``hard_exit_s`` (a process can get stuck inside rclpy's
    teardown) writes every thread's stack to stderr and ends the process with ``code``: a node
    whose work is done never lingers."""
    import os
    import threading

    import rclpy

    def stuck() -> None:
        print(f"teardown stuck for {hard_exit_s:g} s: exiting with {code} (stacks follow)",
              file=sys.stderr, flush=True)
        try:
            faulthandler.dump_traceback(all_threads=True)
        except (OSError, ValueError, AttributeError):
            pass
        os._exit(code)

    watchdog = threading.Timer(hard_exit_s, stuck)
    watchdog.daemon = True
    watchdog.start()
    if stop is not None:
        stop.block()
    try:
        if node is not None:
            if executor is not None:
                try:
                    executor.remove_node(node)
                except Exception:  # noqa: BLE001 - an executor already shut down
                    pass
            node.destroy_node()
        rclpy.try_shutdown()
    except KeyboardInterrupt:  # a signal in the window before block() took over
        pass
    if stop is not None:
        stop.block()
    watchdog.cancel()
