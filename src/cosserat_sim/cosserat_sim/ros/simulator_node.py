"""Node ``simulator``: the rod simulator on the wire contract (DESIGN.md section 6).

Publishes /clock (sim time), ``<ns>/segment_<k>/state`` (the strains and strain rates of segment
k's nodes, stamp = sample time), ``<ns>/backbone`` (PoseArray of the node poses) every sample and
``<ns>/markers`` (a line strip and segment-boundary spheres) every ``visualization_every`` steps,
``/diagnostics`` (solver iterations and residual, segments heard from, rejected commands, step
rate, total mass) and, once, ``<ns>/description`` (std_msgs/String, JSON: arm, actuation model,
N, dt, n_steps: the plant's side of what ``soft-arm report`` reads; the scenario comes from the
reference node's ``<ns>/scenario``). ``<ns>/backbone`` carries every node's pose at every
sample (the shape metrics are computed from it). Subscribes to ``<ns>/segment_<k>/command``.

Modes:

- ``lockstep``: publish the state at t_i, wait until a command stamped t_i came from every
  segment, set the actuation (sampled timing: offset = command, gains none), step, repeat. The
  step is triggered from the command callback of the last segment to answer, so one
  single-threaded (events) executor does everything without a spin loop. A segment that has not
  answered within ``command_timeout_s`` (wall) is marked failed: zero actuation, counted and
  reported; later steps do not wait for it, but use its command again as soon as one answers in
  time (it is then marked recovered).
- ``realtime``: a wall-clock timer at dt steps with the latest command of each segment; a command
  older than ``staleness_s`` (sim time; 0 = one dt) counts as missing (zero actuation). Ticks that
  come late by more than half a period, or steps slower than dt, count as deadline misses.

Commands (docs/hardware_driver.md section 7) are checked, clamped and taken in by
cosserat_sim.ros.command_intake (what is rejected, late or clamped, and how it is counted); the
parameters of the plant's hardware models and faults are declared by
cosserat_sim.ros.sim_parameters.

The node is this module's __init__, watchdog and end of the run; its other jobs are mixins
beside it: the start-up wait and the graph watch (cosserat_sim.ros.sim_startup), one step
(cosserat_sim.ros.sim_step), the wait for the recorder (cosserat_sim.ros.record_window) and what
it publishes about itself (cosserat_sim.ros.sim_reporting).

Test-only fault: ``test_tip_force`` (N, global [fx, fy, fz]; default zero = off) is applied at
the tip from ``test_tip_force_from_s`` (sim time) on, to make the solver fail mid-run.

The plant is hardware's stand-in (DESIGN.md section 1): it is given an arm description
(arm_interface.ros_params.ARM_PARAMETERS), a step count (``n_steps``, or ``duration`` s) and its
commands, nothing else: no scenario, reference or gain, and it imports neither
segment_controller nor reference_gen. Its cross-section follows its own stretch (RodSimulator).
The run starts at rest: zero actuation, passive static equilibrium under gravity, then step 0.

Completeness (lockstep): the recorder acknowledges on ``<ns>/recorder/ack`` (std_msgs/Int64: the
stamp, ns, of the newest state sample it holds from every segment) and the simulator publishes
sample i only once sample i - ``record_window`` is acknowledged, and ends only once the last
one is: a stalled recorder pauses the run instead of losing samples (the publishers' history of
10 always holds the unacknowledged ones). The same holds for the /clock of that sample and
every command taken up to it, from the recorder's ``<ns>/recorder/held``
(cosserat_sim.ros.record_coverage: a command the recorder lags on while the states flow would
otherwise be pushed out of its controller's history). A recorder gone from the graph, or silent
for ``record_timeout_s``, stops the run (exit 1). Real-time: never paced by the recorder; the lag
is reported (``recorder_lag_steps``, ``recorder_lag_max_steps``), losses by the recorder itself.

Authenticity: with a run key (environment, arm_interface.command_auth) every state is tagged and
every command must carry segment k's tag, else it is rejected (``rejected_auth``) before any
other check. In any case a publisher on command k other than the controller matched at start-up
is reported (``foreign_publishers``).

Exit status: 0 after the last step (a final diagnostics message says so); 1 on a SolverError,
a required node (the recorder) lost, or another failure during the run (an ERROR diagnostics
message names the step); 2 when the subscribers never matched within ``startup_timeout_s``, a
required node exited during start-up, or a parameter is invalid; 0 on SIGINT/SIGTERM (a clean
stop, said on /diagnostics).

Progress goes to stdout, one line per ``progress_period_s``:
``progress <steps done>/<total> <steps/s> steps/s t=<sim time> s``, for a person reading the
log (`soft-arm launch` follows the run on the wire: docs/hardware_driver.md section 8).
"""
from __future__ import annotations

from arm_interface.early_stop import stop_quietly_while_starting

# a stop while the imports below run: one line, no traceback
stop_quietly_while_starting("cosserat_sim.ros.simulator_node", "simulator")

import os
import sys
import time as wallclock

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from arm_interface import command_auth, intake, wire
from arm_interface.config import ParameterError
from arm_interface.ros_executor import make_executor, spin_until
from arm_interface.ros_liveness import advertise_driver
from arm_interface.ros_params import (
    arm_from_parameters,
    declare_arm_parameters,
    declare_typed,
    exit_on_config_error,
)
from arm_interface.ros_wire import qos_profile
from arm_interface.wire_bytes import SegmentReader, SegmentStateWriter
from cosserat_sim.errors import SolverError
from cosserat_sim.ros.command_intake import CommandIntake
from cosserat_sim.ros.record_window import RecordWindow
from cosserat_sim.ros.sim_parameters import SimulatorParameters
from cosserat_sim.ros.sim_reporting import REJECTION_KINDS, SimulatorReporting
from cosserat_sim.ros.sim_startup import (
    EXIT_OK,
    EXIT_RUN_FAILED,
    EXIT_STARTUP_FAILED,
    SimulatorStartup,
)
from cosserat_sim.ros.sim_step import SimulatorStep
from cosserat_sim.ros.startup import WaitList, wait_descriptor
from cosserat_sim.simulator import RodSimulator

MODES = ("lockstep", "realtime")
#: s, the rod kernel's first compile on a 2-core machine (said at start-up when it will run)
KERNEL_COMPILE_S = 15.0
#: s the ending node waits (at most) for its readers to acknowledge its last samples: past one
#: periodic heartbeat of Fast DDS's reliable writers (3 s), the one that repairs a lost last sample
DELIVERY_TIMEOUT_S = 5.0


class SimulatorNode(SimulatorStartup, SimulatorStep, RecordWindow, SimulatorReporting,
                    CommandIntake, SimulatorParameters, Node):
    """See the module docstring. ``done`` resolves to the process exit status."""

    def __init__(self) -> None:
        super().__init__("simulator")
        self._declare_run_parameters()
        self._declare_fault_parameters()
        self._declare_realism_parameters()
        self._open_plant()
        self._open_wire(self.params.namespace)
        self._init_run_bookkeeping()
        self._publish_description()
        self.startup_timer = self.create_timer(0.05, self._check_startup)
        self.watchdog = self.create_timer(min(0.05, self.command_timeout_s / 5.0), self._watchdog)
        self.tick_timer = None
        arm = self.arm
        self.get_logger().info(
            f"plant {arm.name} ({arm.actuation_model}), N = {arm.n_nodes}, "
            f"dt = {arm.dt} s, {self.n_steps} steps, {self.mode}; waiting for "
            f"{self.wait.describe()}")

    def _declare_run_parameters(self) -> None:
        """The arm, the mode and the run's length and timeouts (s), the wait list and the run
        key; a bad value raises ParameterError naming its key."""
        self.params = declare_arm_parameters(self)
        self.mode = declare_typed(self, "mode", "lockstep", "lockstep or realtime")
        timing = declare_typed(self, "timing", "sampled",
                              "sampled: each command held over its step (implicit: in-process)")
        self.command_timeout_s = declare_typed(self, "command_timeout_s", 2.0, "a number > 0 (s)")
        # the name docs/hardware_driver.md and `soft-arm conformance` use; wins when set
        alias = declare_typed(self, "command_timeout", 0.0, "a number > 0 (s)")
        if alias > 0.0:
            self.command_timeout_s = alias
        staleness = declare_typed(self, "staleness_s", 0.0, "a number >= 0 (s)")
        n_steps = declare_typed(self, "n_steps", 0, "an integer >= 1 (0: from duration)")
        duration = declare_typed(self, "duration", 0.0, "a number > 0 (s)")
        self.startup_timeout_s = declare_typed(self, "startup_timeout_s", 60.0, "a number > 0 (s)")
        self.settle_s = declare_typed(self, "settle_s", 0.3, "a number >= 0 (s)")
        self.visualization_every = declare_typed(self, "visualization_every", 10,
                                                 "an integer >= 0 (0: no markers)")
        self.diagnostics_period_s = declare_typed(self, "diagnostics_period_s", 1.0,
                                                  "a number > 0 (s)")
        self.progress_period_s = declare_typed(self, "progress_period_s", 0.5, "a number > 0 (s)")
        self.frame_id = declare_typed(self, "frame_id", "world",
                                      "the frame of the backbone poses and markers")
        self.record_window = declare_typed(self, "record_window", 2,
                                           "an integer >= 0 (samples; 0: no back-pressure)")
        self.record_timeout_s = declare_typed(self, "record_timeout_s", 30.0, "a number > 0 (s)")
        if self.mode not in MODES:
            raise ParameterError("mode", f"expected one of {', '.join(MODES)}, got {self.mode!r}")
        if timing != "sampled":
            raise ParameterError("timing", f"expected 'sampled' in a distributed run (the "
                                           f"implicit law needs the controller inside the "
                                           f"solver), got {timing!r}")
        for name, value in (("command_timeout_s", self.command_timeout_s),
                            ("startup_timeout_s", self.startup_timeout_s),
                            ("record_timeout_s", self.record_timeout_s)):
            if not value > 0.0:
                raise ParameterError(name, f"expected a number > 0 (s), got {value}")
        arm = self.arm = arm_from_parameters(self.params)
        self.dt = arm.dt
        self.staleness_ns = wire.seconds_to_nanoseconds(staleness if staleness > 0.0 else arm.dt)
        if n_steps < 0 or not duration >= 0.0:
            raise ParameterError("n_steps" if n_steps < 0 else "duration",
                                 "expected a value > 0 (n_steps, or duration in s)")
        if n_steps == 0:
            n_steps = int(round(duration / arm.dt))
        if n_steps <= 0:
            raise ParameterError("duration", "missing: expected a number > 0 (s) or n_steps >= 1 "
                                             "(the plant does not know the scenario's duration)")
        self.n_steps = n_steps
        self.n_segments = arm.n_segments
        self.segments = list(range(1, self.n_segments + 1))
        self.rows = {k: np.asarray(arm.segment_nodes(k)) for k in self.segments}
        self.node_tuples = {k: tuple(int(j) for j in self.rows[k]) for k in self.segments}
        # each segment's rows of the (N+1, 6) arrays as a slice (its nodes are consecutive):
        # the hot path's views, not fancy-index copies
        self.row_slices = {k: slice(int(r[0]), int(r[-1]) + 1) for k, r in self.rows.items()}
        assert all((np.diff(r) == 1).all() for r in self.rows.values())
        self.wait = WaitList.parse(
            self.declare_parameter("wait_for_subscribers", ["controllers", "recorder"],
                                   wait_descriptor()).value,
            self.n_segments)
        run_key = os.environ.get(command_auth.RUN_KEY_ENV, "")
        try:
            self.keys = ({k: command_auth.segment_key(run_key, k) for k in self.segments}
                         if run_key else None)
            #: signs <ns>/description and /diagnostics (the recorder keeps only the run's own)
            self.document_key = command_auth.document_key(run_key) if run_key else None
        except ValueError:
            raise ParameterError(command_auth.RUN_KEY_ENV, "expected a hex key") from None

    def _open_plant(self) -> None:
        """The plant: at rest, zero actuation, passive static equilibrium under gravity."""
        from cosserat_sim import kernel

        arm = self.arm
        if kernel.needs_compiling():
            self.get_logger().info("compiling the rod kernel into numba's cache (about "
                                   f"{KERNEL_COMPILE_S:.0f} s, once after an install or a "
                                   "kernel change)")
        self.sim = RodSimulator(self._plant_arm(arm))
        if arm.actuation_model == "distributed_load":
            # paper-literal -f_e compensation needs R inside the sweep: implicit timing only
            self.sim.set_environment_compensation(False)
        self.offset = np.zeros((arm.n_nodes + 1, 6))
        self.limits = self._actuator_limits()
        self.limit_source = ("max_force/max_moment parameters" if self.max_force > 0.0
                             and self.max_moment > 0.0 else
                             f"the arm's max_actuator_strain = {arm.max_actuator_strain}" +
                             (" and a parameter" if self.max_force > 0.0 or self.max_moment > 0.0
                              else ""))
        self.sim.set_actuation(self.offset)
        self.sim.solve_static()

    def _open_wire(self, ns: str) -> None:
        """The publishers and subscriptions under the wire namespace ``ns``."""
        self.clock_pub = self.create_publisher(Clock, wire.CLOCK_TOPIC, qos_profile("clock"))
        self.state_pubs = {k: self.create_publisher(JointState, wire.state_topic(k, ns),
                                                    qos_profile("state")) for k in self.segments}
        self.backbone_pub = self.create_publisher(PoseArray, wire.backbone_topic(ns),
                                                  qos_profile("backbone"))
        self.markers_pub = self.create_publisher(MarkerArray, wire.markers_topic(ns),
                                                 qos_profile("markers"))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                     qos_profile("diagnostics"))
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.description_pub = self.create_publisher(String, wire.normalize_namespace(ns) +
                                                     "/description", latched)
        self.command_subs = {}
        for k in self.segments:
            self.command_subs[k] = self.create_subscription(
                JointState, wire.command_topic(k, ns),
                intake.guarded((lambda data, k=k: self._on_command_bytes(k, data)),
                               (lambda exc, k=k: self._on_command_error(k, exc))),
                qos_profile("command", wire.ACTING_READER_DEPTH), raw=True)
        self._init_record_window(ns)  # the recorder's back-pressure
        self.heartbeat = advertise_driver(self, ns)  # the other nodes watch it (DriverWatch)
        self.state_msgs = {k: JointState() for k in self.segments}  # sensor-model states
        # the hot path: states and commands as bytes (arm_interface.wire_bytes)
        self.state_writers = {k: SegmentStateWriter(self.node_tuples[k], self.keys is not None)
                              for k in self.segments}
        self.command_readers = {k: SegmentReader(self.node_tuples[k], "command")
                                for k in self.segments}
        self.clock_msg = Clock()
        self._init_visualization()

    def _init_run_bookkeeping(self) -> None:
        """The run's progress and counters, before step 0."""
        self.done: Future = Future()
        self.started = False
        self.step_index = 0
        self.t_ns = 0
        self.waiting = False
        self.answered = {k: False for k in self.segments}
        self.pending: set[int] = set()
        self.failed: set[int] = set()
        self.heard_last_step: list[int] = []
        self.latest: dict[int, tuple[int, np.ndarray]] = {}
        self.rejections = {k: dict.fromkeys(REJECTION_KINDS, 0) for k in self.segments}
        self.command_freshness = intake.Freshness()  # per segment, tagged commands only
        self.last_rejection = {k: "" for k in self.segments}
        self.late = {k: 0 for k in self.segments}
        self.clamped = {k: 0 for k in self.segments}
        self.rejoins = {k: 0 for k in self.segments}
        self.prev_t_ns = -1
        self.timeouts = {k: 0 for k in self.segments}
        self.zeroed_steps = {k: 0 for k in self.segments}
        #: real-time samples the sensor model dropped (never published: the bag cannot hold them)
        self.sensor_dropped = {k: 0 for k in self.segments}
        self.deadline_misses = 0
        self.iterations_total = 0
        self.iterations_max = 0
        self.retries_total = 0
        self.last_report = None
        self.residual_max = 0.0
        self.wall_start = 0.0
        self.publish_wall = 0.0
        self.last_tick = 0.0
        self.next_progress = 0.0
        self.next_diagnostics = 0.0
        self.progress_mark = (0, 0.0)
        self.recent_rate = 0.0
        self.created_wall = wallclock.perf_counter()
        self.matched_since: float | None = None
        self.seen_nodes: set[str] = set()  #: required nodes seen on the graph during start-up
        self.matched_command_gids: dict[int, set[bytes]] = {}
        self.foreign = {k: 0 for k in self.segments}  #: foreign publishers seen on command k
        self.next_graph_check = 0.0
        self.all_failed_said = False
        self.stop_reason = ""

    def _watchdog(self) -> None:
        if self.done.done():
            return
        now = wallclock.perf_counter()
        if self.started and now >= self.next_graph_check:
            self.next_graph_check = now + 0.5
            self._check_graph()
            if self.done.done():
                return
        if self.blocked_since is not None and now - self.blocked_since > self.record_timeout_s:
            missing = "" if self.coverage is None else self.coverage.missing(
                wire.seconds_to_nanoseconds(max(0, self.step_index - self.record_window) * self.dt))
            self._fail(f"the recorder acknowledged nothing for {self.record_timeout_s:.0f} s "
                       f"(last: t = {self.record_ack_ns / 1e9:.6f} s"
                       + (f"; {missing}" if missing else "") + "): stopping, the run would "
                       "go unrecorded", self.step_index, self.step_index * self.dt)
            return
        if not (self.started and self.waiting):
            return
        if now - self.publish_wall < self.command_timeout_s:
            return
        for k in sorted(self.pending):
            self.timeouts[k] += 1
            self.failed.add(k)
            self.get_logger().error(
                f"segment {k}: no command for t = {self.t_ns / 1e9:.6f} s within "
                f"{self.command_timeout_s} s: marked failed (zero actuation)")
        self.pending.clear()
        self._publish_diagnostics(*self._status())
        self._advance()
        self._pump()

    def _finish_run(self, now: float) -> None:
        wall = now - self.wall_start
        rate = self.step_index / max(wall, 1e-9)
        self.recent_rate = rate
        level, message = self._status()
        message = (f"finished: {self.step_index} steps in {wall:.2f} s ({rate:.1f} steps/s)"
                   + message[len("running"):])
        self._publish_diagnostics(level, message)
        print(f"progress {self.step_index}/{self.n_steps} {rate:.1f} steps/s "
              f"t={self.step_index * self.dt:.3f} s", flush=True)
        print(message, flush=True)
        self.get_logger().info(message)
        self._finish(EXIT_OK)

    def _fail(self, message: str, step: int | None = None, t: float | None = None,
              code: int = EXIT_RUN_FAILED) -> None:
        """ERROR status naming the step that failed (stopped_at_step / stopped_at_time_s: the
        step the run could not reach; step / time_s: the last one done), then exit ``code``."""
        if self.done.done():
            return
        self.get_logger().error(message)
        print(f"error: {message}", file=sys.stderr, flush=True)
        extra = {"error": message}
        if step is not None:
            extra.update(stopped_at_step=int(step), stopped_at_time_s=float(t))
        self._publish_diagnostics(DiagnosticStatus.ERROR, message, extra)
        self._finish(code)

    def deliver_last_samples(self, timeout_s: float) -> bool:
        """Wait (at most ``timeout_s``) until every reliable reader acknowledged this node's
        last samples, its final status among them: a sample lost on the way is sent again only
        while its writer lives. True when all were acknowledged."""
        from rclpy.duration import Duration

        end = wallclock.monotonic() + timeout_s
        delivered = True
        for pub in (self.diagnostics_pub, self.clock_pub, self.backbone_pub,
                    *self.state_pubs.values()):
            left = max(0.0, end - wallclock.monotonic())
            delivered = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and \
                delivered
        return delivered

    def stop_requested(self, signal_name: str) -> None:
        """SIGINT/SIGTERM: a clean stop (exit 0), said on /diagnostics."""
        if self.done.done():
            return
        message = (f"stopped by {signal_name} after {self.step_index} of {self.n_steps} steps "
                   f"(t = {self.step_index * self.dt:.6g} s)")
        print(message, flush=True)
        self.get_logger().info(message)
        self._publish_diagnostics(DiagnosticStatus.WARN, message,
                                  {"stopped_by": signal_name})
        self._finish(EXIT_OK)

    def _finish(self, code: int) -> None:
        self.waiting = False
        if self.tick_timer is not None:
            self.tick_timer.cancel()
        self.watchdog.cancel()
        self.startup_timer.cancel()
        if not self.done.done():
            self.done.set_result(code)


SUMMARY = """\
The Cosserat-rod plant (hardware's stand-in): steps the rod (BDF2 in time, RK4 in arc length,
shooting on the base wrench), publishes each segment's local strain state (v, u) on
<ns>/segment_<k>/state and applies each segment's command from <ns>/segment_<k>/command. In
lockstep it waits for every command of a step (or command_timeout_s); in realtime it steps
on the wall clock. It knows no scenario, reference or gain."""


def main(argv: list[str] | None = None) -> int:
    from arm_interface.ros_lifecycle import StopSignal, close_node, freeze_heap, start_node_process

    start_node_process("simulator", argv, package="cosserat_sim", summary=SUMMARY,
                       example="--ros-args -r __ns:=/arm -p arm:=hydrogel -p duration:=10.0")
    stop = StopSignal()
    node = executor = None
    code = EXIT_OK
    try:
        try:
            node = exit_on_config_error("simulator", SimulatorNode)
        except SolverError as exc:
            print(f"simulator: error: initial static solve failed: {exc}", file=sys.stderr,
                  flush=True)
            return EXIT_RUN_FAILED
        executor = exit_on_config_error("simulator", lambda: make_executor(node))
        freeze_heap()
        spin_until(executor, node.done, stop=stop, between=node.heartbeat.beat)
        if not node.done.done():
            node.stop_requested(stop.signal_name or "shutdown")
        code = int(node.done.result())
        # let reliable writers deliver the last samples before the process goes away
        node.deliver_last_samples(DELIVERY_TIMEOUT_S)
        spin_until(executor, None, timeout_s=0.5)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        code = EXIT_OK if node is None or not node.done.done() else int(node.done.result())
    except Exception as exc:  # noqa: BLE001 - bad parameters / arm: one line, no traceback
        print(f"simulator: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        code = EXIT_STARTUP_FAILED if node is None else EXIT_RUN_FAILED
    finally:
        close_node(node, stop, executor, code)
    return code


if __name__ == "__main__":
    sys.exit(main())
