"""Is this answer late? A controller's own estimate, from its states' stamps and its wall clock.

In real-time mode the driver samples on its own clock: the state stamped t_i goes out at about
wall time w0 + t_i and the command that answers it must be back before the driver's next tick,
``deadline_s`` later (the sample period). A late answer is not applied (the driver holds or zeroes
the actuation), so the error integral must not count that sample: an integral that goes on
summing while its commands are not applied winds up (issue 9's anti-windup).

Nothing on the wire says an answer was late, and the controller must not need the driver to tell
it. It does know, for each state, its stamp t_i (s) and when it took the state up (its wall
clock w_i, s). ``w_i - t_i`` is the driver's clock offset plus this sample's delay (transport,
and the queue when this process was slow or stalled). The smallest offset seen is the best
estimate of the delay-free offset, so the sample's own delay is ``w_i - t_i - offset``, and the
answer is late when that delay exceeds ``deadline_s``.

The offset estimate creeps up at ``drift`` s per s of stamp time between samples (not of wall
time: a stall must not excuse the samples it delayed), so it follows a driver that fell behind
its schedule for good (a real-time driver skips missed ticks and its
clock then lags the wall by what it missed): after a 50 ms skip about 0.5 s of samples count as
late (drift 0.1), then none. Lockstep has no deadline: leave the monitor off (deadline 0).
"""
from __future__ import annotations

import math

DEFAULT_DRIFT = 0.1  #: s per s of stamp time the offset estimate rises by between samples


class DeadlineMonitor:
    """Per-sample lateness of one controller's answers (module docstring).

    deadline_s: s after a state's delay-free arrival by which its answer is due (> 0);
    drift: s per s of stamp time the offset estimate rises by (>= 0).
    """

    def __init__(self, deadline_s: float, drift: float = DEFAULT_DRIFT) -> None:
        if not (math.isfinite(deadline_s) and deadline_s > 0.0):
            raise ValueError(f"deadline_s must be a number > 0 (s), got {deadline_s}")
        if not (math.isfinite(drift) and drift >= 0.0):
            raise ValueError(f"drift must be a number >= 0 (s/s), got {drift}")
        self.deadline_s = float(deadline_s)
        self.drift = float(drift)
        self.offset_s: float | None = None  #: the delay-free offset estimate, wall - stamp (s)
        self.last_stamp_s: float | None = None
        self.late = 0  #: late samples so far
        self.delay_s = 0.0  #: the last sample's estimated delay (s)

    def reset(self) -> None:
        """Forget the offset (after a gap, or when the driver restarted)."""
        self.offset_s = self.last_stamp_s = None
        self.delay_s = 0.0

    def is_late(self, stamp_s: float, wall_s: float) -> bool:
        """Whether the answer to the state stamped ``stamp_s`` (s), taken up at ``wall_s`` (s,
        this process's monotonic clock), goes out after its deadline."""
        offset = wall_s - stamp_s
        if self.offset_s is None or self.last_stamp_s is None:
            self.offset_s = offset
        else:
            self.offset_s = min(self.offset_s + self.drift * max(0.0, stamp_s - self.last_stamp_s),
                                offset)
        self.last_stamp_s = stamp_s
        self.delay_s = offset - self.offset_s
        late = self.delay_s > self.deadline_s
        self.late += late
        return late
