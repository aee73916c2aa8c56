"""The recorder's spin loop (cosserat_sim.ros.recorder_node): the executor, and the work done
between its slices (graph discovery, the bag's periodic flush, the diagnostics, the driver
watch), then the drain that takes what already reached the readers before the bag closes."""
from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING

import rclpy
import rclpy.executors

from arm_interface.bag_writer import BagError
from arm_interface.ros_lifecycle import StopSignal

if TYPE_CHECKING:
    from cosserat_sim.ros.recorder_node import RecorderNode


def spin_until_signal(node: "RecorderNode", stop: StopSignal, drain_s: float = 1.0) -> None:
    """Spin until SIGINT/SIGTERM, the driver's disappearance or a write error, then keep taking
    what already reached the recorder's readers (until nothing new arrives for 0.1 s, at most
    ``drain_s``), so a stop loses nothing.

    ``executor`` parameter ``events`` (default): rclpy.experimental.EventsExecutor, spun in
    bounded slices of 0.1 s; graph discovery, the driver watch, the diagnostics and the bag's
    periodic flush run between slices, not from timers (with the wheels on this machine the
    EventsExecutor's timers never fire and spin() without a timeout busy-waits). It halves the
    recorder's CPU time: 1.7-1.9 ms per lockstep step (about 18 messages) against 3.2-3.7 ms
    with the default executor, whose wait-set rebuild dominated the profile (py-spy; measured
    with soft_arm.system_bench's launch on this 2-core machine). ``single``:
    SingleThreadedExecutor with timers.
    """
    if node.executor_kind == "events":
        from rclpy.experimental import EventsExecutor
        from rclpy.task import Future

        executor = EventsExecutor()
        never = Future()
        next_discovery = [time.monotonic() + node.discovery_period]

        def spin_once(timeout: float) -> None:
            executor.spin_until_future_complete(never, timeout_sec=timeout)
            if node.write_error is None:
                try:
                    node.bag.maybe_flush()
                except (OSError, BagError) as exc:
                    node.write_error = f"cannot write the bag {node.bag.path}: {exc}"
            now = time.monotonic()
            if now >= next_discovery[0]:
                next_discovery[0] = now + node.discovery_period
                node._discover()
    else:
        executor = rclpy.executors.SingleThreadedExecutor()

        def spin_once(timeout: float) -> None:
            executor.spin_once(timeout_sec=timeout)
    executor.add_node(node)
    try:
        while not stop.requested and rclpy.ok() and node.write_error is None:
            spin_once(0.1)
            now = time.monotonic()
            if now >= node.next_diagnostics:
                node.next_diagnostics = now + 1.0
                node.publish_diagnostics()
            if node.driver.check():
                print(f"[recorder] the driver is gone ({node.driver.reason}): closing the bag",
                      file=sys.stderr, flush=True)
                break
        deadline = time.monotonic() + drain_s
        last, quiet_since = node.bag.message_count, time.monotonic()
        while rclpy.ok() and time.monotonic() < deadline and time.monotonic() - quiet_since < 0.1:
            spin_once(0.02)
            if node.bag.message_count != last:
                last, quiet_since = node.bag.message_count, time.monotonic()
        if node.write_error is None:
            node.publish_diagnostics(final=True)
            spin_once(0.02)
    finally:
        executor.shutdown()
