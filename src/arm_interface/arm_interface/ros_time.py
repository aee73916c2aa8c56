"""Sim time that survives any /clock message.

rclpy's TimeSource (the /clock subscription of every node run with ``use_sim_time``) turns each
message into a ``Time`` in its callback, and ``Time`` raises ValueError on negative seconds: the
exception leaves the executor and ends the node. /clock carries no tag, so any process on the
domain could end every sim-time node with one message. :func:`harden_time_source` replaces the
callback, before any node exists, by one that drops a /clock that is not a valid time or that is
older than the newest taken (a replay would move sim time back), and counts what it dropped
(``TimeSource.rejected_clocks``). A /clock from the future is not told from a genuine one here:
nodes that must not be steered by it take their time from tagged messages instead.
"""
from __future__ import annotations

NANOSECONDS = 1_000_000_000


def harden_time_source() -> None:
    """Install the checked /clock callback on rclpy's TimeSource (idempotent). Call it before
    the first node is created: a node binds the callback when it subscribes to /clock."""
    from rclpy import time_source

    cls = time_source.TimeSource
    if getattr(cls.clock_callback, "checked", False):
        return
    original = cls.clock_callback

    def clock_callback(self, msg) -> None:
        try:
            sec, nanosec = int(msg.clock.sec), int(msg.clock.nanosec)
            valid = sec >= 0 and 0 <= nanosec < NANOSECONDS
        except (AttributeError, TypeError, ValueError):
            valid = False
        last = getattr(self, "_last_time_set", None)
        if valid and last is not None and sec * NANOSECONDS + nanosec < last.nanoseconds:
            valid = False
        if not valid:
            self.rejected_clocks = getattr(self, "rejected_clocks", 0) + 1
            return
        original(self, msg)

    clock_callback.checked = True  # type: ignore[attr-defined]
    cls.clock_callback = clock_callback
