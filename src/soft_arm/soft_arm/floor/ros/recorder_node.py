"""Node ``recorder`` of the DDS floor: the recorder's subscriptions and acknowledgements, no bag.

``python -m soft_arm.floor.ros.recorder_node --ros-args -r __node:=recorder -r __ns:=/arm
-p arm.n_segments:=8 -p use_sim_time:=true``

As cosserat_sim.ros.recorder_node: every wire topic of ``arm.n_segments`` segments
(arm_interface.wire.segment_topics: states, commands, references, markers, backbone, /clock,
/diagnostics) subscribed at start-up with ``raw=True`` (CDR bytes, nothing deserialized), the
contract's reliability and durability and a history of RECORD_DEPTH; any other topic under the
namespace found by polling the graph every ``discovery_period`` s (QoS matching its
publishers); after each state sample, ``<ns>/recorder/ack`` (std_msgs/Int64 on ``leased_qos``)
with the newest stamp held from every segment (soft_arm.floor.lockstep.RecorderAcks), repeated
every 0.25 s; /diagnostics once a second; spun in slices of 0.1 s with the periodic work between
them. What it does not do: write anything (it counts messages per topic instead). It exits 0
when the driver has been gone for a second (DriverWatch) and on SIGINT/SIGTERM, printing its
result line (samples, losses, acknowledgements per segment).
"""
from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Int64

from arm_interface import wire
from arm_interface.bag_writer import message_class
from arm_interface.config import ParameterError
from arm_interface.ros_executor import spin_until
from arm_interface.ros_liveness import DRIVER_ALIVE_SUFFIX, DriverWatch, leased_qos
from arm_interface.ros_params import declare_typed, resolve_namespace
from arm_interface.ros_wire import qos_profile
from cosserat_sim.ros.recorder_node import RECORD_DEPTH
from cosserat_sim.ros.startup import RECORDER_ACK_SUFFIX

from ..lockstep import RecorderAcks, cdr_stamp_ns
from .lifecycle import run_node, say_result

SLICE_S = 0.1  #: the real recorder's executor slice (events)
ACK_REPEAT_S = 0.25  #: the real recorder repeats its newest acknowledgement this often


class TwinRecorder(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("recorder")
        self.ns = resolve_namespace(self, declare_typed(self, "namespace", ""))
        n_segments = declare_typed(self, "arm.n_segments", 8, "an integer >= 1")
        self.discovery_period = declare_typed(self, "discovery_period", 0.2, "a number > 0 (s)")
        if n_segments < 1:
            raise ParameterError("arm.n_segments", f"expected an integer >= 1, got {n_segments}")
        self.acks = RecorderAcks(tuple(range(1, n_segments + 1)))
        self.messages: dict[str, int] = {}
        self._subs: dict[str, object] = {}
        self.ack_pub = self.create_publisher(Int64, self.ns + RECORDER_ACK_SUFFIX, leased_qos())
        self.ack_msg = Int64()
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC,
                                                     qos_profile("diagnostics"))
        self.driver = DriverWatch(self, wire.state_topic(1, self.ns), self.ns)
        for topic, type_str in wire.segment_topics(n_segments, self.ns).items():
            self._subscribe(topic, type_str, wire.qos_spec(wire.topic_kind(topic, self.ns)))
        now = time.monotonic()
        self.next_discovery, self.next_ack, self.next_diagnostics = now, now + ACK_REPEAT_S, now + 1
        self.gone = Future()

    def _subscribe(self, topic: str, type_str: str, spec: wire.QosSpec) -> None:
        qos = QoSProfile(
            reliability=(ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local"
                        else DurabilityPolicy.VOLATILE),
            history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH)
        parsed = wire.parse_segment_topic(topic)
        k = parsed[1] if parsed and parsed[2] == "state" and parsed[1] in self.acks.segments else 0
        self.messages[topic] = 0

        def on_message(data: bytes, _topic: str = topic, _k: int = k) -> None:
            self.messages[_topic] += 1
            if _k:
                self._state(_k, data)

        self._subs[topic] = self.create_subscription(message_class(type_str), topic, on_message,
                                                     qos, raw=True)

    def _state(self, k: int, data: bytes) -> None:
        ack = self.acks.state(k, cdr_stamp_ns(data))
        self.driver.arm()
        if ack is not None:
            self.ack_msg.data = ack
            self.ack_pub.publish(self.ack_msg)

    def _discover(self) -> None:
        """The real recorder's graph poll: topics under the namespace not subscribed yet."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or not topic.startswith(self.ns + "/") or topic in (
                    self.ns + RECORDER_ACK_SUFFIX, self.ns + DRIVER_ALIVE_SUFFIX):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for p in pubs)
            self._subscribe(topic, types[0], wire.QosSpec(
                "reliable" if reliable else "best_effort",
                "transient_local" if latched else "volatile", "keep_last",
                max(p.qos_profile.depth for p in pubs) or 1))

    def between(self) -> None:
        """The periodic work between executor slices (discovery, ack repeat, diagnostics,
        the driver watch)."""
        now = time.monotonic()
        if now >= self.next_discovery:
            self.next_discovery = now + self.discovery_period
            self._discover()
        if now >= self.next_ack and self.acks.acked_ns >= 0:
            self.next_ack = now + ACK_REPEAT_S
            self.ack_pub.publish(self.ack_msg)
        if now >= self.next_diagnostics:
            self.next_diagnostics = now + 1.0
            self._publish_diagnostics()
        if self.driver.check() and not self.gone.done():
            self.gone.set_result(True)

    def _publish_diagnostics(self) -> None:
        lost = sum(self.acks.lost.values())
        values = {"lost_samples": lost, "state_samples": sum(self.acks.samples.values()),
                  "messages": sum(self.messages.values()),
                  "acknowledged_time_s": self.acks.acked_ns / 1e9}
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="soft_arm/recorder",
                                       message="twin recorder (no bag)", hardware_id="recorder",
                                       values=[KeyValue(key=k, value=str(v))
                                               for k, v in values.items()])]
        self.diagnostics_pub.publish(msg)

    def result(self) -> dict:
        a = self.acks
        return {"role": "recorder", "state_samples": a.samples, "lost": a.lost,
                "out_of_sequence": a.out_of_sequence, "acks_published": a.acks,
                "acked_ns": a.acked_ns, "messages": self.messages,
                "driver_gone": self.gone.done()}


def _spin(executor, node: TwinRecorder, stop) -> int:
    spin_until(executor, node.gone, slice_s=SLICE_S, between=node.between, stop=stop)
    say_result(node.result())
    return 0


def main() -> int:
    return run_node("floor recorder", TwinRecorder, _spin)


if __name__ == "__main__":
    sys.exit(main())
