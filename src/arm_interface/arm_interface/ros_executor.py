"""The executor every node spins on, and bounded spinning (DESIGN.md section 7).

``make_executor`` reads the node's ``executor`` parameter; ``spin_until`` runs callbacks in
bounded slices until a future is done, a timeout passes, the context shuts down or a stop was
requested (arm_interface.ros_lifecycle.StopSignal). Nothing here imports rclpy at module level.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from arm_interface.ros_lifecycle import StopSignal

EXECUTORS = ("events", "single")


def make_executor(node):
    """The executor named by the node's ``executor`` parameter (declared here): ``events``
    (rclpy.experimental.EventsExecutor, about 2x the default executor's lockstep throughput,
    DESIGN.md section 7; the default) or ``single`` (SingleThreadedExecutor)."""
    from rcl_interfaces.msg import ParameterDescriptor

    kind = str(node.declare_parameter("executor", "events", ParameterDescriptor(
        read_only=True, description="events (rclpy's EventsExecutor) or single "
        "(SingleThreadedExecutor)")).value)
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

