"""The lockstep handshake of the distributed system as plain bookkeeping (imports no ROS).

``DriverLockstep`` is the rule cosserat_sim.ros.simulator_node follows in lockstep mode, without
the plant: publish the sample of step i (t_i = i dt) once the recorder acknowledged sample
i - ``record_window``; wait until every segment answered sample i with a command stamped t_i;
then step to i + 1; after the last sample, end once the recorder holds it. ``RecorderAcks`` is
the acknowledgement rule of cosserat_sim.ros.recorder_node: after each state sample, the stamp
(ns) of the newest sample held from *every* segment. Stamps are integer nanoseconds
``round(t * 1e9)`` (arm_interface.wire), compared exactly.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

from arm_interface import wire


def cdr_stamp_ns(data: bytes) -> int:
    """``header.stamp`` (ns) of a serialized message that starts with a std_msgs/Header (CDR:
    a 4-byte encapsulation header, then int32 sec and uint32 nanosec), as the recorder reads it."""
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * wire.NS_PER_S + nanosec


@dataclass
class DriverLockstep:
    """The driver's side of lockstep. ``n_steps`` steps of ``dt_s`` (s) over ``segments``;
    ``recorder``: whether a recorder's acknowledgements pace the run (``record_window`` samples
    ahead at most; 0: no back-pressure)."""

    n_steps: int
    dt_s: float
    segments: tuple[int, ...]
    record_window: int = 2
    recorder: bool = True
    step: int = 0  #: the step whose sample is out (or next to go out)
    ack_ns: int = -1  #: newest acknowledgement (ns), -1: none yet
    waiting: bool = False  #: commands for the current sample are awaited
    finishing: bool = False  #: the last sample is out; waiting for the recorder to hold it
    done: bool = False
    stalls: int = 0  #: times the next sample waited for the recorder
    pending: set[int] = field(default_factory=set)
    matched: dict[int, int] = field(default_factory=dict)  #: commands stamped as awaited
    unmatched: dict[int, int] = field(default_factory=dict)  #: any other command
    #: answers to the last sample, which nothing waits for (the simulator ignores them too)
    final_answers: dict[int, int] = field(default_factory=dict)
    acks: int = 0  #: acknowledgements that advanced ack_ns
    _to_publish: bool = True
    _blocked: bool = False

    def __post_init__(self) -> None:
        if self.n_steps < 1 or not self.dt_s > 0.0:
            raise ValueError(f"expected n_steps >= 1 and dt_s > 0, got {self.n_steps}, {self.dt_s}")
        self.segments = tuple(int(k) for k in self.segments)
        self.matched = {k: 0 for k in self.segments}
        self.unmatched = {k: 0 for k in self.segments}
        self.final_answers = {k: 0 for k in self.segments}

    def stamp_ns(self, i: int) -> int:
        """Stamp of step i's sample, ns."""
        return wire.seconds_to_nanoseconds(i * self.dt_s)

    def recorder_holds(self, i: int) -> bool:
        """Whether the recorder acknowledged step i's sample (always without one)."""
        if not self.recorder or self.record_window <= 0 or i < 0:
            return True
        return self.ack_ns >= self.stamp_ns(i)

    def next_sample(self) -> int | None:
        """The step whose sample is to be published now (and is taken as published), or None:
        nothing to publish, or the recorder must catch up first."""
        if not self._to_publish or self.done:
            return None
        if not self.recorder_holds(self.step - self.record_window):
            if not self._blocked:
                self._blocked = True
                self.stalls += 1
            return None
        self._to_publish = self._blocked = False
        self.pending = set(self.segments)
        self.waiting = self.step < self.n_steps
        self.finishing = not self.waiting
        return self.step

    @property
    def awaiting_recorder(self) -> bool:
        """Whether the run waits for the recorder (the next sample, or the end, is held back)."""
        return not self.done and not self.waiting and (self._to_publish or self.finishing)

    def answer(self, k: int, stamp_ns: int) -> bool:
        """Segment k's command stamped ``stamp_ns``; True when it completes the step (every
        segment answered the current sample: the next sample may go out)."""
        if self.finishing and k in self.pending and stamp_ns == self.stamp_ns(self.n_steps):
            self.pending.discard(k)
            self.final_answers[k] += 1
            return False
        if not self.waiting or k not in self.pending or stamp_ns != self.stamp_ns(self.step):
            self.unmatched[k] = self.unmatched.get(k, 0) + 1
            return False
        self.pending.discard(k)
        self.matched[k] += 1
        if self.pending:
            return False
        self.waiting = False
        self.step += 1
        self._to_publish = True
        return True

    def acknowledge(self, ack_ns: int) -> None:
        """The recorder's acknowledgement (ns); repeats and older ones change nothing."""
        if ack_ns > self.ack_ns:
            self.ack_ns = int(ack_ns)
            self.acks += 1

    def finished(self) -> bool:
        """True (and ``done``) once the last sample is out and held by the recorder."""
        if self.finishing and not self.done and self.recorder_holds(self.n_steps):
            self.done = True
        return self.done


@dataclass
class RecorderAcks:
    """The recorder's acknowledgement rule over ``segments``: ``state(k, stamp)`` after each
    state sample written; it returns the acknowledgement to publish (ns), or None when the
    newest stamp held from every segment did not advance. Counts samples, gaps (losses: stamps
    more than one sample period apart) and samples out of sequence (repeats, older stamps)."""

    segments: tuple[int, ...]
    latest_ns: dict[int, int] = field(default_factory=dict)
    samples: dict[int, int] = field(default_factory=dict)
    lost: dict[int, int] = field(default_factory=dict)
    out_of_sequence: dict[int, int] = field(default_factory=dict)
    dt_ns: int = 0  #: sample period, from the first two stamps of a state topic
    acked_ns: int = -1
    acks: int = 0  #: acknowledgements published (each advanced acked_ns)

    def __post_init__(self) -> None:
        self.segments = tuple(int(k) for k in self.segments)
        for name in ("latest_ns", "samples", "lost", "out_of_sequence"):
            setattr(self, name, {k: (-1 if name == "latest_ns" else 0) for k in self.segments})

    def state(self, k: int, stamp_ns: int) -> int | None:
        last = self.latest_ns[k]
        self.samples[k] += 1
        if last >= 0:
            if stamp_ns <= last:
                self.out_of_sequence[k] += 1
                return None
            if self.dt_ns <= 0:
                self.dt_ns = stamp_ns - last
            else:
                self.lost[k] += max(0, round((stamp_ns - last) / self.dt_ns) - 1)
        self.latest_ns[k] = stamp_ns
        ack = min(self.latest_ns.values())
        if ack > self.acked_ns:
            self.acked_ns = ack
            self.acks += 1
            return ack
        return None
