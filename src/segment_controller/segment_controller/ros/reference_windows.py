"""The reference windows a segment controller receives and holds (pure: no rclpy).

A window is one ``<ns>/segment_<k>/reference`` message (trajectory_msgs/JointTrajectory, the
wire contract's packing: arm_interface.ros_wire.unpack_reference): sample times in integer ns
and (T, n, 6) strain, rate and acceleration of this segment's n nodes, tagged with the segment
key when the run has one. Windows overlap (the reference node renews them before the horizon
runs out); a state's reference comes from the newest window holding its stamp.
"""
from __future__ import annotations

import numpy as np
from trajectory_msgs.msg import JointTrajectory

from arm_interface import command_auth
from arm_interface.ros_wire import duration_ns, time_ns, unpack_reference
from arm_interface.wire import WireError
from reference_gen.scenarios import SegmentReference

#: a stamp and a reference sample time match within this (ns): stamps are round(t * 1e9)
STAMP_TOLERANCE_NS = 1000


class UntaggedWindow(WireError):
    """A reference window whose tag does not verify."""


#: reference windows held at most (only windows that still reach the current sample are kept)
MAX_WINDOWS = 64


class ReferenceWindow:
    """One received reference window: integer-ns sample times and the (T, n, 6) arrays."""

    def __init__(self, msg: JointTrajectory, nodes: tuple[int, ...], key: bytes | None = None):
        times, ref_nodes, strain, rate, accel = unpack_reference(msg)
        if tuple(ref_nodes) != nodes:
            raise WireError(f"reference covers nodes {ref_nodes}, this segment owns {nodes}")
        start = time_ns(msg.header.stamp)
        self.t_ns = np.array([start + duration_ns(p.time_from_start) for p in msg.points],
                             dtype=np.int64)
        if key is not None and not command_auth.verify_reference(
                key, self.t_ns, msg.joint_names, strain, rate, accel, msg.header.frame_id):
            raise UntaggedWindow("not tagged with this segment's key "
                                 "(not the run's reference node)")
        self.strain = strain
        self.rate = rate if rate is not None else np.zeros_like(strain)
        self.accel = accel if accel is not None else np.zeros_like(strain)
        self.nodes = nodes
        # the scenario's own area rule A/A0 = 1/|v_bar| (reference_gen.scenarios.reference),
        # for the whole window at once: (T, n)
        self.area = 1.0 / np.linalg.norm(strain[:, :, :3], axis=2)
        if not (np.isfinite(self.area).all() and (self.area > 0.0).all()):
            raise WireError("reference strain has a zero stretch |v| (no area A/A0 = 1/|v|)")
        for window in (self.strain, self.rate, self.accel, self.area):
            window.setflags(write=False)  # its samples are views the law may keep, not copy
        self._samples: dict[int, SegmentReference] = {}
        # sample times as Python ints; on a uniform grid (the reference node's) index() is
        # arithmetic, not a search (it runs twice per state)
        self._times = [int(x) for x in self.t_ns]
        steps = np.diff(self.t_ns)
        self._step_ns = int(steps[0]) if steps.size and steps[0] > 0 and (steps == steps[0]).all() \
            else 0

    def index(self, t_ns: int) -> int | None:
        if self._step_ns:
            i = (t_ns - self._times[0] + self._step_ns // 2) // self._step_ns
            if 0 <= i < len(self._times) and abs(self._times[i] - t_ns) <= STAMP_TOLERANCE_NS:
                return i
            return None
        i = int(np.searchsorted(self.t_ns, t_ns - STAMP_TOLERANCE_NS))
        if i < self.t_ns.size and abs(int(self.t_ns[i]) - t_ns) <= STAMP_TOLERANCE_NS:
            return i
        return None

    def sample(self, i: int) -> SegmentReference:
        """The reference at sample i (immutable; cached: step i's "next" is step i+1's "now").
        The window was checked whole when it arrived (unpack_reference: shapes, finite values;
        the area above), so a sample skips SegmentReference's per-object checks, which would
        cost more than the law on the per-step path."""
        ref = self._samples.get(i)
        if ref is None:
            if len(self._samples) > 4:
                self._samples.clear()
            ref = self._samples[i] = SegmentReference._trusted(
                self._times[i] / 1e9, self.nodes, self.strain[i], self.rate[i],
                self.accel[i], self.area[i])
        return ref


class ReferenceWindows:
    """The windows a controller holds, newest last: every one that still reaches the newest
    state answered (a reference node whose clock is pushed ahead publishes its windows early,
    and none of them may push out the window of the current sample)."""

    def __init__(self) -> None:
        self.windows: list[ReferenceWindow] = []

    def add(self, window: ReferenceWindow, answered_ns: int) -> None:
        """Hold ``window``; drop those that end before ``answered_ns`` (the newest state
        answered, -1: none) and the oldest beyond MAX_WINDOWS."""
        held = [w for w in self.windows if int(w.t_ns[-1]) >= answered_ns]
        self.windows = held[-(MAX_WINDOWS - 1):] + [window]

    def lookup(self, t_ns: int) -> SegmentReference | None:
        """The reference at ``t_ns`` from the newest window holding that sample (None: none)."""
        for window in reversed(self.windows):
            i = window.index(t_ns)
            if i is not None:
                return window.sample(i)
        return None
