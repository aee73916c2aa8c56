"""The recorded run a replay plays (cosserat_sim.ros.replay_node), read from a bag: the complete
steps (a state of every segment), the recorded commands, and the running comparison of live
commands with them. No rclpy node: the tests read bags with it directly.

Stamps are integer nanoseconds (arm_interface.wire); actuation is (n_k, 6) per segment k, forces
in N and moments in N m.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from sensor_msgs.msg import JointState

from arm_interface import wire
from arm_interface.ros_wire import WireError, stamp_ns, unpack_command, unpack_state


@dataclass
class RecordedRun:
    """The complete steps of a bag: T stamps, at each one every segment's state (and command).

    stamps: (T,) int ns, increasing; states[k][i]: the recorded JointState of segment k at
    stamps[i]; commands[k]: stamp ns -> (n_k, 6) recorded actuation (N, N m); nodes[k]: global
    node indices of segment k; scale[k]: largest recorded |actuation| of segment k (>= tiny).
    """

    stamps: np.ndarray
    segments: list[int]
    nodes: dict[int, tuple[int, ...]]
    states: dict[int, list[JointState]]
    commands: dict[int, dict[int, np.ndarray]]
    scale: dict[int, float]
    description: str | None = None
    dropped_steps: int = 0  #: stamps at which some segment's state is missing
    bad_messages: int = 0  #: recorded messages that violate the wire contract (skipped)

    @property
    def dt(self) -> float:
        """Recorded sample period, s (median stamp difference)."""
        return float(np.median(np.diff(self.stamps))) / 1e9 if self.stamps.size > 1 else 0.1

    def first(self, n: int) -> "RecordedRun":
        """The run's first ``n`` samples."""
        return replace(self, stamps=self.stamps[:n],
                       states={k: v[:n] for k, v in self.states.items()})

    def difference(self, k: int, stamp: int, actuation: np.ndarray) -> float | None:
        """max |actuation - recorded| at (segment k, stamp); None if the bag has no command
        there."""
        rec = self.commands.get(k, {}).get(stamp)
        return None if rec is None else float(np.max(np.abs(actuation - rec)))


def load_run(bag: str, namespace: str = wire.DEFAULT_NAMESPACE, first_step: int = 0,
             n_steps: int = 0) -> RecordedRun:
    """Read a bag's per-segment states and commands. Raises ValueError when nothing is playable."""
    from arm_interface.bag_writer import read_bag

    ns = wire.normalize_namespace(namespace)
    states: dict[int, dict[int, JointState]] = {}
    nodes: dict[int, tuple[int, ...]] = {}
    raw_commands: dict[int, list[JointState]] = {}
    description, bad = None, 0
    for item in read_bag(bag, allow_truncated=True):
        parsed = wire.parse_segment_topic(item.topic)
        if parsed is None:
            if item.topic == ns + "/description":
                description = item.msg.data
            continue
        topic_ns, k, kind = parsed
        if topic_ns != ns:
            continue
        if kind == "state":
            try:
                _, seg_nodes, _, _ = unpack_state(item.msg)
            except WireError:
                bad += 1
                continue
            if nodes.setdefault(k, tuple(seg_nodes)) != tuple(seg_nodes):
                bad += 1
                continue
            states.setdefault(k, {}).setdefault(stamp_ns(item.msg), item.msg)
        elif kind == "command":
            raw_commands.setdefault(k, []).append(item.msg)
    if not states:
        raise ValueError(f"{bag}: no state messages under {ns or '/'}/segment_<k>/state")
    segments = sorted(states)
    all_stamps = sorted(set().union(*(set(s) for s in states.values())))
    complete = [t for t in all_stamps if all(t in states[k] for k in segments)]
    chosen = complete[first_step:]
    if n_steps > 0:
        chosen = chosen[:n_steps]
    if not chosen:
        raise ValueError(f"{bag}: no step with a state of every segment {segments}")
    commands: dict[int, dict[int, np.ndarray]] = {k: {} for k in segments}
    for k, msgs in raw_commands.items():
        if k not in nodes:
            continue
        for msg in msgs:
            try:
                _, actuation = unpack_command(msg, nodes[k])
            except WireError:
                bad += 1
                continue
            commands[k].setdefault(stamp_ns(msg), actuation)  # the first valid answer counts
    scale = {k: max((float(np.max(np.abs(a))) for a in commands[k].values()), default=0.0) or 1e-300
             for k in segments}
    return RecordedRun(np.array(chosen, dtype=np.int64), segments, nodes,
                       {k: [states[k][t] for t in chosen] for k in segments}, commands, scale,
                       description, len(all_stamps) - len(complete), bad)


@dataclass
class Comparison:
    """Running comparison of live commands with the recorded ones."""

    compared: int = 0
    missing_recorded: int = 0  #: live commands for which the bag holds none
    max_abs: float = 0.0
    max_rel: float = 0.0
    step: dict[int, float] = field(default_factory=dict)  #: segment -> diff at the current step

    def add(self, run: RecordedRun, k: int, stamp: int, actuation: np.ndarray) -> None:
        d = run.difference(k, stamp, actuation)
        if d is None:
            self.missing_recorded += 1
            return
        self.compared += 1
        self.step[k] = d
        self.max_abs = max(self.max_abs, d)
        self.max_rel = max(self.max_rel, d / run.scale[k])
