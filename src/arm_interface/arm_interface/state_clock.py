"""Sim time from the driver's states, for a node that must not be steered by a stranger's /clock.

/clock carries no tag, and rclpy's own /clock reader keeps one message: any message on /clock
(a replay, a forgery) can hide the driver's newest one or move sim time anywhere. A node that
acts on sim time (the reference node renews its windows and starts goals by it) reads it instead
from segment 1's states: with the run key only from states whose tag verifies, and only forward
(arm_interface.intake.Freshness). Every sample the driver publishes carries its stamp, so this
clock runs exactly as the driver's /clock does.
"""
from __future__ import annotations

import struct
from typing import Callable

from arm_interface import command_auth, intake, wire


class StateClock:
    """The newest verified state stamp of segment ``segment`` (ns; -1 before the first).

    ``node``: an rclpy Node to subscribe with; ``run_key``: hex, or None (then any state's
    stamp counts, as without tags nothing can be told apart); ``on_advance(t_ns)``: called when
    the time moved forward."""

    def __init__(self, node, namespace: str, run_key: str | None,
                 on_advance: Callable[[int], None] | None = None, segment: int = 1) -> None:
        from sensor_msgs.msg import JointState

        from arm_interface.ros_wire import qos_profile
        from arm_interface.wire_bytes import TagCheck

        self.segment = int(segment)
        self._tags = (TagCheck({self.segment: command_auth.segment_key(run_key, self.segment)})
                      if run_key else None)
        self._on_advance = on_advance
        self.newest_ns = -1
        self.rejections = intake.Rejections()
        self._subscription = node.create_subscription(
            JointState, wire.state_topic(self.segment, namespace),
            intake.guarded(self._on_state, lambda _exc: self.rejections.add(intake.MALFORMED)),
            qos_profile("state", wire.ACTING_READER_DEPTH), raw=True)

    @property
    def seconds(self) -> float:
        """Sim time (s): the newest state's stamp; 0 before the first."""
        return max(self.newest_ns, 0) / 1e9

    def _on_state(self, data: bytes) -> None:
        if self._tags is not None and not self._tags.authentic(self.segment, "state", data):
            self.rejections.add(intake.UNTAGGED)
            return
        if len(data) < 12:
            self.rejections.add(intake.MALFORMED)
            return
        sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
        stamp = sec * 1_000_000_000 + nanosec
        if stamp < 0 or stamp <= self.newest_ns:
            if stamp < self.newest_ns:
                self.rejections.add(intake.REPLAYED)
            return
        self.newest_ns = stamp
        if self._on_advance is not None:
            self._on_advance(stamp)
