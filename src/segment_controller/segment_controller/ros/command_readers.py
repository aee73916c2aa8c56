"""When a segment controller node answers its first state (segment_controller.ros.
controller_node): once its command writer has matched the readers its commands must reach."""
from __future__ import annotations

from arm_interface import wire

#: s of wall time a controller waits for its command readers beyond the first before answering
COMMAND_READERS_WAIT_S = 5.0


class CommandReaders:
    """The command-reader wait of SegmentControllerNode (a mixin of the node: it uses the
    node's command_readers parameter, readers_wait_start, pub, params, segment_index, graph
    and logger)."""

    def expected_command_readers(self) -> int:
        """Readers of the command topic to be matched before the first answer: a volatile
        writer's samples published before a reader matched never reach it, and a recorder that
        misses a restarted controller's first command holds a lockstep driver back."""
        if self.command_readers >= 0:
            return self.command_readers
        recorder = self.count_publishers(self.params.namespace + wire.RECORDER_ACK_SUFFIX) > 0
        return 2 if recorder else 1

    def command_readers_matched(self, now: float) -> bool:
        """Whether the command writer has matched its expected readers; after
        COMMAND_READERS_WAIT_S with at least one matched, go on (a stranger's recorder/ack
        publisher must not keep the segment silent) and say so."""
        matched = self.pub.get_subscription_count()
        expected = self.expected_command_readers()
        if matched >= expected:
            return True
        if self.readers_wait_start is None:
            self.readers_wait_start = now
        if matched >= 1 and now - self.readers_wait_start > COMMAND_READERS_WAIT_S:
            self.get_logger().warning(
                f"segment {self.segment_index}: {matched} of {expected} command readers matched "
                f"after {COMMAND_READERS_WAIT_S:g} s: answering; a reader matched later misses "
                f"the commands before it")
            return True
        return False
