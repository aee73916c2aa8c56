"""Node ``simulator`` of the DDS floor: the simulator's wire and lockstep handshake, no physics.

``python -m soft_arm.floor.ros.driver_node --ros-args -r __node:=simulator -r __ns:=/arm
-p n_steps:=2000 -p wait_for_subscribers:="['segment_controller_1', ..., 'recorder']"``

What cosserat_sim.ros.simulator_node does in lockstep, minus the rod: the same publishers with
the same QoS (``/clock``, every segment's state, ``<ns>/backbone`` every sample, ``<ns>/markers``
every ``visualization_every`` samples and the last, ``/diagnostics`` once a second,
``<ns>/description`` latched, the driver heartbeat), the same command subscriptions, the
recorder's acknowledgements on ``leased_qos``; states and backbone published as bytes and
commands taken raw, as its hot path does (arm_interface.wire_bytes; soft_arm.floor.ros.messages);
the same start-up rule (cosserat_sim.ros.startup with the same ``wait_for_subscribers`` list,
``settle_s``, and up to ACK_DISCOVERY_S for the acknowledgement publisher); the lockstep of
soft_arm.floor.lockstep, stepped from the command callback of the last segment to answer, on
one executor (``make_executor``: events by default).

Parameters: the arm parameters (arm_interface.ros_params.ARM_PARAMETERS), ``n_steps``,
``record_window`` (2), ``command_timeout_s`` (2.0 s), ``startup_timeout_s`` (60 s),
``record_timeout_s`` (30 s), ``settle_s`` (0.3 s), ``visualization_every`` (10), ``tagged``
(true: frame_ids of an authentication tag's length), ``wait_for_subscribers``.

It measures; it does not degrade: a command timeout or a recorder silent for
``record_timeout_s`` ends the run with exit 1 (the figure would not be the floor's). At the end
it prints ``finished: <n> steps in <s> s (<rate> steps/s)`` as the simulator does, and its
result line (soft_arm.floor.ros.lifecycle). Exit: 0 done or stopped by SIGINT/SIGTERM; 1 the
run failed; 2 start-up failed (not matched in time, a required node exited) or a bad parameter.
"""
from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Int64, String
from visualization_msgs.msg import MarkerArray

from arm_interface import wire
from arm_interface.ros_executor import spin_until
from arm_interface.ros_liveness import advertise_driver, leased_qos
from arm_interface.ros_params import arm_from_parameters, declare_arm_parameters, declare_typed
from arm_interface.ros_wire import qos_profile, time_msg_from_ns
from cosserat_sim.ros.startup import RECORDER_ACK_SUFFIX, WaitList, missing_subscribers, vanished

from ..lockstep import DriverLockstep, cdr_stamp_ns
from . import messages
from .lifecycle import run_node, say_result

EXIT_OK, EXIT_RUN_FAILED, EXIT_STARTUP_FAILED = 0, 1, 2
ACK_DISCOVERY_S = 2.0  #: as cosserat_sim.ros.sim_startup: s to wait for the ack publisher
WATCH_PERIOD_S = 0.05  #: s between checks (start-up, timeouts): the simulator's watchdog period
GRAPH_PERIOD_S = 0.5  #: s between checks that the recorder is still there, as the simulator's


class TwinDriver(Node):
    """See the module docstring. ``done`` resolves to the exit status."""

    def __init__(self) -> None:
        super().__init__("simulator")
        params = declare_arm_parameters(self)
        ns = self.ns = params.namespace
        n_steps = declare_typed(self, "n_steps", 0, "an integer >= 1")
        self.record_window = declare_typed(self, "record_window", 2, "an integer >= 0")
        self.command_timeout_s = declare_typed(self, "command_timeout_s", 2.0, "a number > 0 (s)")
        self.startup_timeout_s = declare_typed(self, "startup_timeout_s", 60.0, "a number > 0 (s)")
        self.record_timeout_s = declare_typed(self, "record_timeout_s", 30.0, "a number > 0 (s)")
        self.settle_s = declare_typed(self, "settle_s", 0.3, "a number >= 0 (s)")
        self.visualization_every = declare_typed(self, "visualization_every", 10, "an integer >= 0")
        tagged = declare_typed(self, "tagged", True)
        arm = arm_from_parameters(params)
        if n_steps < 1:
            from arm_interface.config import ParameterError

            raise ParameterError("n_steps", f"expected an integer >= 1, got {n_steps}")
        self.segments = list(range(1, arm.n_segments + 1))
        self.wait = WaitList.parse(self.declare_parameter(
            "wait_for_subscribers", ["controllers", "recorder"]).value, arm.n_segments)
        recorder = "recorder" in self.wait.observers
        self.lock = DriverLockstep(n_steps, arm.dt, tuple(self.segments), self.record_window,
                                   recorder)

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
        self.command_subs = {k: self.create_subscription(
            JointState, wire.command_topic(k, ns), (lambda data, k=k: self._on_command(k, data)),
            qos_profile("command"), raw=True) for k in self.segments}
        self.ack_sub = self.create_subscription(
            Int64, wire.normalize_namespace(ns) + RECORDER_ACK_SUFFIX, self._on_ack,
            leased_qos()) if recorder else None
        self.heartbeat = advertise_driver(self, ns)

        self.clock_msg = Clock()
        self.state_bytes = {k: messages.state_bytes(arm.segment_nodes(k), tagged)
                            for k in self.segments}
        self.backbone_bytes = messages.backbone_bytes(arm.n_nodes, arm.length)
        self.markers_msg = messages.markers_message(arm.n_nodes, arm.n_segments, arm.length)
        self.description_pub.publish(messages.description_message(arm, n_steps))

        self.done: Future = Future()
        self.started = False
        self.created = time.perf_counter()
        self.matched_since: float | None = None
        self.seen_nodes: set[str] = set()
        self.wall_start = self.publish_wall = 0.0
        self.blocked_since: float | None = None
        self.next_diagnostics = self.next_graph_check = 0.0
        self.wall_s = 0.0
        self.stepped_until: float | None = None  #: time.monotonic() at the last step
        self.error = ""

    # ---- start-up: the simulator's rule ------------------------------------------------------
    def watch(self) -> None:
        """Between executor slices: start-up checks, then the command and recorder timeouts."""
        self.heartbeat.beat()
        if self.done.done():
            return
        now = time.perf_counter()
        if not self.started:
            self._check_startup(now)
        elif self.lock.waiting and now - self.publish_wall > self.command_timeout_s:
            self._fail(f"no command from segments {sorted(self.lock.pending)} for step "
                       f"{self.lock.step} within {self.command_timeout_s} s")
        elif self.blocked_since is not None and now - self.blocked_since > self.record_timeout_s:
            self._fail(f"the recorder acknowledged nothing for {self.record_timeout_s} s")
        elif now >= self.next_graph_check:
            self.next_graph_check = now + GRAPH_PERIOD_S
            if self.ack_sub is not None and self.ack_sub.get_publisher_count() < 1:
                self._fail("the recorder (a required node) is gone")

    def _check_startup(self, now: float) -> None:
        gone = vanished(self, self.wait, self.seen_nodes)
        if gone:
            self._fail(f"required node(s) {', '.join(gone)} exited during start-up",
                       EXIT_STARTUP_FAILED)
            return
        missing = missing_subscribers(self, self.wait, self.segments, self.ns, self.state_pubs,
                                      self.command_subs, self.clock_pub, self.diagnostics_pub)
        if missing:
            self.matched_since = None
            if now - self.created > self.startup_timeout_s:
                self._fail("subscribers not matched: " + "; ".join(missing), EXIT_STARTUP_FAILED)
            return
        if self.matched_since is None:
            self.matched_since = now
        if now - self.matched_since < self.settle_s:
            return
        if self.ack_sub is not None and self.ack_sub.get_publisher_count() < 1:
            if now - self.matched_since < ACK_DISCOVERY_S:
                return
            self._fail("the recorder publishes no acknowledgements", EXIT_STARTUP_FAILED)
            return
        self.started = True
        self.wall_start = now
        print(f"started {self.lock.n_steps} steps (lockstep): all subscribers matched",
              flush=True)
        self._pump()

    # ---- per step ----------------------------------------------------------------------------
    def _on_command(self, k: int, data: bytes) -> None:
        if self.started and self.lock.answer(k, cdr_stamp_ns(data)) and not self.done.done():
            self._pump()

    def _on_ack(self, msg: Int64) -> None:
        self.lock.acknowledge(int(msg.data))
        if self.started and not self.done.done():
            self._pump()

    def _pump(self) -> None:
        """Publish every sample the lockstep allows now; end once the last one is held."""
        while (i := self.lock.next_sample()) is not None:
            self._publish_sample(i)
        now = time.perf_counter()
        self.blocked_since = (self.blocked_since or now) if self.lock.awaiting_recorder else None
        if self.lock.finished():
            self._finish(now)

    def _publish_sample(self, i: int) -> None:
        t_ns = self.lock.stamp_ns(i)
        time_msg_from_ns(t_ns, self.clock_msg.clock)
        self.clock_pub.publish(self.clock_msg)
        self.heartbeat.beat()
        self.publish_wall = time.perf_counter()
        for k in self.segments:
            self.state_pubs[k].publish(self.state_bytes[k].at(t_ns))
        self.backbone_pub.publish(self.backbone_bytes.at(t_ns))
        if self.visualization_every > 0 and (i % self.visualization_every == 0
                                             or i >= self.lock.n_steps):
            for marker in self.markers_msg.markers:
                time_msg_from_ns(t_ns, marker.header.stamp)
            self.markers_pub.publish(self.markers_msg)
        if self.publish_wall >= self.next_diagnostics:
            self.next_diagnostics = self.publish_wall + 1.0
            self._publish_diagnostics(DiagnosticStatus.OK, "running", t_ns)

    def _publish_diagnostics(self, level: bytes, message: str, t_ns: int) -> None:
        values = {"step": self.lock.step, "n_steps": self.lock.n_steps,
                  "recorder_stalls": self.lock.stalls, "twin": "no physics"}
        msg = DiagnosticArray()
        time_msg_from_ns(t_ns, msg.header.stamp)
        msg.status = [DiagnosticStatus(level=level, name="soft_arm/simulator",
                                       hardware_id="soft_arm.floor", message=message,
                                       values=[KeyValue(key=k, value=str(v))
                                               for k, v in values.items()])]
        self.diagnostics_pub.publish(msg)

    def _finish(self, now: float) -> None:
        self.wall_s = now - self.wall_start
        self.stepped_until = time.monotonic()  # the system-wide clock: the bench's too
        n = self.lock.n_steps
        message = f"finished: {n} steps in {self.wall_s:.2f} s ({n / self.wall_s:.1f} steps/s)"
        print(message, flush=True)
        self._publish_diagnostics(DiagnosticStatus.OK, message, self.lock.stamp_ns(n))
        self.done.set_result(EXIT_OK)

    def _fail(self, message: str, code: int = EXIT_RUN_FAILED) -> None:
        self.error = message
        print(f"error: {message}", file=sys.stderr, flush=True)
        if not self.done.done():
            self.done.set_result(code)

    def result(self, code: int) -> dict:
        lock = self.lock
        return {"role": "driver", "code": code, "error": self.error, "n_steps": lock.n_steps,
                "steps": lock.step, "wall_s": self.wall_s, "stepped_until": self.stepped_until,
                "steps_per_s": lock.n_steps / self.wall_s if lock.done else None,
                "recorder": lock.recorder, "record_window": lock.record_window,
                "acks_received": lock.acks, "last_ack_ns": lock.ack_ns,
                "last_stamp_ns": lock.stamp_ns(lock.n_steps), "recorder_stalls": lock.stalls,
                "commands_matched": lock.matched, "commands_unmatched": lock.unmatched,
                "final_answers": lock.final_answers}


def _spin(executor, node: TwinDriver, stop) -> int:
    spin_until(executor, node.done, slice_s=WATCH_PERIOD_S, between=node.watch, stop=stop)
    code = int(node.done.result()) if node.done.done() else EXIT_OK  # stopped by a signal
    spin_until(executor, None, timeout_s=0.5)  # let reliable writers deliver the last samples
    say_result(node.result(code))
    return code


def main() -> int:
    return run_node("floor driver", TwinDriver, _spin)


if __name__ == "__main__":
    sys.exit(main())
