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
from std_msgs.msg import Int64, Int64MultiArray, String
from visualization_msgs.msg import MarkerArray

from arm_interface import command_auth, intake, wire
from arm_interface.config import ParameterError
from arm_interface.ros_params import (
    advertise_driver,
    leased_qos,
    arm_from_parameters,
    declare_arm_parameters,
    declare_typed,
    exit_on_config_error,
    make_executor,
    spin_until,
)
from arm_interface.ros_wire import pack_measurement, qos_profile, time_msg
from arm_interface.wire_bytes import SegmentReader, SegmentStateWriter
from cosserat_sim.errors import SolverError
from cosserat_sim.ros.startup import (
    RECORDER_ACK_SUFFIX,
    WaitList,
    command_publishers,
    missing_subscribers,
    vanished,
)
from cosserat_sim.ros.command_intake import CommandIntake
from cosserat_sim.ros.record_coverage import RECORDER_HELD_SUFFIX, Coverage
from cosserat_sim.ros.sim_parameters import SimulatorParameters
from cosserat_sim.ros.sim_reporting import REJECTION_KINDS, SimulatorReporting
from cosserat_sim.simulator import RodSimulator

MODES = ("lockstep", "realtime")

EXIT_OK, EXIT_RUN_FAILED, EXIT_STARTUP_FAILED = 0, 1, 2
#: s after every subscriber matched that the recorder's acknowledgement publisher is waited for
ACK_DISCOVERY_S = 2.0
#: s after that the recorder's READY (every command publisher matched) is waited for
RECORDER_READY_S = 5.0
#: s without an acknowledgement (the recorder repeats its newest every 0.25 s) before the
#: recorder is taken for gone and the run stops (a stall of a second or two comes back)
RECORDER_LAPSE_S = 5.0


class SimulatorNode(SimulatorReporting, CommandIntake, SimulatorParameters, Node):
    """See the module docstring. ``done`` resolves to the process exit status."""

    def __init__(self) -> None:
        super().__init__("simulator")
        self.params = declare_arm_parameters(self)
        ns = self.params.namespace
        self.mode = declare_typed(self, "mode", "lockstep", "lockstep or realtime")
        timing = declare_typed(self, "timing", "sampled")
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
        self.frame_id = declare_typed(self, "frame_id", "world")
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
            self.declare_parameter("wait_for_subscribers", ["controllers", "recorder"]).value,
            self.n_segments)
        run_key = os.environ.get(command_auth.RUN_KEY_ENV, "")
        try:
            self.keys = ({k: command_auth.segment_key(run_key, k) for k in self.segments}
                         if run_key else None)
            #: signs <ns>/description and /diagnostics (the recorder keeps only the run's own)
            self.document_key = command_auth.document_key(run_key) if run_key else None
        except ValueError:
            raise ParameterError(command_auth.RUN_KEY_ENV, "expected a hex key") from None

        self._declare_fault_parameters()
        self._declare_realism_parameters()

        # ---- the plant: at rest, zero actuation, passive static equilibrium under gravity ----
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

        # ---- wire ------------------------------------------------------------------------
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
        # the recorder's acknowledgements (lockstep back-pressure, DESIGN.md section 6)
        self.recorder = "recorder" if "recorder" in self.wait.observers else None
        self.record_ack_ns = -1
        self.record_lag_max = 0
        self.last_ack_wall: float | None = None  # perf_counter of the newest acknowledgement
        self.recorder_ready = False  # an acknowledgement came (READY before step 0: -1)
        self.ready_warned = False
        self.ack_sub = None
        if self.recorder is not None:
            self.ack_sub = self.create_subscription(
                Int64, wire.normalize_namespace(ns) + RECORDER_ACK_SUFFIX,
                intake.guarded(self._on_record_ack, self._on_ack_error), leased_qos())
        # and what it holds of /clock and the commands (cosserat_sim.ros.record_coverage)
        self.coverage: Coverage | None = Coverage(self.n_segments)
        self.held_sub = None
        if self.recorder is not None:
            self.held_sub = self.create_subscription(
                Int64MultiArray, wire.normalize_namespace(ns) + RECORDER_HELD_SUFFIX,
                intake.guarded(self._on_record_held, self._on_ack_error), leased_qos())
        self.heartbeat = advertise_driver(self, ns)  # the other nodes watch it (DriverWatch)
        self.state_msgs = {k: JointState() for k in self.segments}  # sensor-model states
        # the hot path: states and commands as bytes (arm_interface.wire_bytes)
        self.state_writers = {k: SegmentStateWriter(self.node_tuples[k], self.keys is not None)
                              for k in self.segments}
        self.command_readers = {k: SegmentReader(self.node_tuples[k], "command")
                                for k in self.segments}
        self.clock_msg = Clock()
        self._init_visualization()

        # ---- run bookkeeping -------------------------------------------------------------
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
        self.ignored_acks = 0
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
        self.finishing = False  #: the last sample is out; waiting for the recorder to hold it
        self.to_publish = False  #: stepped to step_index; its sample waits for the recorder
        self.blocked_since: float | None = None  #: waiting for the recorder since (wall, s)
        self.record_stalls = 0  #: times lockstep paused for the recorder
        self.seen_nodes: set[str] = set()  #: required nodes seen on the graph during start-up
        self.matched_command_gids: dict[int, set[bytes]] = {}
        self.foreign = {k: 0 for k in self.segments}  #: foreign publishers seen on command k
        self.next_graph_check = 0.0
        self.all_failed_said = False
        self.stop_reason = ""

        self._publish_description()
        self.startup_timer = self.create_timer(0.05, self._check_startup)
        self.watchdog = self.create_timer(min(0.05, self.command_timeout_s / 5.0), self._watchdog)
        self.tick_timer = None
        self.get_logger().info(
            f"plant {arm.name} ({arm.actuation_model}), N = {arm.n_nodes}, "
            f"dt = {arm.dt} s, {self.n_steps} steps, {self.mode}; waiting for "
            f"{self.wait.describe()}")

    # ---- start-up: wait until every expected subscriber is matched ------------------------
    def missing_subscribers(self) -> list[str]:
        """What is not matched yet (empty: ready for step 0)."""
        missing = missing_subscribers(self, self.wait, self.segments, self.params.namespace,
                                      self.state_pubs, self.command_subs, self.clock_pub,
                                      self.diagnostics_pub)
        return missing

    def _check_startup(self) -> None:
        if self.started or self.done.done():
            return
        now = wallclock.perf_counter()
        topic = wire.state_topic(self.segments[0], self.params.namespace)
        publishers = self.get_publishers_info_by_topic(topic)
        if len(publishers) > 1:  # this node's own publisher is one of them
            names = ", ".join(sorted({f"{p.node_namespace.rstrip('/')}/{p.node_name}"
                                      for p in publishers}))
            self._fail(f"{len(publishers) - 1} other publisher(s) of states on {topic} (among "
                       f"{names}): another run on this ROS_DOMAIN_ID and namespace? Two would "
                       f"steer each other: use another --domain-id or --namespace",
                       code=EXIT_STARTUP_FAILED)
            return
        gone = vanished(self, self.wait, self.seen_nodes)
        if gone:
            message = (f"required node(s) {', '.join(gone)} exited during start-up: stopping "
                       f"before step 0")
            self._fail(message, code=EXIT_STARTUP_FAILED)
            return
        missing = self.missing_subscribers()
        if missing:
            self.matched_since = None
            if now - self.created_wall > self.startup_timeout_s:
                message = (f"subscribers not matched after {self.startup_timeout_s:.0f} s: "
                           + "; ".join(missing))
                self._fail(message, code=EXIT_STARTUP_FAILED)
            return
        if self.matched_since is None:
            self.matched_since = now
            return
        if now - self.matched_since < self.settle_s:
            return
        if (self.ack_sub is not None and self.ack_sub.get_publisher_count() < 1
                and now - self.matched_since < ACK_DISCOVERY_S):
            return  # the recorder is matched; its acknowledgement publisher may be on its way
        if (self.ack_sub is not None and self.ack_sub.get_publisher_count() >= 1
                and (not self.recorder_ready or self.backbone_pub.get_subscription_count() < 1
                     or not self.coverage.heard)):
            # the recorder says READY once every command publisher is matched (else a short
            # run's first commands could go unrecorded); its backbone subscription too
            if now - self.matched_since < RECORDER_READY_S:
                return
            if not self.ready_warned:
                self.ready_warned = True
                self.get_logger().warning(
                    f"the recorder has not said READY (every command publisher matched, the "
                    f"run's documents in the bag) and matched the backbone within "
                    f"{RECORDER_READY_S:g} s: starting; early messages may be missing from the "
                    f"bag")
        self.startup_timer.cancel()
        self._start()

    def _start(self) -> None:
        self.started = True
        if self.ack_sub is not None and self.ack_sub.get_publisher_count() < 1:
            # a recorder that does not acknowledge (another tool's): no back-pressure
            self.get_logger().warning(
                "the recorder publishes no acknowledgements: lockstep cannot wait for it, so "
                "samples can be lost if it stalls")
            self.destroy_subscription(self.ack_sub)
            self.ack_sub = None
            self.recorder = None
        if self.held_sub is not None and (self.recorder is None or (
                not self.coverage.heard and self.held_sub.get_publisher_count() < 1)):
            if self.recorder is not None:
                self.get_logger().warning(
                    f"the recorder does not say what it holds on {self.held_sub.topic_name}: "
                    f"lockstep waits for its states only, so a command it lags on can be lost")
            self.destroy_subscription(self.held_sub)
            self.held_sub = None
            self.coverage = None
        if self.wait.any_controller or self.wait.controllers:
            # segment k's controller, as matched now: later publishers on command k are foreign
            self.matched_command_gids = {
                k: command_publishers(self, self.wait, k, self.params.namespace)
                for k in self.segments}
        self.wall_start = self.last_tick = wallclock.perf_counter()
        self.next_progress = self.wall_start + self.progress_period_s
        self.next_diagnostics = self.wall_start + self.diagnostics_period_s
        print(f"started {self.n_steps} steps ({self.mode}): all subscribers matched", flush=True)
        self.get_logger().info("all subscribers matched: step 0")
        self._publish_diagnostics(*self._status())
        self.to_publish = True
        self._pump()
        if self.mode == "realtime":
            from rclpy.clock import Clock as RosClock, ClockType

            self.tick_timer = self.create_timer(self.dt, self._tick,
                                                clock=RosClock(clock_type=ClockType.STEADY_TIME))

    # ---- per step ---------------------------------------------------------------------------
    def _recorder_holds(self, step: int) -> bool:
        """Whether the recorder acknowledged the sample of ``step`` (always, without one): its
        states, and its /clock and every command taken up to it when the recorder says what it
        holds of those (cosserat_sim.ros.record_coverage)."""
        if self.recorder is None or self.record_window <= 0 or step < 0:
            return True
        t_ns = wire.seconds_to_nanoseconds(step * self.dt)
        return self.record_ack_ns >= t_ns and (self.coverage is None or self.coverage.holds(t_ns))

    def _pump(self) -> None:
        """Publish the pending sample as soon as the recorder allows (lockstep: sample i once
        i - record_window is acknowledged; the end once the last one is); while no segment is
        waited for (all failed), step on at once. A loop, not a recursion."""
        while self.to_publish and not self.done.done():
            lockstep = self.mode == "lockstep"
            if lockstep and not self._recorder_holds(self.step_index - self.record_window):
                self._blocked()
                return
            self.blocked_since = None
            self.to_publish = False
            self._publish_sample()
            if self.step_index >= self.n_steps:
                self.finishing = True
                self._finish_when_recorded()
                return
            if lockstep and not self.pending:
                if not self.all_failed_said:
                    self.all_failed_said = True
                    message = (f"all segments failed {sorted(self.failed)}: stepping on at full "
                               f"speed with zero actuation")
                    self.get_logger().error(message)
                    self._publish_diagnostics(DiagnosticStatus.WARN, message)
                self._advance()

    def _blocked(self) -> None:
        now = wallclock.perf_counter()
        if self.blocked_since is None:
            self.blocked_since = now
            self.record_stalls += 1

    def _finish_when_recorded(self) -> None:
        if self.done.done():
            return
        if self.mode == "lockstep" and not self._recorder_holds(self.step_index):
            self._blocked()
            return
        self.blocked_since = None
        self._finish_run(wallclock.perf_counter())

    def _on_ack_error(self, exc: BaseException) -> None:
        self.ignored_acks += 1
        self.get_logger().warning(f"ignored an unreadable acknowledgement ({type(exc).__name__}: "
                                  f"{exc})", throttle_duration_sec=1.0)

    def _on_record_ack(self, msg: Int64) -> None:
        if msg.data > self.t_ns or msg.data < -1:  # -1: the recorder's READY
            # no recorder acknowledges a sample not yet published: not the recorder's
            self.ignored_acks += 1
            self.get_logger().warning(
                f"ignored an acknowledgement of t = {msg.data / 1e9:.9f} s, beyond the newest "
                f"sample published (t = {self.t_ns / 1e9:.9f} s)", throttle_duration_sec=1.0)
            return
        self.last_ack_wall = wallclock.perf_counter()
        self.recorder_ready = True
        if msg.data <= self.record_ack_ns:
            return
        self.record_ack_ns = int(msg.data)
        if self.done.done() or not self.started:
            return
        if self.finishing:
            self._finish_when_recorded()
        elif self.to_publish:
            self._pump()

    def _on_record_held(self, msg: Int64MultiArray) -> None:
        if self.coverage is None:
            return
        advanced = self.coverage.update(msg.data, self.t_ns)
        if advanced is None:  # not a recorder's: the wrong length, or a stamp not yet published
            self.ignored_acks += 1
            return
        if not advanced or self.done.done() or not self.started:
            return
        if self.finishing:
            self._finish_when_recorded()
        elif self.to_publish:
            self._pump()

    def _publish_sample(self) -> None:
        """Publish /clock, every segment's state and the backbone at t_i = step_index * dt."""
        t = self.step_index * self.dt
        self.prev_t_ns = self.t_ns if self.step_index > 0 else -1
        self.t_ns = wire.seconds_to_nanoseconds(t)
        time_msg(t, self.clock_msg.clock)
        self.clock_pub.publish(self.clock_msg)
        self.heartbeat.beat()
        strain, rate = self.sim.strains, self.sim.strain_rates
        for k in self.segments:
            self.answered[k] = False
        self.pending = set(self.segments) - self.failed
        # the answers to the last sample are never waited for (nor warned about)
        self.waiting = self.mode == "lockstep" and self.step_index < self.n_steps
        self.publish_wall = wallclock.perf_counter()
        measured = None if self.sensors is None else self.sensors.measure(t, strain, rate)
        for k in self.segments:
            rows = self.row_slices[k]
            if measured is None:
                self.state_pubs[k].publish(self.state_writers[k].encode(
                    self.t_ns, strain[rows], rate[rows],
                    None if self.keys is None else self.keys[k]))
                continue
            if measured[k - 1] is None and self.mode == "realtime":
                self.sensor_dropped[k] += 1
                continue  # a dropped sample: nothing arrives
            # (a dropped sample in lockstep: a gap, the stamp and no channels, still answered)
            m = measured[k - 1]
            msg = pack_measurement(self.state_msgs[k], t, () if m is None else m.spans,
                                   None if m is None else m.strain,
                                   None if m is None else m.rate)
            if self.keys is not None:
                msg.header.frame_id = command_auth.tag(
                    self.keys[k], self.t_ns, msg.name,
                    bytes(msg.position) + bytes(msg.velocity))
            self.state_pubs[k].publish(msg)
        self._publish_backbone(t)
        if self.visualization_every > 0 and (self.step_index % self.visualization_every == 0
                                             or self.step_index >= self.n_steps):
            self._publish_markers(t)
        if self.recorder is not None and self.record_ack_ns >= 0:
            lag = self.step_index - int(round(self.record_ack_ns / 1e9 / self.dt))
            self.record_lag_max = max(self.record_lag_max, lag)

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

    def _check_graph(self) -> None:
        """Every 0.5 s of the run: the recorder still there (else stop: nothing would be
        recorded), and foreign publishers on the command topics (reported)."""
        if self.recorder is not None and (
                (self.last_ack_wall is not None and wallclock.perf_counter()
                 - self.last_ack_wall > RECORDER_LAPSE_S)
                or self.ack_sub.get_publisher_count() < 1
                or any(p.get_subscription_count() < 1 for p in self.state_pubs.values())):
            self._fail("the recorder (a required node) is gone: stopping, the run would go "
                       "unrecorded", self.step_index, self.step_index * self.dt)
            return
        for k, gids in self.matched_command_gids.items():
            if not gids:
                continue
            pubs = self.get_publishers_info_by_topic(
                wire.command_topic(k, self.params.namespace))
            foreign = [e for e in pubs if bytes(e.endpoint_gid) not in gids]
            if len(foreign) > self.foreign[k]:
                names = ", ".join(f"{e.node_namespace.rstrip('/')}/{e.node_name}" for e in foreign)
                self.get_logger().warning(
                    f"segment {k}: {len(foreign)} publisher(s) on its command topic besides "
                    f"its matched controller: {names}" +
                    (" (their commands fail authentication)" if self.keys is not None else
                     " (no run key: commands cannot be told apart; see docs/threat_model.md)"))
            self.foreign[k] = max(self.foreign[k], len(foreign))

    def _tick(self) -> None:
        if self.done.done():
            return
        now = wallclock.perf_counter()
        late = now - self.last_tick > 1.5 * self.dt
        self.last_tick = now
        for k in self.segments:
            item = self.latest.get(k)
            if item is not None and 0 <= self.t_ns - item[0] <= self.staleness_ns:
                self.offset[self.row_slices[k]] = item[1]
                self.answered[k] = True
        self._advance()
        self._pump()
        # at most one miss per tick (late, or a step slower than dt), so misses/ticks is a rate
        if late or wallclock.perf_counter() - now > self.dt:
            self.deadline_misses += 1

    def _advance(self) -> None:
        """Step t_i -> t_{i+1} with the commands gathered for t_i; the sample of t_{i+1} is then
        published by ``_pump`` (at once, or when the recorder has caught up)."""
        self.waiting = False
        heard = []
        for k in self.segments:
            if self.answered[k]:
                heard.append(k)
            else:
                self.offset[self.row_slices[k]] = 0.0
                self.zeroed_steps[k] += 1
        self.heard_last_step = heard
        if self.coverage is not None and self.mode == "lockstep":
            self.coverage.took(self.t_ns, heard)
        t_next = (self.step_index + 1) * self.dt
        try:
            if (self.test_tip_force is not None and not self.test_tip_force_applied
                    and t_next >= self.test_tip_force_from_s - 1e-9):
                self.sim.set_tip_load(self.test_tip_force, np.zeros(3))
                self.test_tip_force_applied = True
                self.get_logger().warning(f"test_tip_force {self.test_tip_force.tolist()} N "
                                          f"applied from t = {t_next:.6g} s")
            self.sim.set_actuation(self.offset if self.actuators is None else
                                   self.actuators.step(self.offset))
            report = self.sim.step()
        except SolverError as exc:
            self._fail(f"solver error at step {self.step_index + 1} (t = {t_next:.6g} s): {exc}",
                       self.step_index + 1, t_next)
            return
        except Exception as exc:  # noqa: BLE001 - any failure stops the run loudly
            self._fail(f"{type(exc).__name__} at step {self.step_index + 1} "
                       f"(t = {t_next:.6g} s): {exc}", self.step_index + 1, t_next)
            return
        self.step_index += 1
        self.last_report = report
        self.iterations_total += report.iterations
        self.iterations_max = max(self.iterations_max, report.iterations)
        self.retries_total += report.retries
        self.residual_max = max(self.residual_max, report.residual)
        self.to_publish = True
        now = wallclock.perf_counter()
        if now >= self.next_progress:
            self._progress(now)
        if now >= self.next_diagnostics and self.step_index < self.n_steps:
            self.next_diagnostics = now + self.diagnostics_period_s
            self._publish_diagnostics(*self._status())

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


def main(argv: list[str] | None = None) -> int:
    from rclpy.signals import SignalHandlerOptions

    from arm_interface.ros_params import StopSignal, close_node, die_with_parent, freeze_heap
    from arm_interface.ros_time import harden_time_source

    die_with_parent()
    harden_time_source()  # before any node: a /clock must not end this one
    rclpy.init(args=sys.argv if argv is None else argv,
               signal_handler_options=SignalHandlerOptions.NO)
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
