"""The bag recorder node: records every topic of the arm's namespace, /clock, /diagnostics and
the /parameter_events of the arm's nodes (a live retune is part of the run).

``python -m cosserat_sim.ros.recorder_node --ros-args -p output:=DIR [-p namespace:=/arm]
[-p arm.n_segments:=8]``

Subscribes with ``raw=True`` (CDR bytes straight into the bag, nothing deserialized). The wire
topics of ``arm.n_segments`` segments are subscribed at start-up with the contract's QoS, so a
simulator that waits for its subscribers before step 0 loses nothing; any other topic under the
namespace is discovered by polling the graph every ``discovery_period`` and subscribed with QoS
matching its publishers (transient-local when all of them offer it). SIGINT/SIGTERM finish the
MCAP file and metadata.yaml. Log time = receive time (system clock, ns since the epoch); publish
time = the DDS source timestamp with ``-p executor:=single``; the receive time with the
default ``events`` (rclpy's EventsExecutor cannot pass message info).

Completeness (DESIGN.md section 6): before step 0 the recorder publishes READY (-1) on its
acknowledgement topic, every 0.25 s, once each segment's command subscription has matched a
publisher (a run of 30 steps lasts a quarter of a second: a subscription still matching then
misses the commands) and it has written the run's ``documents`` (default ``['scenario',
'description']``: ``<ns>/scenario`` and ``<ns>/description``, subscribed at start-up;
``documents:=['']`` for none): a short run could otherwise end before a latched document
reached the bag. After each state sample written, the recorder publishes on
``<ns>/recorder/ack`` (std_msgs/Int64, reliable) the stamp (ns) of the newest sample it holds
from *every* segment, and on ``<ns>/recorder/held`` the newest /clock and command of each
segment it has written (cosserat_sim.ros.record_coverage; also at once when one of those comes
after the states it belongs with); a lockstep simulator does not run more than its
``record_window`` ahead of either, so a stalled recorder pauses the run instead of losing
samples. It counts gaps in each state topic's stamps (losses, possible in real-time mode only;
cosserat_sim.ros.record_sequence) and reports them on /diagnostics (``soft_arm/recorder``:
``lost_samples``, ``state_samples``) once a second and at the end, and on stderr at the end.

Only the run's own: given the run key (environment SOFT_ARM_RUN_KEY, as `soft-arm launch` does),
a state or command whose HMAC tag is not its segment's is neither written nor acknowledged, only
counted (``unauthentic_messages``): another run's tail on the same domain would stall a run's
acknowledgements (its stamps are newer), and a rogue's commands are not the run's. A genuine
state or command whose stamp is not newer than the newest recorded on its topic is a replay:
counted (``replayed_messages``), not written (arm_interface.intake.Freshness;
cosserat_sim.ros.record_filter decides what is the run's own). Every callback
survives any bytes (arm_interface.intake.guarded; ``malformed_messages``).
The same holds for what decides how the bag is scored: ``<ns>/scenario`` (the reference node),
``<ns>/description`` and ``/diagnostics`` (the simulator) are recorded only when signed with
the run's document key (or, for a segment controller's own rejection counts, its segment key)
(arm_interface.command_auth.document_key; the recorder signs its own
status the same way): before, a second run refused on the same domain left its scenario and
its simulator's refusal in the first run's bag, which was then scored as the wrong scenario
with the other run's error. ``<ns>/goal_status`` (the reference node's goal verdicts, which the
report scores) is a document too; the goals themselves (``<ns>/goal``, ``<ns>/goal_path``)
come from any user and are recorded as they arrive, all three subscribed at start-up.

Exit: 0 on SIGINT/SIGTERM or when the driver has been gone from the graph for 1 s (a killed
launcher leaves no recorder behind); 1 when the bag cannot be written (a full disk: one line);
2 for a bad parameter or an output directory that exists.
"""
from __future__ import annotations

from arm_interface.early_stop import stop_quietly_while_starting

# a stop while the imports below run: one line, no traceback
stop_quietly_while_starting("cosserat_sim.ros.recorder_node", "recorder")

import os
import struct
import sys
import time

import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64, Int64MultiArray

from arm_interface import command_auth, intake, wire
from arm_interface.bag_writer import BagError, BagWriter, message_class, offered_qos
from arm_interface.config import ParameterError
from arm_interface.ros_lifecycle import StopSignal, close_node, freeze_heap
from arm_interface.ros_liveness import DRIVER_ALIVE_SUFFIX, DriverWatch, leased_qos
from arm_interface.ros_params import (
    EXIT_CONFIG,
    declare_typed,
    exit_on_config_error,
    resolve_namespace,
)
from arm_interface.ros_wire import qos_profile, sign_diagnostics
from arm_interface.wire_bytes import TagCheck
from cosserat_sim.ros.record_coverage import RECORDER_HELD_SUFFIX, HeldStamps
from cosserat_sim.ros.record_filter import RunFilter
from cosserat_sim.ros.record_sequence import StateSequence
from cosserat_sim.ros.recorder_spin import spin_until_signal
from cosserat_sim.ros.startup import RECORDER_ACK_SUFFIX

#: The acknowledgement a recorder sends before the first sample: every command publisher is
#: matched, so the run may start (cosserat_sim.ros.simulator_node waits for it before step 0).
READY = -1

#: Subscriber history depth: large, so a burst is not overwritten before the callback runs.
RECORD_DEPTH = 1000
#: rclpy's parameter change events (rcl_interfaces/ParameterEvent), recorded for this arm's nodes
PARAMETER_EVENTS_TOPIC = "/parameter_events"

#: The run's documents under the namespace (std_msgs/String JSON, latched): the reference
#: node's scenario (what the report rebuilds the reference and the settling time from) and the
#: driver's description (n_steps, dt: what completeness is checked against).
DOCUMENTS = ("scenario", "description")
LATCHED = wire.QosSpec("reliable", "transient_local", "keep_last", 1)


class RecorderNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        self.output = declare_typed(self, "output", "", "a bag directory to create")
        self.namespace = resolve_namespace(self, declare_typed(
            self, "namespace", "", "the wire namespace (\"\": the node's own, /arm at the root)"))
        n_segments = declare_typed(self, "arm.n_segments", 8, "an integer >= 1")
        period = declare_typed(self, "discovery_period", 0.2, "a number > 0 (s)")
        if not self.output:
            raise ParameterError("output", "missing: expected the bag directory to create")
        if n_segments < 1:
            raise ParameterError("arm.n_segments", f"expected an integer >= 1, got {n_segments}")
        if not period > 0.0:
            raise ParameterError("discovery_period", f"expected a number > 0 (s), got {period}")
        documents = [str(d).strip() for d in self.declare_parameter(
            "documents", list(DOCUMENTS), ParameterDescriptor(
                read_only=True, description="the run's documents to record (scenario, "
                "description; [''] for none)")).value if str(d).strip()]
        if any(d not in DOCUMENTS for d in documents):
            raise ParameterError("documents", f"expected names among {list(DOCUMENTS)} (or "
                                              f"[''] for none), got {documents}")
        self.executor_kind = str(self.declare_parameter("executor", "events").value)
        if self.executor_kind not in ("events", "single"):
            raise BagError(f"parameter 'executor' must be 'events' or 'single', got "
                           f"{self.executor_kind!r}")
        # with the run's key (soft-arm launch gives it): only the run's own states and
        # commands are recorded and acknowledged; a stranger's (another run's tail on the same
        # domain, a rogue) are counted, not written (arm_interface.command_auth)
        run_key = os.environ.get(command_auth.RUN_KEY_ENV, "")
        try:
            tags = (TagCheck({k: command_auth.segment_key(run_key, k)
                              for k in range(1, n_segments + 1)}) if run_key else None)
            document_key = command_auth.document_key(run_key) if run_key else None
        except ValueError:
            raise ParameterError(command_auth.RUN_KEY_ENV, "expected a hex key") from None
        self.run_filter = RunFilter(tags, document_key, self.namespace)
        self.malformed = 0
        self.bag = BagWriter(self.output)
        self._subscriptions_by_topic: dict[str, object] = {}
        self._skipped: set[str] = set()
        self.n_segments = n_segments
        self.sequence = StateSequence(n_segments)  #: the state samples held, lost, out of order
        self.acked_ns = -1
        #: the newest /clock stamp recorded (ns): the stamp of the recorder's own status, so it
        #: runs without use_sim_time (whose /clock subscription would wake it once more a step)
        self.sim_time_ns = 0
        self.write_error: str | None = None
        self.ack_pub = self.create_publisher(Int64, self.namespace + RECORDER_ACK_SUFFIX,
                                             leased_qos())  # its death shows within 1 s
        self.ack_msg = Int64()
        self.held = HeldStamps(wire.CLOCK_TOPIC, {k: wire.command_topic(k, self.namespace)
                                                  for k in range(1, n_segments + 1)})
        self.held_pub, self.held_msg = self.create_publisher(
            Int64MultiArray, self.namespace + RECORDER_HELD_SUFFIX, leased_qos()), Int64MultiArray()
        #: the documents READY waits for -> whether one is written (signed, with a run key)
        self.documents_held = {f"{self.namespace}/{d}": False for d in documents}
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                     qos_profile("diagnostics"))
        self.driver = DriverWatch(self, wire.state_topic(1, self.namespace), self.namespace)
        self.next_diagnostics = time.monotonic() + 1.0
        for topic, type_str in wire.segment_topics(n_segments, self.namespace).items():
            kind = wire.topic_kind(topic, self.namespace)
            self._subscribe(topic, type_str, wire.qos_spec(kind))
        # the documents that decide how the bag is scored, subscribed now rather than found by
        # graph discovery: a short run can end, and its reference node exit, before the
        # discovery poll sees the topic, and the scenario (latched) is then never recorded
        for d in DOCUMENTS:
            self._subscribe(f"{self.namespace}/{d}", "std_msgs/msg/String", LATCHED)
        # goals and their statuses, for the same reason: a goal sent by `ros2 topic pub --once`
        # comes and goes between two discovery polls
        for kind, type_str in (("goal", wire.GOAL_TYPE), ("goal_path", wire.GOAL_PATH_TYPE),
                               ("goal_status", wire.GOAL_STATUS_TYPE)):
            self._subscribe(self.namespace + getattr(wire, f"{kind.upper()}_SUFFIX"), type_str,
                            wire.qos_spec(kind))
        self.discovery_period = period
        self._discover()
        # acknowledgements are monotonic, so repeating the newest is harmless; it recovers one
        # published before the driver's subscription matched (which would stall the lockstep),
        # says READY before step 0, and tells a waiting driver the recorder is alive. On the
        # steady clock: with use_sim_time a node's timers run on /clock, which stands still
        # before step 0 and while the driver waits
        self.create_timer(0.25, self._repeat_ack, clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.executor_kind == "single":
            self.create_timer(period, self._discover)
            self.create_timer(0.1, self.bag.maybe_flush)
        self.get_logger().info(
            f"recording {len(self._subscriptions_by_topic)} topics under '{self.namespace or '/'}'"
            f" to {self.bag.path}"
        )

    # -- subscriptions --------------------------------------------------------------------------
    def _in_scope(self, topic: str) -> bool:
        if topic in (wire.CLOCK_TOPIC, wire.DIAGNOSTICS_TOPIC, PARAMETER_EVENTS_TOPIC):
            return True
        if topic in (self.namespace + RECORDER_ACK_SUFFIX, self.namespace + RECORDER_HELD_SUFFIX,
                     self.namespace + DRIVER_ALIVE_SUFFIX):
            return False  # its own acknowledgements; the driver's liveliness (no messages)
        if not self.namespace:
            return topic not in ("/rosout", "/parameter_events")
        return topic.startswith(self.namespace + "/")

    def _subscribe(self, topic: str, type_str: str, spec: wire.QosSpec) -> None:
        cls = message_class(type_str)
        qos = QoSProfile(
            reliability=(ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local"
                        else DurabilityPolicy.VOLATILE),
            history=HistoryPolicy.KEEP_LAST,
            depth=RECORD_DEPTH,
        )
        self.bag.add_topic(topic, type_str,
                           offered_qos(spec.reliability, spec.durability, spec.history, spec.depth))
        parsed = wire.parse_segment_topic(topic)
        segment = parsed[1] if parsed is not None and parsed[2] == "state" and \
            parsed[1] in self.sequence.latest_ns else 0
        write = self._write
        run = self.run_filter
        if run.tags is not None and parsed is not None and parsed[2] in ("state", "command"):
            write = run.authentic_writer(parsed[1], parsed[2], write)
        elif run.document_key is not None and topic in run.documents():
            write = run.document_writer(topic, cls, write)
        elif topic == wire.CLOCK_TOPIC:
            write = self._clock_writer(write)
        elif topic == PARAMETER_EVENTS_TOPIC:
            write = self._parameter_events_writer(write, cls)

        if self.executor_kind == "single":
            def on_message(data: bytes, info: dict, _topic: str = topic, _k: int = segment) -> None:
                now = time.time_ns()
                write(_topic, data, now,
                      info.get("source_timestamp", now) if isinstance(info, dict) else now, _k)
        else:
            # the EventsExecutor cannot pass message info (a two-argument callback raises
            # SystemError on this install): publish time = receive time
            def on_message(data: bytes, _topic: str = topic, _k: int = segment) -> None:
                now = time.time_ns()
                write(_topic, data, now, now, _k)

        self._subscriptions_by_topic[topic] = self.create_subscription(
            cls, topic, intake.guarded(on_message, self._on_callback_error), qos, raw=True)

    def _on_callback_error(self, exc: BaseException) -> None:
        self.malformed += 1
        self.get_logger().warning(f"a message that could not be read ({type(exc).__name__}: "
                                  f"{exc}; {self.malformed} so far)", throttle_duration_sec=1.0)

    def _parameter_events_writer(self, write, cls):
        """``write`` for /parameter_events that keeps the events of this arm's nodes (a live
        retune of a controller's gains is part of the run; other arms' are not)."""
        from rclpy.serialization import deserialize_message

        prefix = self.namespace + "/"

        def events_write(topic: str, data: bytes, log_ns: int, publish_ns: int, k: int) -> None:
            try:
                node = deserialize_message(data, cls).node
            except Exception:  # noqa: BLE001 - bytes that are no event: not this arm's
                self.malformed += 1
                return
            if not self.namespace or node.startswith(prefix):
                write(topic, data, log_ns, publish_ns, k)
        return events_write

    def _clock_writer(self, write):
        """``write`` for /clock that also keeps its newest stamp (sim_time_ns)."""
        def clock_write(topic: str, data: bytes, log_ns: int, publish_ns: int, k: int) -> None:
            if len(data) >= 12:
                sec, nanosec = struct.unpack_from("<iI", data, 4)  # rosgraph_msgs/Clock CDR
                self.sim_time_ns = max(self.sim_time_ns, sec * 1_000_000_000 + nanosec)
            write(topic, data, log_ns, publish_ns, k)
        return clock_write

    def _write(self, topic: str, data: bytes, log_ns: int, publish_ns: int, k: int) -> None:
        if self.write_error is not None:
            return
        try:
            self.bag.write(topic, data, log_ns, publish_ns)
        except (OSError, BagError) as exc:  # a full disk: stop, say so once
            self.write_error = f"cannot write the bag {self.bag.path}: {exc}"
            return
        if k:
            self._state_written(k, data)
        elif self.held.written(topic, data, self.acked_ns):
            self._publish_held()
        elif topic in self.documents_held:
            self.documents_held[topic] = True

    def _state_written(self, k: int, data: bytes) -> None:
        """Count segment k's sample (gaps are losses) and acknowledge what every segment has."""
        # CDR: 4-byte encapsulation header, then header.stamp (int32 sec, uint32 nanosec)
        sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
        stamp = sec * 1_000_000_000 + nanosec
        if not self.sequence.take(k, stamp):
            return
        self.driver.arm()
        ack = self.sequence.held_from_every_segment()
        if ack > self.acked_ns:
            self.acked_ns = ack
            self.ack_msg.data = ack
            self.ack_pub.publish(self.ack_msg)
            self._publish_held()

    def _publish_held(self) -> None:
        """What is written of /clock and every command topic (cosserat_sim.ros.record_coverage)."""
        self.held_msg.data = self.held.message_data(self.acked_ns)
        self.held_pub.publish(self.held_msg)

    def _repeat_ack(self) -> None:
        if self.acked_ns >= 0:
            self.ack_pub.publish(self.ack_msg)
            self._publish_held()
        elif self._commands_matched() and all(self.documents_held.values()):
            # nothing held yet, but nothing would be lost, and the run's documents are in
            self.ack_pub.publish(Int64(data=READY))
            self._publish_held()

    def _commands_matched(self) -> bool:
        """Whether every segment's command subscription has matched a publisher (a controller's):
        before that, a command published at step 0 could be lost, so the recorder does not say
        READY (the simulator waits for it before step 0)."""
        for k in range(1, self.n_segments + 1):
            sub = self._subscriptions_by_topic.get(wire.command_topic(k, self.namespace))
            if sub is None or sub.get_publisher_count() < 1:
                return False
        return True

    def publish_diagnostics(self, final: bool = False) -> None:
        sequence, run = self.sequence, self.run_filter
        lost = sum(sequence.lost.values())
        level = DiagnosticStatus.WARN if lost or self.write_error else DiagnosticStatus.OK
        message = (self.write_error or (f"{lost} state samples lost" if lost else "recording")
                   ) + (" (final)" if final else "")
        values = {"lost_samples": lost, "state_samples": sum(sequence.samples.values()),
                  "messages": self.bag.message_count, "acknowledged_time_s": self.acked_ns / 1e9,
                  "out_of_sequence_samples": sum(sequence.out_of_sequence.values()),
                  "unauthentic_messages": run.unauthentic,
                  "replayed_messages": run.replayed, "malformed_messages": self.malformed,
                  **{f"lost_samples_segment_{k}": v for k, v in sequence.lost.items()}}
        msg = DiagnosticArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = wire.split_nanoseconds(self.sim_time_ns)
        msg.status = [DiagnosticStatus(level=level, name="soft_arm/recorder", message=message,
                                       hardware_id="recorder",
                                       values=[KeyValue(key=k, value=str(v))
                                               for k, v in values.items()])]
        if run.document_key is not None:
            sign_diagnostics(run.document_key, msg)
        self.diagnostics_pub.publish(msg)

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if (topic in self._subscriptions_by_topic or topic in self._skipped
                    or not self._in_scope(topic)):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # only subscribers so far: decide the QoS once a publisher shows up
            type_str = types[0]
            if len(types) > 1:
                self.get_logger().warning(
                    f"{topic} has several types {types}; recording {type_str}")
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                           for p in publishers)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for p in publishers)
            spec = wire.QosSpec("reliable" if reliable else "best_effort",
                                "transient_local" if latched else "volatile", "keep_last",
                                max(p.qos_profile.depth for p in publishers) or 1)
            try:
                self._subscribe(topic, type_str, spec)
            except BagError as exc:
                self._skipped.add(topic)
                self.get_logger().error(f"not recording {topic}: {exc}")
                continue
            self.get_logger().info(f"recording discovered topic {topic} [{type_str}]")

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        try:
            self.bag.close()
        except (OSError, BagError) as exc:
            self.write_error = self.write_error or f"cannot finish the bag {self.bag.path}: {exc}"
        sequence, run = self.sequence, self.run_filter
        lost = sum(sequence.lost.values())
        print(f"[recorder] closed {self.bag.path}: {self.bag.message_count} messages, "
              f"{sum(sequence.samples.values())} state samples, {lost} lost"
              + (f", {run.unauthentic} not the run's (tags that do not verify): not recorded"
                 if run.unauthentic else "")
              + (f", {run.replayed} replays of the run's own: not recorded"
                 if run.replayed else "")
              + (f", {self.malformed} unreadable" if self.malformed else ""),
              file=sys.stderr, flush=True)

SUMMARY = """\
Records the run's topics under its namespace (states, commands, references, backbone, /clock,
/diagnostics, the run's documents and parameter events) to a rosbag2 MCAP bag (metadata.yaml
and .mcap, as `ros2 bag record` writes them), and closes it when the driver is gone."""


def main(args: list[str] | None = None) -> None:
    from arm_interface.ros_lifecycle import start_node_process

    start_node_process("recorder", args, package="cosserat_sim", summary=SUMMARY,
                       example="--ros-args -r __ns:=/arm -p output:=out/bag")
    stop = StopSignal(hard_exit_s=10.0)
    try:
        node = exit_on_config_error("recorder", RecorderNode)
    except BagError as exc:  # e.g. the output directory exists
        print(f"recorder: error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        sys.exit(EXIT_CONFIG)
    except OSError as exc:  # cannot create the bag (read-only, full disk)
        print(f"recorder: error: cannot create the bag: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        sys.exit(EXIT_CONFIG)
    try:
        freeze_heap()
        spin_until_signal(node, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.block()
        node.close()
        # spin_until_signal's executor has let go of the node
        close_node(node, stop, code=0 if node.write_error is None else 1)
    if node.write_error is not None:
        print(f"recorder: error: {node.write_error}", file=sys.stderr, flush=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
