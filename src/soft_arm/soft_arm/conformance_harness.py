"""The roles `soft-arm conformance` plays against a driver (soft_arm.conformance runs it).

Eight segment controllers (zero commands, tagged with the segment keys when the run has a key),
a recorder that records and acknowledges as the real one does (``<ns>/recorder/ack`` and
``<ns>/recorder/held``, READY = -1 once every command publisher matched; it can stall its
acknowledgements for a while), and an observer of /clock, /diagnostics and the driver's
heartbeat on the readers' QoS. All are rclpy nodes of one context, spun on one thread; delayed
answers go out from timer threads.
"""
from __future__ import annotations

import array
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Empty, Int64, Int64MultiArray, String

from arm_interface import command_auth, wire
from arm_interface.ros_wire import (
    WireError,
    pack_command,
    qos_profile,
    stamp_ns,
    time_msg_from_ns,
    unpack_state,
)

from .conformance_checks import BAD_KINDS, BAD_SEGMENTS, DELAY_S, DELAY_STEP, SILENT_SEGMENT
from .conformance_contract import AUTH_SEGMENT, AUTH_STEP, STALL_S, stall_step

#: node names of the roles the suite plays (the real nodes' names; a driver may match on them)
CONTROLLER_NODE = "segment_controller_{k}"
RECORDER_NODE = "recorder"


def rclpy_qos(spec: wire.QosSpec) -> QoSProfile:
    """The rclpy profile of a contract QosSpec, liveliness and lease included."""
    profile = QoSProfile(
        reliability=(ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local"
                    else DurabilityPolicy.VOLATILE),
        history=HistoryPolicy.KEEP_LAST if spec.history == "keep_last" else HistoryPolicy.KEEP_ALL,
        depth=spec.depth)
    if spec.liveliness == "automatic":
        profile.liveliness = LivelinessPolicy.AUTOMATIC
        profile.liveliness_lease_duration = Duration(seconds=spec.lease_s)
    return profile


@dataclass
class _State:
    wall: float  #: time.monotonic() at the callback, s
    stamp: int  #: ns
    names: list[str]
    position: np.ndarray
    velocity: np.ndarray
    tagged: bool | None = None  #: whether its tag verified under the segment key (None: no key)
    frame_id: str = ""
    #: why the default controllers (estimator:=false) reject it, in their words ('' : accepted)
    refused: str = ""


def _values_bytes(values) -> bytes:
    """The bytes a tag covers of one value array: float64, little-endian (as on the wire)."""
    return np.asarray(values, dtype="<f8").tobytes()


def _verified(key: bytes, stamp: int, msg, values: bytes) -> bool:
    """command_auth.verify, False on a frame_id it cannot compare (any text must fail here,
    never raise in the suite's callback)."""
    try:
        return command_auth.verify(key, stamp, list(msg.name), values, msg.header.frame_id)
    except (TypeError, ValueError):
        return False


def controller_refusal(msg, nodes: tuple[int, ...]) -> str:
    """Why a default segment controller (estimator:=false) rejects a state, in the words of its
    log (segment_controller.ros.controller_node: the same unpacking and the same node check);
    '' when it takes it."""
    try:
        _, got, _, _ = unpack_state(msg)
    except WireError as exc:
        return str(exc)
    return "" if got == nodes else f"state covers nodes {got}, this segment owns {nodes}"


class Harness:
    """The controllers, the recorder and the observer (see the module docstring).

    ``realtime``: the run under test steps in real time (no stall of the recorder, no forged
    command). ``estimator``: the controllers are configured for sparse sensing (no layout
    refused)."""

    def __init__(self, context, arm, namespace: str, steps: int, run_key: str | None = None,
                 realtime: bool = False, estimator: bool = False):
        self.arm = arm
        #: segment -> key of its states and commands (None: no run key, nothing tagged)
        self.keys = None if run_key is None else {
            k: command_auth.segment_key(run_key, k) for k in range(1, arm.n_segments + 1)}
        self.document_key = None if run_key is None else command_auth.document_key(run_key)
        self.ns = namespace
        self.steps = steps
        self.realtime = realtime
        self.estimator = estimator
        self.dt_ns = wire.seconds_to_nanoseconds(arm.dt)
        self.segments = list(range(1, arm.n_segments + 1))
        self.nodes = {k: tuple(int(j) for j in arm.segment_nodes(k)) for k in self.segments}
        self.lock = threading.Lock()
        self.states: dict[int, list[_State]] = {k: [] for k in self.segments}
        self.recorded: dict[str, list[int]] = {}  #: recorder: topic -> sizes (bytes) received
        self.recorder_first_stamp: dict[int, int] = {}
        self.sent: dict[tuple[int, int], float] = {}  #: (step, segment) -> wall the answer left
        self.forged_sent: float | None = None  #: wall time of the command with a wrong tag
        self.clock: list[int] = []
        self.diagnostics: list[tuple[float, object]] = []  #: (wall, DiagnosticArray)
        self.beats: list[float] = []  #: wall times of the driver's heartbeats
        self.description: list[str] = []  #: texts received on <ns>/description
        self.silent_from = 0 if realtime else steps
        self.first_state_problem = ""  #: set by the run when no state came after the handshake
        self.errors: list[str] = []
        # the recorder's acknowledgements: newest state stamp held from every segment
        self.newest: dict[int, int] = {k: -1 for k in self.segments}
        self.held = [-1] * (2 + len(self.segments))  #: acknowledged, /clock, command 1..n
        self.acked = -1
        self.stall: dict[str, float] = {}  #: start, end (wall) of the acknowledgement stall
        self.stall_ns = -1 if realtime else wire.seconds_to_nanoseconds(stall_step(steps) * arm.dt)
        self.ready = False
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        node_ns = wire.normalize_namespace(namespace) or "/"
        self.controllers = {k: Node(CONTROLLER_NODE.format(k=k), namespace=node_ns, context=context)
                            for k in self.segments}
        self.recorder = Node(RECORDER_NODE, namespace=node_ns, context=context)
        self.observer = Node("conformance", context=context)
        self.alive_topic = wire.normalize_namespace(namespace) + wire.DRIVER_ALIVE_SUFFIX
        self.alive_qos = rclpy_qos(wire.DRIVER_ALIVE_QOS)
        self.observer.create_subscription(Empty, self.alive_topic, self._on_beat, self.alive_qos)
        for k in self.segments:  # as the launcher's monitor (and the reference node, on 1) do:
            # a driver counting readers instead of naming them starts before the recorder
            self.observer.create_subscription(JointState, wire.state_topic(k, namespace),
                                              lambda _raw: None, qos_profile("state"), raw=True)
        self.cmd_pubs = {}
        self.record_subs = {}
        for node in (*self.controllers.values(), self.recorder, self.observer):
            self.executor.add_node(node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # a callback error must fail a check, not hang the suite
                self.errors.append(f"{type(exc).__name__}: {exc}")

    # ---- setup ------------------------------------------------------------------------------
    def subscribe_controllers(self) -> None:
        for k, node in self.controllers.items():
            self.cmd_pubs[k] = node.create_publisher(JointState, wire.command_topic(k, self.ns),
                                                     qos_profile("command"))
            node.create_subscription(JointState, wire.state_topic(k, self.ns),
                                     lambda msg, k=k: self._on_state(k, msg),
                                     qos_profile("state", 100))
        self.observer.create_subscription(Clock, wire.CLOCK_TOPIC, self._on_clock,
                                          qos_profile("clock", 1000))
        self.observer.create_subscription(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                          self._on_diagnostics, qos_profile("diagnostics", 1000))

    def subscribe_recorder(self) -> None:
        rec, ns = self.recorder, wire.normalize_namespace(self.ns)
        ack_qos = rclpy_qos(wire.RECORDER_ACK_QOS)
        self.ack_pub = rec.create_publisher(Int64, ns + wire.RECORDER_ACK_SUFFIX, ack_qos)
        self.held_pub = rec.create_publisher(Int64MultiArray, ns + wire.RECORDER_HELD_SUFFIX,
                                             ack_qos)
        for k in self.segments:
            for kind, topic in (("state", wire.state_topic(k, self.ns)),
                                ("command", wire.command_topic(k, self.ns))):
                self.record_subs[(k, kind)] = rec.create_subscription(
                    JointState, topic, lambda raw, t=topic, k=k, kind=kind:
                    self._on_record(t, k, kind, raw), qos_profile(kind, 100), raw=True)
        for kind, topic, msg_type in (("clock", wire.CLOCK_TOPIC, Clock),
                                      ("diagnostics", wire.DIAGNOSTICS_TOPIC, DiagnosticArray)):
            rec.create_subscription(msg_type, topic, lambda raw, t=topic, kind=kind:
                                    self._on_record(t, 0, kind, raw), qos_profile(kind, 100),
                                    raw=True)
        self.description_topic = ns + wire.DESCRIPTION_SUFFIX
        rec.create_subscription(String, self.description_topic, self._on_description,
                                qos_profile(wire.DOCUMENT_QOS))
        from geometry_msgs.msg import PoseArray  # the recorder records the backbone too

        rec.create_subscription(PoseArray, wire.backbone_topic(self.ns), lambda _raw: None,
                                qos_profile("backbone"), raw=True)
        rec.create_timer(0.25, self._repeat_ack)

    # ---- the recorder -----------------------------------------------------------------------
    def _on_record(self, topic: str, k: int, kind: str, raw: bytes) -> None:
        with self.lock:
            self.recorded.setdefault(topic, []).append(len(raw))
            if kind == "state":
                stamp = stamp_ns(deserialize_message(raw, JointState))
                self.recorder_first_stamp.setdefault(k, stamp)
                self.newest[k] = max(self.newest[k], stamp)
            elif kind == "command":
                stamp = stamp_ns(deserialize_message(raw, JointState))
                self.held[1 + k] = max(self.held[1 + k], stamp)
            elif kind == "clock":
                msg = deserialize_message(raw, Clock)
                self.held[1] = max(self.held[1], msg.clock.sec * wire.NS_PER_S + msg.clock.nanosec)
        if kind == "state":
            self._acknowledge()

    def _acknowledge(self, repeat: bool = False) -> None:
        """Publish the newest sample held from every segment (READY = -1 before the first);
        frozen at the stall sample for STALL_S of wall time."""
        now = time.monotonic()
        with self.lock:
            if not self.ready:
                self.ready = all(sub.get_publisher_count() >= 1 for (k, kind), sub in
                                 self.record_subs.items() if kind == "command")
                if not self.ready:
                    return
            target = min(self.newest.values())
            if target < 0 and not self.description:
                return  # READY (-1) waits for the description, as the real recorder's does
            if self.stall_ns >= 0 and target >= self.stall_ns and "end" not in self.stall:
                self.stall.setdefault("start", now)
                if now - self.stall["start"] < STALL_S:
                    target = self.stall_ns
                else:
                    self.stall["end"] = now
            if target <= self.acked and not repeat:
                return
            self.acked = max(self.acked, target)
            self.held[0] = self.acked
            held = list(self.held)
        self.ack_pub.publish(Int64(data=held[0]))
        self.held_pub.publish(Int64MultiArray(data=held))

    def _repeat_ack(self) -> None:
        try:
            self._acknowledge(repeat=True)
        except Exception as exc:  # the context went down during teardown
            self.errors.append(f"ack: {exc}")

    # ---- callbacks --------------------------------------------------------------------------
    def _on_description(self, msg) -> None:
        with self.lock:
            self.description.append(str(msg.data))

    def _on_beat(self, _msg) -> None:
        with self.lock:
            self.beats.append(time.monotonic())

    def _on_clock(self, msg) -> None:
        with self.lock:
            self.clock.append(msg.clock.sec * wire.NS_PER_S + msg.clock.nanosec)

    def _on_diagnostics(self, msg) -> None:
        with self.lock:
            self.diagnostics.append((time.monotonic(), msg))

    def _on_state(self, k: int, msg) -> None:
        now = time.monotonic()
        stamp = stamp_ns(msg)
        tagged = None if self.keys is None else _verified(
            self.keys[k], stamp, msg, _values_bytes(msg.position) + _values_bytes(msg.velocity))
        refused = "" if self.estimator else controller_refusal(msg, self.nodes[k])
        with self.lock:
            self.states[k].append(_State(now, stamp, list(msg.name),
                                         np.array(msg.position, dtype=float),
                                         np.array(msg.velocity, dtype=float), tagged,
                                         str(msg.header.frame_id), refused))
        step = int(round(stamp / self.dt_ns)) if self.dt_ns > 0 else 0
        if k == SILENT_SEGMENT and step >= self.silent_from:
            return
        if self.realtime:
            self._answer(k, stamp, step)
            return
        if step == self.steps // 2 and k in BAD_SEGMENTS:
            for kind in BAD_KINDS:
                self.cmd_pubs[k].publish(self._bad_command(k, stamp, kind))
        if step == AUTH_STEP and k == AUTH_SEGMENT and self.keys is not None:
            # another segment's valid tag: a driver that takes it steps on before the answer
            forged = pack_command(stamp / 1e9, self.nodes[k], np.zeros((len(self.nodes[k]), 6)))
            time_msg_from_ns(stamp, forged.header.stamp)
            forged.header.frame_id = command_auth.tag(
                self.keys[k % len(self.segments) + 1], stamp, list(forged.name),
                _values_bytes(forged.effort))
            self.cmd_pubs[k].publish(forged)
            self.forged_sent = time.monotonic()
            threading.Timer(DELAY_S, self._answer, args=(k, stamp, step)).start()
            return
        if step == DELAY_STEP and k == self.segments[-1]:
            threading.Timer(DELAY_S, self._answer, args=(k, stamp, step)).start()
            return
        self._answer(k, stamp, step)

    def _answer(self, k: int, stamp: int, step: int) -> None:
        msg = pack_command(stamp / 1e9, self.nodes[k], np.zeros((len(self.nodes[k]), 6)))
        time_msg_from_ns(stamp, msg.header.stamp)  # exactly the state's stamp, not via float s
        self._tag(k, msg)
        try:
            self.cmd_pubs[k].publish(msg)
        except Exception as exc:  # context shut down while a delayed answer was pending
            self.errors.append(f"publish: {exc}")
            return
        with self.lock:
            self.sent.setdefault((step, k), time.monotonic())

    def _bad_command(self, k: int, stamp: int, kind: str):
        nodes = self.nodes[k]
        msg = JointState()
        msg.name = wire.actuation_names(nodes)
        effort = np.zeros(6 * len(nodes))
        time_msg_from_ns(stamp, msg.header.stamp)
        if kind == "nan":
            effort[3] = math.nan
            effort[7] = math.inf
        elif kind == "wrong_length":
            effort = effort[:-1]
        elif kind == "unknown_names":
            msg.name = wire.actuation_names([j + 1000 for j in nodes])
        elif kind == "stale":
            time_msg_from_ns(stamp - self.dt_ns, msg.header.stamp)
            effort[:] = 1e-3
        msg.effort = array.array("d", effort.tobytes())
        self._tag(k, msg)
        return msg

    def _tag(self, k: int, msg) -> None:
        """Segment k's tag in a command's frame_id (the controller's, when a run key is given)."""
        if self.keys is not None:
            msg.header.frame_id = command_auth.tag(self.keys[k], stamp_ns(msg), list(msg.name),
                                                   _values_bytes(msg.effort))

    # ---- queries ----------------------------------------------------------------------------
    def max_step(self, segments=None) -> int:
        """Highest step index received on all of ``segments`` (-1: none yet)."""
        with self.lock:
            seg = self.segments if segments is None else segments
            return min((round(self.states[k][-1].stamp / self.dt_ns) if self.states[k] else -1)
                       for k in seg)

    def last_state_wall(self) -> float:
        with self.lock:
            return max((s[-1].wall for s in self.states.values() if s), default=0.0)

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5)
        for node in (*self.controllers.values(), self.recorder, self.observer):
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1)
