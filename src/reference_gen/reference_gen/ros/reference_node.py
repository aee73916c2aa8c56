"""Node ``reference``: publishes every segment's reference trajectory ahead of time.

Each ``<ns>/segment_<k>/reference`` (trajectory_msgs/JointTrajectory, transient-local, depth 1)
carries the segment's reference at the sample times t_i = i dt of the whole run (i = 0 .. n + 1,
so the controller's feedforward at t_{i+1} exists for the last state too), published once at
start-up. The node is therefore never on the per-step path. With ``horizon_s`` > 0 it publishes a
window [t_w, t_w + horizon] instead and renews it (a window starting half a horizon later) when
sim time passes the window's middle; controllers keep the previous window until the new one
arrives.

Parameters: the shared run parameters (reference_gen.ros.RUN_PARAMETERS) plus
``duration`` (s, 0 = the scenario's) and ``horizon_s`` (s, 0 = the whole run).
Run: ``python -m reference_gen.ros.reference_node --ros-args -p scenario:=bending -r __ns:=/arm``
"""
from __future__ import annotations

import sys

import numpy as np
import rclpy
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from arm_interface import wire
from arm_interface.ros_wire import pack_reference, qos_profile
from arm_interface.config import ParameterError
from reference_gen.ros import (
    declare_run_parameters,
    declare_typed,
    exit_on_config_error,
    make_executor,
    run_scenario,
    spin_until,
)


class ReferenceNode(Node):
    def __init__(self) -> None:
        super().__init__("reference")
        self.params = declare_run_parameters(self)
        duration = declare_typed(self, "duration", 0.0, "a number >= 0 (s)")
        self.horizon_s = declare_typed(self, "horizon_s", 0.0, "a number >= 0 (s)")
        for name, value in (("duration", duration), ("horizon_s", self.horizon_s)):
            if not value >= 0.0:
                raise ParameterError(name, f"expected a number >= 0 (s; 0 = the default), "
                                           f"got {value}")
        self.scenario = run_scenario(self.params)
        self.arm = self.scenario.arm
        self.dt = self.arm.dt
        duration = duration if duration > 0.0 else self.scenario.duration
        #: last sample index needed: n steps, plus t_{n+1} for the answer to the final state
        self.last_index = int(round(duration / self.dt)) + 1
        qos = qos_profile("reference")
        self.pubs = {
            k: self.create_publisher(JointTrajectory, wire.reference_topic(k, self.params.namespace), qos)
            for k in range(1, self.arm.n_segments + 1)
        }
        self.window_start = 0
        self._publish_window(0)
        if self.horizon_s > 0.0 and self._window_end(0) < self.last_index:
            self.create_timer(0.05, self._renew)  # sim-time timer when use_sim_time is set

    def _window_end(self, start: int) -> int:
        if self.horizon_s <= 0.0:
            return self.last_index
        return min(self.last_index, start + max(2, int(round(self.horizon_s / self.dt))))

    def _publish_window(self, start: int) -> None:
        end = self._window_end(start)
        index = np.arange(start, end + 1)
        times = index * self.dt  # i * dt exactly as the in-process loop forms t_i
        for k, pub in self.pubs.items():
            nodes = self.arm.segment_nodes(k)
            strain, rate, accel = self.scenario.evaluate(times, nodes)
            pub.publish(pack_reference(times, [int(j) for j in nodes], strain, rate, accel))
        self.window_start = start
        self.get_logger().info(
            f"published {self.scenario.name} reference t = {times[0]:.3f} .. {times[-1]:.3f} s "
            f"({index.size} samples) for {len(self.pubs)} segments")

    def _renew(self) -> None:
        end = self._window_end(self.window_start)
        if end >= self.last_index:
            return
        now = self.get_clock().now().nanoseconds / 1e9
        middle = 0.5 * (self.window_start + end) * self.dt
        if now >= middle:
            self._publish_window(self.window_start + max(1, (end - self.window_start) // 2))


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    try:
        node = exit_on_config_error("reference", ReferenceNode)
        spin_until(exit_on_config_error("reference", lambda: make_executor(node)))
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except Exception as exc:  # a bad parameter: say so and exit non-zero
        print(f"reference: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
