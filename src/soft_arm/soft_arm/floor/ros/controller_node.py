"""Node ``segment_controller_<k>`` of the DDS floor: a segment controller that echoes, no law.

``python -m soft_arm.floor.ros.controller_node --ros-args -r __node:=segment_controller_3
-r __ns:=/arm -p segment:=3``

The subscriptions and publication of segment_controller.ros.controller_node with the same QoS:
``<ns>/segment_<k>/state``, ``<ns>/segment_<k>/reference`` (nobody publishes one in the floor),
the driver's heartbeat (no ``/clock``: the real controllers run without sim time) (DriverWatch);
it publishes
``<ns>/segment_<k>/command``. As the real controller's hot path, the state is taken raw (CDR
bytes) and the command published as bytes: built once (the segment's actuation names, zero
effort), stamped with the state's stamp bytes; an exact repeat is skipped, as the real
controller does.

The driver takes the state subscription as the sign that the controller can answer step 0. The
real controller subscribes once it holds its reference; the twin once its command writer has
matched ``command_readers`` readers (the driver's, named ``driver_name``, default
``simulator``, and the recorder's when there is one). Stricter than the real start, so that
every step carries the whole traffic: the driver's side of the match alone was seen to lose the
answer to step 0 (about one run in ten, loaded), and the recorder's command readers to match
only after a whole 50-step run (one run in six).

It exits 0 when the driver has been gone for a second (DriverWatch) and on SIGINT/SIGTERM,
printing its result line (states answered, repeats, stamps that were not the next sample).
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from arm_interface import wire
from arm_interface.config import ParameterError
from arm_interface.ros_executor import spin_until
from arm_interface.ros_liveness import DriverWatch
from arm_interface.ros_params import arm_from_parameters, declare_arm_parameters, declare_typed
from arm_interface.ros_wire import qos_profile

from ..lockstep import cdr_stamp_ns
from . import messages
from .lifecycle import run_node, say_result


class TwinController(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("segment_controller")  # named segment_controller_<k> by remapping
        self.segment = declare_typed(self, "segment", 0, "an integer in 1..n_segments")
        tagged = declare_typed(self, "tagged", True)
        params = declare_arm_parameters(self)
        arm = arm_from_parameters(params)
        if not 1 <= self.segment <= arm.n_segments:
            raise ParameterError("segment", f"expected an integer in 1..{arm.n_segments}, got "
                                            f"{self.segment}")
        k, ns = self.segment, params.namespace
        self.dt_ns = wire.seconds_to_nanoseconds(arm.dt)
        self.command = messages.command_bytes(arm.segment_nodes(k), tagged)
        self.pub = self.create_publisher(JointState, wire.command_topic(k, ns),
                                         qos_profile("command"))
        self.create_subscription(JointTrajectory, wire.reference_topic(k, ns), lambda _m: None,
                                 qos_profile("reference"))
        self.state_topic, self.command_topic = wire.state_topic(k, ns), wire.command_topic(k, ns)
        self.driver_name = declare_typed(self, "driver_name", "simulator")
        self.command_readers = declare_typed(self, "command_readers", 1, "an integer >= 1")
        self.ready = Future()
        self.driver = DriverWatch(self, wire.state_topic(k, ns), ns)
        self.last_stamp_ns: int | None = None
        self.answered = self.repeats = self.jumps = 0
        self.gone = Future()

    def watch_ready(self) -> None:
        """Subscribe to the state once the command path is matched on this side too."""
        readers = self.get_subscriptions_info_by_topic(self.command_topic)
        if (not self.ready.done() and any(e.node_name == self.driver_name for e in readers)
                and self.pub.get_subscription_count() >= max(len(readers),
                                                             self.command_readers)):
            self.create_subscription(JointState, self.state_topic, self._on_state,
                                     qos_profile("state"), raw=True)
            self.ready.set_result(True)

    def _on_state(self, data: bytes) -> None:
        t_ns = cdr_stamp_ns(data)
        if t_ns == self.last_stamp_ns:
            self.repeats += 1
            return
        self.driver.arm()
        if self.last_stamp_ns is not None and t_ns != self.last_stamp_ns + self.dt_ns:
            self.jumps += 1  # not the next sample (the real controller restarts its law)
        self.pub.publish(self.command.like(data))  # stamped with the state's own stamp bytes
        self.last_stamp_ns = t_ns
        self.answered += 1

    def watch(self) -> None:
        if self.driver.check() and not self.gone.done():
            self.gone.set_result(True)

    def result(self) -> dict:
        return {"role": "controller", "segment": self.segment, "answered": self.answered,
                "repeats": self.repeats, "jumps": self.jumps,
                "last_stamp_ns": self.last_stamp_ns, "driver_gone": self.gone.done(),
                "driver_gone_reason": getattr(self.driver, "reason", "")}


def _spin(executor, node: TwinController, stop) -> int:
    if spin_until(executor, node.ready, slice_s=0.05, between=node.watch_ready, stop=stop):
        spin_until(executor, node.gone, between=node.watch, stop=stop)
    say_result(node.result())
    return 0


def main() -> int:
    return run_node("floor controller", TwinController, _spin)


if __name__ == "__main__":
    sys.exit(main())
