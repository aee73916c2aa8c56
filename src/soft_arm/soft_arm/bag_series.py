"""A recorded run's time series rebuilt from a bag, tolerant of everything a crash or a rogue
publisher leaves behind (used by `soft-arm report`).

The bag is read record by record with mcap's stream reader (soft_arm.bag_records), so a file cut
mid-record (a killed recorder, a full disk) yields every message before the cut, and a bag
without metadata.yaml is read from its .mcap alone. Messages that cannot be decoded or that break
the wire contract (DESIGN.md 6: unknown or duplicate names, a value count that does not match the
names, NaN/Inf, a channel outside the segment, overlapping channels, a stamp off the run's time
grid) are skipped and counted per kind, never raised. What is missing is judged afterwards
(soft_arm.completeness).

States are read in every form docs/hardware_driver.md section 2 allows (``ros_wire.
unpack_measurement``): full sensing (``"<j>/vx"`` for every node of the segment), sparse sensing
(channels ``"<first>-<last>/vx"``, the mean strain over nodes first..last, and point channels
``"<j>/vx"``), an empty ``velocity`` (no strain rates), and gaps (a lockstep sample the sensor
lost: the stamp with no names). Every sensed channel is kept as it came (``channel_strain``);
``strain`` holds node values only where a node was sensed on its own (a point channel): a mean
over several nodes is never spread onto them, and a gap is never interpolated.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_interface import wire

from .bag_records import STAMP_MATCH_S, Grid, Skips, match_time, messages, positive_int, t_ns

__all__ = ["BagSeries", "STAMP_MATCH_S", "channel_name", "read_series"]

#: a sensed channel: (segment, first node, last node); first == last is a point sensor
Channel = tuple[int, int, int]


def channel_name(first: int, last: int) -> str:
    """Wire name stem of a channel: ``"j"`` for a point, ``"first-last"`` for a mean."""
    return str(first) if first == last else f"{first}-{last}"


@dataclass
class BagSeries:
    """Time series rebuilt from a bag. T state samples, nodes 0..N (row 0: the base, no data)."""

    time: np.ndarray  #: (T,) s, the state stamps (gaps included)
    #: (T, N+1, 6) strain (1, rad/m) of every node sensed on its own (a point channel); NaN where
    #: a segment's state is missing, where it is a gap, and at nodes sensed only within a mean
    strain: np.ndarray
    reference: np.ndarray  #: (T, N+1, 6); NaN where no reference covers the sample
    actuation: np.ndarray  #: (T, N+1, 6); the command answering each state (NaN: none)
    positions: np.ndarray  #: (T, N+1, 3) m from the backbone topic (NaN where not recorded)
    n_nodes: int
    n_segments: int
    diagnostics: list[dict]  #: key/value dicts of every /diagnostics status, in order
    description: dict | None  #: the arm description the simulator published, if any
    malformed_commands: int = 0  #: recorded commands that violate the wire contract
    #: per segment k: the stamps (ns) of its well-formed states (gaps included) / commands
    state_stamps: dict[int, set[int]] = field(default_factory=dict)
    command_stamps: dict[int, set[int]] = field(default_factory=dict)
    #: kind ("state", "command", "reference", "backbone", "description", "undecodable",
    #: "duplicate_state") -> number of messages skipped
    skipped: dict[str, int] = field(default_factory=dict)
    first_skip: dict[str, str] = field(default_factory=dict)  #: kind -> why the first was skipped
    truncated: str = ""  #: why reading stopped before the file's footer ('' = complete file)
    has_metadata: bool = True  #: metadata.yaml present and readable
    #: (T, N+1, 4) backbone orientations (w, x, y, z), NaN where not recorded
    quaternions: np.ndarray | None = None
    #: (M,) kg: the plant's total mass in every /diagnostics status that carried it
    mass: np.ndarray | None = None
    #: the reference node's ``<ns>/scenario`` JSON (what the reference is), if recorded
    scenario: dict | None = None
    #: every channel any state carried, (segment, first, last) in increasing node order
    channels: tuple[Channel, ...] = ()
    #: (T, C, 6) each channel's measured strain (1, rad/m; a mean over its nodes); NaN where the
    #: channel has no sample (a gap, a lost state, a state without that channel)
    channel_strain: np.ndarray | None = None
    #: per segment k: stamps (ns) of its gaps (a state with the stamp and no channels)
    gap_stamps: dict[int, set[int]] = field(default_factory=dict)
    #: well-formed states that are not the full point layout of their segment (gaps excluded)
    sparse_states: int = 0
    states_without_rates: int = 0  #: well-formed states (gaps excluded) with an empty velocity
    states_with_rates: int = 0  #: ... with a strain rate for every channel
    #: the reference node's ``<ns>/goal_status`` JSON objects, in the order recorded
    goal_statuses: list[dict] = field(default_factory=list)

    @property
    def full_sensing(self) -> bool:
        """Every state is the full point layout of its segment and none is a gap: ``strain``
        holds the whole state and node-by-node metrics apply."""
        return self.sparse_states == 0 and not any(self.gap_stamps.values())

    def gaps_per_segment(self) -> dict[int, int]:
        """Segment -> its gaps (samples the sensor lost: stamp recorded, no channels)."""
        return {k: len(self.gap_stamps.get(k, ())) for k in range(1, self.n_segments + 1)}

    def channel_names(self) -> dict[int, list[str]]:
        """Segment -> the names (``"j"``, ``"first-last"``) of the channels it sensed."""
        out: dict[int, list[str]] = {k: [] for k in range(1, self.n_segments + 1)}
        for k, a, b in self.channels:
            out.setdefault(k, []).append(channel_name(a, b))
        return out


def _layout_problem(k: int, spans, n_nodes: int, n_segments: int) -> str:
    """Why channels ``spans`` (sorted (first, last)) cannot be segment k's ('' if they can)."""
    if n_segments and not 1 <= k <= n_segments:
        return f"segment {k} outside 1..{n_segments}"
    if not spans:
        return ""  # a gap
    if spans[0][0] < 1:
        return "node 0 is the clamped base"
    for (a, b), (c, d) in zip(spans, spans[1:]):
        if c <= b:
            return f"channels {channel_name(a, b)} and {channel_name(c, d)} overlap"
    if n_nodes and n_segments:
        per = n_nodes // n_segments
        lo, hi = (k - 1) * per + 1, k * per
        if spans[0][0] < lo or spans[-1][1] > hi:
            return (f"channels over nodes {spans[0][0]}..{spans[-1][1]} are not within segment "
                    f"{k}'s {lo}..{hi}")
    return ""


def _command_problem(k: int, nodes: np.ndarray, n_nodes: int, n_segments: int) -> str:
    """Why a command over ``nodes`` cannot be segment k's ('' if it can): all its nodes."""
    if n_segments and not 1 <= k <= n_segments:
        return f"segment {k} outside 1..{n_segments}"
    if n_nodes and n_segments:
        per = n_nodes // n_segments
        want = np.arange((k - 1) * per + 1, k * per + 1)
        if nodes.shape != want.shape or set(nodes.tolist()) != set(want.tolist()):
            return (f"nodes {nodes.min()}..{nodes.max()} are not segment {k}'s "
                    f"{want[0]}..{want[-1]}")
    elif nodes.min() < 1:
        return "node 0 is the clamped base"
    return ""


def _decode(bag: Path, ns: str, skips: Skips):
    """Every message of the bag sorted by kind (decoded, not yet checked against the run)."""
    from arm_interface.ros_wire import unpack_command, unpack_measurement, unpack_reference

    raw = {"states": [], "commands": [], "references": [], "backbone": {}, "diagnostics": [],
           "description": None, "scenario": None, "segments": set(), "goal_statuses": []}
    it = messages(Path(bag), skips)
    while True:
        try:
            topic, msg = next(it)
        except StopIteration as stop:
            raw["truncated"], raw["has_metadata"] = stop.value
            return raw
        parsed = wire.parse_segment_topic(topic)
        try:
            if parsed is not None:
                topic_ns, k, kind = parsed
                if topic_ns != ns:
                    continue
                raw["segments"].add(k)
                if kind == "state":
                    _, spans, strain, rate = unpack_measurement(msg)
                    raw["states"].append((k, t_ns(msg.header.stamp), spans, strain,
                                          rate is not None))
                elif kind == "command":
                    nodes, _ = wire.name_layout(msg.name, wire.ACTUATION_COMPONENTS)
                    _, effort = unpack_command(msg, nodes)
                    raw["commands"].append((k, t_ns(msg.header.stamp), np.asarray(nodes), effort))
                else:
                    times, nodes, strain, _, _ = unpack_reference(msg)
                    raw["references"].append((np.asarray(nodes), times, strain))
            elif topic == wire.backbone_topic(ns):
                raw["backbone"][t_ns(msg.header.stamp)] = np.array(
                    [[p.position.x, p.position.y, p.position.z, p.orientation.w,
                      p.orientation.x, p.orientation.y, p.orientation.z] for p in msg.poses],
                    dtype=float).reshape(-1, 7)
            elif topic == wire.DIAGNOSTICS_TOPIC:
                for st in msg.status:
                    d = {kv.key: kv.value for kv in st.values}
                    level = st.level
                    d.update(name=st.name, level=int.from_bytes(level, "little")
                             if isinstance(level, bytes) else int(level), message=st.message,
                             stamp=t_ns(msg.header.stamp) / 1e9)
                    raw["diagnostics"].append(d)
            elif topic in (ns + "/description", ns + "/scenario"):
                d = json.loads(msg.data)
                if not isinstance(d, dict):
                    raise ValueError("not a JSON object")
                d.pop("auth", None)  # the run's signature (arm_interface.command_auth)
                raw["scenario" if topic.endswith("/scenario") else "description"] = d
            elif topic == wire.goal_status_topic(ns):
                d = json.loads(msg.data)
                if not isinstance(d, dict):
                    raise ValueError("not a JSON object")
                d.pop("auth", None)
                raw["goal_statuses"].append(d)
        except (ValueError, TypeError, KeyError, AttributeError) as exc:  # WireError: ValueError
            kind = parsed[2] if parsed is not None else topic.rsplit("/", 1)[-1]
            skips.add(kind, f"{topic}: {exc}")


def read_series(bag: Path, namespace: str = wire.DEFAULT_NAMESPACE) -> BagSeries:
    """Rebuild the run's time series from a rosbag2 MCAP bag directory (or its .mcap file).

    Raises BagError (arm_interface.bag_writer) when the path is not a bag at all and
    ValueError when the bag holds no well-formed state with a sensed channel; everything else is
    skipped and counted.
    """
    ns = wire.normalize_namespace(namespace)
    skips = Skips()
    raw = _decode(Path(bag), ns, skips)
    description, truncated = raw["description"], raw["truncated"]
    grid = Grid.of(description)
    n_segments = positive_int(description, "n_segments") or max(raw["segments"], default=0)
    n_nodes = positive_int(description, "n_nodes")

    states: dict[int, dict[int, tuple]] = {}
    for k, t, spans, strain, has_rate in raw["states"]:
        why = _layout_problem(k, spans, n_nodes, n_segments) or grid.why_off(t)
        if why:
            skips.add("state", f"{wire.state_topic(k, ns)} at t = {t / 1e9:.9g} s: {why}")
        elif t in states.setdefault(k, {}):
            skips.add("duplicate_state", f"{wire.state_topic(k, ns)}: second state at "
                                         f"t = {t / 1e9:.9g} s (the first is kept)")
        else:
            states[k][t] = (spans, strain, has_rate)
    commands: dict[int, dict[int, tuple]] = {}
    for k, t, nodes, effort in raw["commands"]:
        why = _command_problem(k, nodes, n_nodes, n_segments) or grid.why_off(t)
        if why:
            skips.add("command", f"{wire.command_topic(k, ns)} at t = {t / 1e9:.9g} s: {why}")
        else:
            commands.setdefault(k, {}).setdefault(t, (nodes, effort))
    sensed = [(k, t, v) for k, per in states.items() for t, v in per.items() if v[0]]
    if not sensed:
        cut = f" (the .mcap is cut off: {truncated})" if truncated else ""
        gaps = " (every recorded state is a gap: no channel sensed)" if states else ""
        raise ValueError(f"no well-formed state message on {ns}/segment_<k>/state{cut}{gaps}")
    if not n_nodes:
        n_nodes = int(max(spans[-1][1] for _, _, (spans, _, _) in sensed))
    n_segments = n_segments or len(raw["segments"])
    stamps = sorted({t for per in states.values() for t in per})
    time = np.array(stamps, dtype=float) / 1e9
    T = len(time)
    row = {t: i for i, t in enumerate(stamps)}
    channels = tuple(sorted({(k, a, b) for k, _, (spans, _, _) in sensed for a, b in spans},
                            key=lambda c: (c[1], c[2], c[0])))
    column = {c: i for i, c in enumerate(channels)}
    channel_strain = np.full((T, len(channels), 6), np.nan)
    strain = np.full((T, n_nodes + 1, 6), np.nan)
    per = n_nodes // max(n_segments, 1)
    full_layout = {k: tuple((j, j) for j in range((k - 1) * per + 1, k * per + 1))
                   for k in range(1, n_segments + 1)}
    sparse = with_rates = 0
    for k, t, (spans, values, has_rate) in sensed:
        for (a, b), x in zip(spans, values):
            channel_strain[row[t], column[(k, a, b)]] = x
            if a == b:
                strain[row[t], a] = x
        sparse += spans != full_layout.get(k)
        with_rates += has_rate
    actuation = np.full((T, n_nodes + 1, 6), np.nan)
    for per_segment in commands.values():
        for t, (nodes, vals) in per_segment.items():
            i = match_time(time, t / 1e9)
            if i is not None:
                actuation[i, nodes] = vals
    reference = _reference(raw["references"], time, n_nodes, skips)
    positions, quaternions = _backbone(raw["backbone"], time, n_nodes, ns, skips)
    mass = []
    for d in raw["diagnostics"]:
        try:
            m = float(d["total_mass_kg"])
        except (KeyError, TypeError, ValueError):
            continue
        if np.isfinite(m):
            mass.append(m)
    return BagSeries(
        time, strain, reference, actuation, positions, n_nodes, n_segments,
        raw["diagnostics"], description, skips.count.get("command", 0),
        state_stamps={k: set(v) for k, v in states.items()},
        command_stamps={k: set(v) for k, v in commands.items()},
        skipped=dict(skips.count), first_skip=dict(skips.first), truncated=truncated,
        has_metadata=raw["has_metadata"], quaternions=quaternions,
        mass=np.array(mass) if mass else None, scenario=raw["scenario"],
        channels=channels, channel_strain=channel_strain,
        gap_stamps={k: {t for t, v in per_segment.items() if not v[0]}
                    for k, per_segment in states.items()},
        sparse_states=int(sparse), states_without_rates=len(sensed) - int(with_rates),
        states_with_rates=int(with_rates), goal_statuses=raw["goal_statuses"])


def _reference(references, time: np.ndarray, n_nodes: int, skips: Skips) -> np.ndarray:
    """(T, N+1, 6) the recorded reference at the state stamps (linear between its samples)."""
    reference = np.full((len(time), n_nodes + 1, 6), np.nan)
    for nodes, times, values in references:
        if nodes.max() > n_nodes or nodes.min() < 1:
            skips.add("reference", f"reference nodes {nodes.min()}..{nodes.max()} outside "
                                   f"1..{n_nodes}")
            continue
        inside = (time >= times[0] - STAMP_MATCH_S) & (time <= times[-1] + STAMP_MATCH_S)
        for col, j in enumerate(nodes):
            for c in range(6):
                reference[inside, j, c] = np.interp(time[inside], times, values[:, col, c])
    return reference


def _backbone(backbone: dict, time: np.ndarray, n_nodes: int, ns: str, skips: Skips):
    """(positions (T, N+1, 3) m, quaternions (T, N+1, 4)) at the state stamps, NaN where the
    backbone was not recorded."""
    positions = np.full((len(time), n_nodes + 1, 3), np.nan)
    quaternions = np.full((len(time), n_nodes + 1, 4), np.nan)
    for t, p in backbone.items():
        i = match_time(time, t / 1e9)
        if p.shape != (n_nodes + 1, 7):
            skips.add("backbone", f"{wire.backbone_topic(ns)}: {p.shape[0]} poses, expected "
                                  f"{n_nodes + 1}")
        elif i is not None:
            positions[i], quaternions[i] = p[:, :3], p[:, 3:]
    return positions, quaternions
