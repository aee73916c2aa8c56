"""The recorder's count of each segment's state samples (cosserat_sim.ros.recorder_node): what
it holds, what it lost, and what came out of sequence. Pure Python (no rclpy).

Stamps are integer nanoseconds (arm_interface.wire). The sample period is taken from the first
two stamps of a state topic; a gap of more than one period is a loss (possible in real-time mode
only). A stamp not newer than the newest held is out of sequence (a repeat, or older); one more
than ``MAX_GAP`` periods ahead is believed only once the next sample follows it (else it is a
stranger's stamp, out of sequence too).
"""
from __future__ import annotations

#: a state stamp more than this many sample periods after the last is not the driver's next sample
MAX_GAP = 20


class StateSequence:
    """Per segment k in 1..``n_segments``: the newest state stamp held (``latest_ns``, ns; -1:
    none yet), and counts of samples, losses and samples out of sequence."""

    def __init__(self, n_segments: int) -> None:
        self.latest_ns = {k: -1 for k in range(1, n_segments + 1)}  #: newest state stamp
        self.samples = {k: 0 for k in self.latest_ns}
        self.lost = {k: 0 for k in self.latest_ns}
        self.out_of_sequence = {k: 0 for k in self.latest_ns}
        self.jump_ns: dict[int, int | None] = {k: None for k in self.latest_ns}
        self.dt_ns = 0  #: sample period, from the first two stamps of a state topic

    def take(self, k: int, stamp: int) -> bool:
        """Count segment k's sample stamped ``stamp`` (ns); True when it is the newest held from
        segment k now (False: out of sequence, not held)."""
        last = self.latest_ns[k]
        self.samples[k] += 1
        if last >= 0:
            if stamp <= last:
                self.out_of_sequence[k] += 1  # a repeat, or older than the newest
                return False
            if self.dt_ns > 0 and stamp - last > MAX_GAP * self.dt_ns:
                # far ahead: a loss (real time), or a stranger's stamp. Believed once the next
                # sample follows it
                jump = self.jump_ns[k]
                if jump is None or stamp - jump != self.dt_ns:
                    self.jump_ns[k] = stamp
                    self.out_of_sequence[k] += 1
                    return False
                self.out_of_sequence[k] -= 1
                self.lost[k] += round((jump - last) / self.dt_ns) - 1
                last = jump
            self.jump_ns[k] = None
            if self.dt_ns <= 0:
                self.dt_ns = stamp - last
            else:
                self.lost[k] += max(0, round((stamp - last) / self.dt_ns) - 1)
        self.latest_ns[k] = stamp
        return True

    def held_from_every_segment(self) -> int:
        """The stamp (ns) of the newest sample held from every segment (-1: none yet)."""
        return min(self.latest_ns.values())
