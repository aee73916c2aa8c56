"""The BDF reference history of one segment's law (segment_controller.law, its module docstring).

Strains and rates are (n, 6) arrays, one row per node (1, 1/m; 1/s, 1/(m s)). Three samples are
all the BDF formula needs, so the history keeps three.

Reference rates (``reference_rate='bdf'``, the default): the plant's Kelvin-Voigt damping sees
its BDF-alpha rate x_t(i) = c0 x(i) + c1 x(i-1) + c2 x(i-2) + d1 x_t(i-1), not the analytic one.
So the controller keeps its own reference history (this module) at the plant's step times and
uses xbar_t(i) = c0 xbar(i) + c1 xbar(i-1) + c2 xbar(i-2) + d1 xbar_t(i-1). The command that acts in
the simulator's solve at t_{i+1} uses xbar_t(i+1), formed from the references at t_{i+1}, t_i,
t_{i-1}: in both timings this is the rate of the reference passed for t_{i+1} (affine_law's
reference, command's reference_next), and when the plant's history equals the reference history
the feedforward holds x = xbar exactly. Command's PD compares x_t(i) with xbar_t(i), the rate
formed one step earlier. The history starts at rest on the first reference seen (or the one
given to :meth:`SegmentController.reset`): xbar(i-1) = xbar(i-2) = xbar(first), xbar_t = 0, the
same start as a simulator released from rest. In implicit timing the first affine_law is for
t_1, so call reset(reference at t_0) first, or the history starts one step late (at t_1).
In sampled timing the first command's reference_now (t_0) starts it. References must then
come at consecutive steps t, t + dt, ... (a repeated time reuses its entry): affine_law raises
on a gap; command, which runs in a distributed node that may miss a sample, restarts the
history at rest on reference_now instead and counts it (history_restarts).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from arm_interface.description import BdfCoefficients


@dataclass(frozen=True)
class ReferenceSample:
    """One reference in the history: its time t (s), strain (n, 6) and BDF rate (n, 6)."""

    t: float
    strain: np.ndarray
    rate: np.ndarray
    #: the read-only array the strain was copied from (a cached reference sample's): the same
    #: object again is the same strain without a compare
    source: np.ndarray | None = None


def same_strain(sample: ReferenceSample, strain: np.ndarray) -> bool:
    """Whether ``strain`` (n, 6) is the sample's strain."""
    return (strain is sample.source and not strain.flags.writeable) or np.array_equal(
        sample.strain, strain)


class ReferenceHistory:
    """The last three references of a segment at consecutive step times t, t + dt, ...

    segment: the segment's number (for messages); n_nodes: its nodes; dt: the step (s);
    bdf: the plant's BDF-alpha coefficients (arm_interface.description.bdf_coefficients).
    A time within 1e-6 dt of a sample's is that sample's time. Iterating gives the samples,
    oldest first.
    """

    def __init__(self, segment: int, n_nodes: int, dt: float, bdf: BdfCoefficients) -> None:
        self._segment = segment
        self._n = n_nodes
        self._dt = dt
        self._bdf = bdf
        self.tolerance = 1e-6 * dt
        self._samples: list[ReferenceSample] = []

    def __iter__(self) -> Iterator[ReferenceSample]:
        return iter(self._samples)

    def __len__(self) -> int:
        return len(self._samples)

    def start(self, t: float | None = None, strain=None) -> None:
        """Forget the history; with a reference (t, strain (n, 6)), start it at rest on it."""
        self._samples = []
        if t is not None:
            self._samples.append(ReferenceSample(t, np.array(strain, dtype=float),
                                                 np.zeros((self._n, 6))))

    def _find(self, t: float) -> int | None:
        """Index of the first sample at time t, or None."""
        for i, sample in enumerate(self._samples):
            if abs(sample.t - t) <= self.tolerance:
                return i
        return None

    def rate(self, t: float, strain: np.ndarray) -> np.ndarray:
        """The BDF rate (n, 6) of the reference strain (n, 6) at t: the stored one when t is in
        the history; else appended one dt after the newest sample (or at rest on an empty
        history). A different strain for the newest sample's time replaces that sample."""
        i = self._find(t)
        if i is not None:
            sample = self._samples[i]
            if same_strain(sample, strain):
                return sample.rate
            if i != len(self._samples) - 1:
                raise ValueError(
                    f"segment {self._segment}: a different reference for t = {t} s, "
                    f"which is already in the history and followed by later samples")
            del self._samples[i]
        if not self._samples:
            self._samples.append(ReferenceSample(t, strain.copy(), np.zeros((self._n, 6))))
            return self._samples[-1].rate
        last = self._samples[-1]
        expected = last.t + self._dt
        if abs(t - expected) > self.tolerance:
            raise ValueError(
                f"segment {self._segment}: BDF reference history is at t = {last.t} s; "
                f"the next reference must be at t = {expected} s (one dt = {self._dt} s "
                f"later), got t = {t} s. Call reset() to restart the history.")
        previous = self._samples[-2].strain if len(self._samples) >= 2 else last.strain
        c = self._bdf
        rate = c.c0 * strain + c.c1 * last.strain + c.c2 * previous + c.d1 * last.rate
        self.append(ReferenceSample(t, strain.copy(), rate,
                                    None if strain.flags.writeable else strain))
        return rate

    def rate_at(self, t: float, strain: np.ndarray) -> np.ndarray:
        """The stored BDF rate (n, 6) of the reference (t, strain (n, 6)), which must be in the
        history (the feedback set point at t_i, appended as a feedforward one step earlier)."""
        i = self._find(t)
        if i is None:
            raise ValueError(f"segment {self._segment}: reference_now at t = {t} s "
                             f"is not in the BDF history")
        sample = self._samples[i]
        if not same_strain(sample, strain):
            raise ValueError(f"segment {self._segment}: reference_now at "
                             f"t = {t} s differs from the one in the history")
        return sample.rate

    def steady(self, t_now: float, now_strain: np.ndarray, t_next: float
               ) -> tuple[ReferenceSample, np.ndarray] | None:
        """(the newest sample, the strain (n, 6) before it) when the newest sample is the
        reference (t_now, now_strain) and t_next is one dt later: the next rate is then the BDF
        formula on these two (what rate(t_next, ...) would append). None otherwise."""
        if not self._samples:
            return None
        last = self._samples[-1]
        if (abs(last.t - t_now) > self.tolerance
                or abs(t_next - last.t - self._dt) > self.tolerance
                or not same_strain(last, now_strain)):
            return None
        previous = self._samples[-2].strain if len(self._samples) >= 2 else last.strain
        return last, previous

    def append(self, sample: ReferenceSample) -> None:
        """Add the newest sample (one dt after the last: the caller checked), keeping three."""
        self._samples.append(sample)
        del self._samples[:-3]
