"""Lockstep back-pressure beyond the states: what the recorder holds of /clock and the commands.

The recorder's ``<ns>/recorder/ack`` (std_msgs/Int64) says which state samples it holds from
every segment. Every other per-step topic is written by a reliable KEEP_LAST writer too (depth
10: the controllers' commands, the simulator's /clock), and a reliable reader delivers a
writer's samples in order: one sample the recorder's reader missed at first holds back every
later one of that writer until it is repaired, while the states flow on. A simulator paced by
the states alone then steps on, and once the writer has published ``depth`` more samples the
missed one is gone from its history before the repair asks for it. So the recorder also
publishes ``<ns>/recorder/held`` (std_msgs/Int64MultiArray, on the acknowledgements' QoS):

    data = [states acknowledged, /clock, command of segment 1, ..., command of segment n]

each the newest stamp (ns) it has written on that topic (-1: none yet; the first entry is the
Int64 acknowledgement, READY = -1 before step 0). In-order delivery makes "the newest written is
at least t" mean "everything up to t was written", for one writer per topic.

A lockstep simulator publishes sample i only once the recorder holds, besides the states of
sample i - ``record_window``, the /clock of that sample and every command it took up to that
step (``Coverage``): commands of segments it did not hear (failed, late) are not waited for,
since they may never come. At most ``record_window`` + 1 unconfirmed samples are then in any
writer's history, far from its depth.

Pure Python (no rclpy): both sides and their tests use it.
"""
from __future__ import annotations

import struct

#: topic (under the namespace) of what the recorder holds, std_msgs/Int64MultiArray
RECORDER_HELD_SUFFIX = "/recorder/held"


def stamp_ns(data: bytes) -> int | None:
    """The stamp (ns) of a CDR-encoded JointState (``header.stamp``) or rosgraph_msgs/Clock
    (``clock``): both put a builtin_interfaces/Time right after the 4-byte encapsulation
    header. None for bytes too short to hold one."""
    if len(data) < 12:
        return None
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


class HeldStamps:
    """The recorder's side: the newest stamp written on /clock and each command topic, and when
    to say so. ``slots``: topic -> index into ``values`` (1: /clock, 1 + k: segment k's
    command).

    A stamp is reported only once the states of its sample are acknowledged: every genuine
    /clock and command of a sample comes with or after its states, while a stranger's /clock
    (it carries no tag) or, without a run key, a stranger's command may carry any stamp. One
    from the future would otherwise be reported as held, and the simulator, which knows it
    published no such sample, would distrust every later report and stall."""

    #: stamps held back per topic at most (a flood of future stamps drops its largest)
    MAX_PENDING = 256

    def __init__(self, clock_topic: str, command_topics: dict[int, str]) -> None:
        self.slots = {clock_topic: 1, **{t: 1 + k for k, t in command_topics.items()}}
        self.values = [-1] * (2 + max(command_topics, default=0))
        self._pending: dict[int, list[int]] = {slot: [] for slot in self.slots.values()}

    def written(self, topic: str, data: bytes, acknowledged_ns: int) -> bool:
        """Note a message written on ``topic``; True when it should be said at once: it comes
        after the states it belongs with were acknowledged, so the simulator may be waiting for
        it. A step's /clock is due with its states (the last sample's has no later step to
        carry it); a step's commands come after its states, and the next acknowledgement
        carries them before they are due."""
        slot = self.slots.get(topic)
        stamp = stamp_ns(data)
        if slot is None or stamp is None or stamp <= self.values[slot]:
            return False
        pending = self._pending[slot]
        pending.append(stamp)
        if len(pending) > self.MAX_PENDING:
            pending.remove(max(pending))
        if not self._advance(slot, acknowledged_ns):
            return False
        stamp = self.values[slot]
        return stamp < acknowledged_ns or (slot == 1 and stamp == acknowledged_ns)

    def _advance(self, slot: int, acknowledged_ns: int) -> bool:
        """Report, on ``slot``, the newest stamp written that the acknowledgement covers."""
        pending = self._pending[slot]
        due = [t for t in pending if t <= acknowledged_ns]
        if not due:
            return False
        self.values[slot] = max(self.values[slot], max(due))
        self._pending[slot] = [t for t in pending if t > self.values[slot]]
        return True

    def message_data(self, acknowledged_ns: int) -> list[int]:
        """``data`` of the held message, with the states' acknowledgement first."""
        for slot in self._pending:
            self._advance(slot, acknowledged_ns)
        self.values[0] = acknowledged_ns
        return list(self.values)


class Coverage:
    """The simulator's side: the commands it took per step that the recorder is not yet known
    to hold, and the newest /clock and commands the recorder says it holds."""

    def __init__(self, n_segments: int) -> None:
        self.clock_ns = -1
        self.commands_ns = {k: -1 for k in range(1, n_segments + 1)}
        self.heard = False  #: a held message came: the recorder reports more than its states
        self._taken: dict[int, tuple[int, ...]] = {}  #: stamp (ns) -> segments taken then

    def took(self, t_ns: int, segments: list[int]) -> None:
        """The commands stamped ``t_ns`` of ``segments`` were taken (lockstep, one step)."""
        if segments:
            self._taken[t_ns] = tuple(segments)

    def update(self, data, newest_published_ns: int) -> bool | None:
        """Take a held message's ``data``; True when it advanced anything, None when it is not
        a recorder's (wrong length, or a stamp beyond the newest sample published)."""
        values = [int(v) for v in data]
        if len(values) != 2 + len(self.commands_ns) or any(
                v < -1 or v > newest_published_ns for v in values[1:]):
            return None
        self.heard = True
        advanced = values[1] > self.clock_ns
        self.clock_ns = max(self.clock_ns, values[1])
        for k, v in zip(self.commands_ns, values[2:]):
            if v > self.commands_ns[k]:
                self.commands_ns[k] = v
                advanced = True
        for t in [t for t, ks in self._taken.items()
                  if all(self.commands_ns[k] >= t for k in ks)]:
            del self._taken[t]
        return advanced

    def holds(self, t_ns: int) -> bool:
        """Whether the recorder holds the /clock of ``t_ns`` and every command taken up to it."""
        return self.clock_ns >= t_ns and not any(t <= t_ns for t in self._taken)

    def missing(self, t_ns: int) -> str:
        """What the recorder is not yet known to hold for ``holds(t_ns)``, in words ("" when
        nothing is missing)."""
        parts = [] if self.clock_ns >= t_ns else [f"/clock held to {self.clock_ns / 1e9:.6f} s"]
        for k in sorted({k for t, ks in self._taken.items() if t <= t_ns for k in ks
                         if self.commands_ns[k] < t}):
            first = min(t for t, ks in self._taken.items() if k in ks)
            parts.append(f"segment {k}'s command held to {self.commands_ns[k] / 1e9:.6f} s, "
                         f"one taken at {first / 1e9:.6f} s")
        return ", ".join(parts)
