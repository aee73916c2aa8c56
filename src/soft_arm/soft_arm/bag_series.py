"""A recorded run's time series rebuilt from a bag, tolerant of everything a crash or a rogue
publisher leaves behind (used by `soft-arm report`).

The bag is read record by record with mcap's stream reader, so a file cut mid-record (a killed
recorder, a full disk) yields every message before the cut, and a bag without metadata.yaml is
read from its .mcap alone. Messages that cannot be decoded or that break the wire contract
(DESIGN.md 6: unknown or duplicate names, a value count that does not match the names, NaN/Inf,
a node outside the segment, a stamp off the run's time grid) are skipped and counted per kind,
never raised. What is missing is judged afterwards (soft_arm.completeness).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arm_interface import wire

#: two stamps closer than this are the same sample (s)
STAMP_MATCH_S = 1e-6


@dataclass
class BagSeries:
    """Time series rebuilt from a bag. T state samples, nodes 0..N (row 0: the base, no data)."""

    time: np.ndarray  #: (T,) s, the state stamps
    strain: np.ndarray  #: (T, N+1, 6); NaN where a segment's state is missing
    reference: np.ndarray  #: (T, N+1, 6); NaN where no reference covers the sample
    actuation: np.ndarray  #: (T, N+1, 6); the command answering each state (NaN: none)
    positions: np.ndarray  #: (T, N+1, 3) m from the backbone topic (NaN where not recorded)
    n_nodes: int
    n_segments: int
    diagnostics: list[dict]  #: key/value dicts of every /diagnostics status, in order
    description: dict | None  #: the arm description the simulator published, if any
    malformed_commands: int = 0  #: recorded commands that violate the wire contract
    #: per segment k: the stamps (ns) of its well-formed states / commands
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


class _Skips:
    def __init__(self) -> None:
        self.count: dict[str, int] = {}
        self.first: dict[str, str] = {}

    def add(self, kind: str, why: str) -> None:
        self.count[kind] = self.count.get(kind, 0) + 1
        self.first.setdefault(kind, why)


def _messages(bag: Path, skips: _Skips):
    """(topic, message) of every decodable message; returns (truncated reason, has_metadata)."""
    import yaml
    from rclpy.serialization import deserialize_message

    from cosserat_sim.ros.bag_writer import BagError, _bag_file, _scan, _Scan, message_class

    bag_dir, mcap_file = _bag_file(bag)
    has_metadata = True
    try:
        info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())
        has_metadata = isinstance(info, dict) and "rosbag2_bagfile_information" in info
    except (OSError, yaml.YAMLError):
        has_metadata = False
    scan = _Scan()
    classes: dict[int, tuple[str, type | None]] = {}
    for m in _scan(mcap_file, scan):
        entry = classes.get(m.channel_id)
        if entry is None:
            ch = scan.channels.get(m.channel_id)
            schema = scan.schemas.get(ch.schema_id) if ch is not None else None
            try:
                cls = message_class(schema.name) if schema is not None else None
            except BagError:
                cls = None
            entry = classes[m.channel_id] = (ch.topic if ch is not None else "?", cls)
        topic, cls = entry
        if cls is None:
            skips.add("undecodable", f"{topic}: unknown channel or message type")
            continue
        try:
            msg = deserialize_message(m.data, cls)
        except Exception as exc:  # noqa: BLE001 - any bad CDR is one skipped message
            skips.add("undecodable", f"{topic}: {type(exc).__name__}: {exc}")
            continue
        yield topic, msg
    truncated = "" if scan.complete else (scan.error or "no footer")
    return truncated, has_metadata


def _t_ns(stamp) -> int:
    return int(stamp.sec) * wire.NS_PER_S + int(stamp.nanosec)


def read_series(bag: Path, namespace: str = wire.DEFAULT_NAMESPACE) -> BagSeries:
    """Rebuild the run's time series from a rosbag2 MCAP bag directory (or its .mcap file).

    Raises BagError (cosserat_sim.ros.bag_writer) when the path is not a bag at all and
    ValueError when the bag holds no well-formed state; everything else is skipped and counted.
    """
    from arm_interface.ros_wire import unpack_command, unpack_reference, unpack_state

    ns = wire.normalize_namespace(namespace)
    skips = _Skips()
    raw_states, raw_commands, references = [], [], []
    backbone: dict[int, np.ndarray] = {}
    diagnostics: list[dict] = []
    description = None
    scenario = None
    segments: set[int] = set()
    it = _messages(Path(bag), skips)
    while True:
        try:
            topic, msg = next(it)
        except StopIteration as stop:
            truncated, has_metadata = stop.value
            break
        parsed = wire.parse_segment_topic(topic)
        try:
            if parsed is not None:
                topic_ns, k, kind = parsed
                if topic_ns != ns:
                    continue
                segments.add(k)
                if kind == "state":
                    _, nodes, strain, _ = unpack_state(msg)
                    raw_states.append((k, _t_ns(msg.header.stamp), np.asarray(nodes), strain))
                elif kind == "command":
                    nodes, _ = wire.name_layout(msg.name, wire.ACTUATION_COMPONENTS)
                    _, effort = unpack_command(msg, nodes)
                    raw_commands.append((k, _t_ns(msg.header.stamp), np.asarray(nodes), effort))
                else:
                    times, nodes, strain, _, _ = unpack_reference(msg)
                    references.append((np.asarray(nodes), times, strain))
            elif topic == wire.backbone_topic(ns):
                backbone[_t_ns(msg.header.stamp)] = np.array(
                    [[p.position.x, p.position.y, p.position.z, p.orientation.w,
                      p.orientation.x, p.orientation.y, p.orientation.z] for p in msg.poses],
                    dtype=float).reshape(-1, 7)
            elif topic == wire.DIAGNOSTICS_TOPIC:
                for st in msg.status:
                    d = {kv.key: kv.value for kv in st.values}
                    level = st.level
                    d.update(name=st.name, level=int.from_bytes(level, "little")
                             if isinstance(level, bytes) else int(level), message=st.message,
                             stamp=_t_ns(msg.header.stamp) / 1e9)
                    diagnostics.append(d)
            elif topic in (ns + "/description", ns + "/scenario"):
                d = json.loads(msg.data)
                if not isinstance(d, dict):
                    raise ValueError("not a JSON object")
                if topic.endswith("/scenario"):
                    scenario = d
                else:
                    description = d
        except (ValueError, TypeError, KeyError, AttributeError) as exc:  # WireError: ValueError
            kind = parsed[2] if parsed is not None else topic.rsplit("/", 1)[-1]
            skips.add(kind, f"{topic}: {exc}")
    grid = _Grid.of(description)
    n_segments = _positive_int(description, "n_segments") or (max(segments) if segments else 0)
    n_nodes = _positive_int(description, "n_nodes")

    def owned(k: int, nodes: np.ndarray) -> str:
        if n_segments and not 1 <= k <= n_segments:
            return f"segment {k} outside 1..{n_segments}"
        if n_nodes and n_segments:
            per = n_nodes // n_segments
            want = np.arange((k - 1) * per + 1, k * per + 1)
            if nodes.shape != want.shape or set(nodes.tolist()) != set(want.tolist()):
                return f"nodes {nodes.min()}..{nodes.max()} are not segment {k}'s {want[0]}..{want[-1]}"
        elif nodes.min() < 1:
            return "node 0 is the clamped base"
        return ""

    states: dict[int, dict[int, tuple]] = {}
    for k, t, nodes, strain in raw_states:
        why = owned(k, nodes) or grid.why_off(t)
        if why:
            skips.add("state", f"{wire.state_topic(k, ns)} at t = {t / 1e9:.9g} s: {why}")
        elif t in states.setdefault(k, {}):
            skips.add("duplicate_state", f"{wire.state_topic(k, ns)}: second state at "
                                         f"t = {t / 1e9:.9g} s (the first is kept)")
        else:
            states[k][t] = (nodes, strain)
    commands: dict[int, dict[int, tuple]] = {}
    for k, t, nodes, effort in raw_commands:
        why = owned(k, nodes) or grid.why_off(t)
        if why:
            skips.add("command", f"{wire.command_topic(k, ns)} at t = {t / 1e9:.9g} s: {why}")
        else:
            commands.setdefault(k, {}).setdefault(t, (nodes, effort))
    stamps = sorted({t for per in states.values() for t in per})
    if not stamps:
        cut = f" (the .mcap is cut off: {truncated})" if truncated else ""
        raise ValueError(f"no well-formed state message on {ns}/segment_<k>/state{cut}")
    if not n_nodes:
        n_nodes = int(max(int(n.max()) for per in states.values() for n, _ in per.values()))
    time = np.array(stamps, dtype=float) / 1e9
    T = len(time)
    row = {t: i for i, t in enumerate(stamps)}
    strain = np.full((T, n_nodes + 1, 6), np.nan)
    actuation = np.full((T, n_nodes + 1, 6), np.nan)
    reference = np.full((T, n_nodes + 1, 6), np.nan)
    positions = np.full((T, n_nodes + 1, 3), np.nan)
    quaternions = np.full((T, n_nodes + 1, 4), np.nan)
    for per in states.values():
        for t, (nodes, vals) in per.items():
            strain[row[t], nodes] = vals
    for per in commands.values():
        for t, (nodes, vals) in per.items():
            i = _match(time, t / 1e9)
            if i is not None:
                actuation[i, nodes] = vals
    for nodes, times, values in references:
        if nodes.max() > n_nodes or nodes.min() < 1:
            skips.add("reference", f"reference nodes {nodes.min()}..{nodes.max()} outside 1..{n_nodes}")
            continue
        inside = (time >= times[0] - STAMP_MATCH_S) & (time <= times[-1] + STAMP_MATCH_S)
        for col, j in enumerate(nodes):
            for c in range(6):
                reference[inside, j, c] = np.interp(time[inside], times, values[:, col, c])
    for t, p in backbone.items():
        i = _match(time, t / 1e9)
        if p.shape != (n_nodes + 1, 7):
            skips.add("backbone", f"{wire.backbone_topic(ns)}: {p.shape[0]} poses, expected "
                                  f"{n_nodes + 1}")
        elif i is not None:
            positions[i], quaternions[i] = p[:, :3], p[:, 3:]
    mass = []
    for d in diagnostics:
        try:
            m = float(d["total_mass_kg"])
        except (KeyError, TypeError, ValueError):
            continue
        if np.isfinite(m):
            mass.append(m)
    return BagSeries(
        time, strain, reference, actuation, positions, n_nodes, n_segments or len(segments),
        diagnostics, description, skips.count.get("command", 0),
        state_stamps={k: set(v) for k, v in states.items()},
        command_stamps={k: set(v) for k, v in commands.items()},
        skipped=dict(skips.count), first_skip=dict(skips.first), truncated=truncated,
        has_metadata=has_metadata, quaternions=quaternions,
        mass=np.array(mass) if mass else None, scenario=scenario)


def _positive_int(description: dict | None, key: str) -> int:
    try:
        value = int((description or {}).get(key, 0))
    except (TypeError, ValueError):
        return 0
    return value if value > 0 else 0


@dataclass(frozen=True)
class _Grid:
    """The run's sample times t_i = i dt, i = 0..n_steps, from the description (if any)."""

    dt_s: float = 0.0
    n_steps: int = 0

    @staticmethod
    def of(description: dict | None) -> "_Grid":
        try:
            dt = float((description or {}).get("dt", 0.0))
        except (TypeError, ValueError):
            dt = 0.0
        n = _positive_int(description, "n_steps")
        return _Grid(dt if np.isfinite(dt) and dt > 0 else 0.0, n)

    def index(self, t_ns: int) -> int | None:
        """i with |t - i dt| <= STAMP_MATCH_S, or None (also without a grid)."""
        if not self.dt_s:
            return None
        t = t_ns / 1e9
        i = int(round(t / self.dt_s))
        return i if abs(t - i * self.dt_s) <= STAMP_MATCH_S else None

    def why_off(self, t_ns: int) -> str:
        if not self.dt_s:
            return "" if t_ns >= 0 else "negative stamp"
        i = self.index(t_ns)
        if i is None:
            return f"stamp not on the run's time grid (dt = {self.dt_s} s)"
        if not 0 <= i <= (self.n_steps or i):
            return f"stamp outside the run (step {i} of 0..{self.n_steps})"
        return ""


def _match(time: np.ndarray, t: float) -> int | None:
    i = int(np.searchsorted(time, t))
    for k in (i - 1, i):
        if 0 <= k < len(time) and abs(time[k] - t) <= STAMP_MATCH_S:
            return k
    return None
