"""`soft-arm report BAG`: metrics.json and figures computed from a recorded bag alone.

Works for a simulated run and for a run on real hardware alike: it reads only the wire contract's
topics (per-segment state, command and reference, the backbone poses and /diagnostics).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arm_interface import wire

from .metrics import nrmse, nrmse_by_segment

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


def _t(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def _duration(d) -> float:
    return d.sec + 1e-9 * d.nanosec


def _node_rows(names, components) -> tuple[np.ndarray, np.ndarray]:
    parsed = wire.parse_names(list(names), components)
    nodes = np.array([j for j, _ in parsed])
    comps = np.array([components.index(c) for _, c in parsed])
    return nodes, comps


def read_series(bag: Path, namespace: str = wire.DEFAULT_NAMESPACE) -> BagSeries:
    """Rebuild the run's time series from a rosbag2 MCAP bag directory."""
    from cosserat_sim.ros.bag_writer import read_bag

    states: dict[float, list] = {}
    commands: dict[float, list] = {}
    references: list = []
    backbone: dict[float, np.ndarray] = {}
    diagnostics: list[dict] = []
    description = None
    malformed = 0
    segments: set[int] = set()
    for record in read_bag(bag):
        topic, msg = record.topic, record.msg
        parsed = wire.parse_segment_topic(topic)
        if parsed is not None:
            ns, k, kind = parsed
            if ns != wire.normalize_namespace(namespace):
                continue
            segments.add(k)
            if kind == "state":
                nodes, comps = _node_rows(msg.name, wire.STRAIN_COMPONENTS)
                states.setdefault(_t(msg.header.stamp), []).append(
                    (nodes, comps, np.asarray(msg.position, dtype=float)))
            elif kind == "command":
                # the bag keeps commands as sent, bad ones included (the simulator rejected
                # those): count them, keep the well-formed ones
                effort = np.asarray(msg.effort, dtype=float)
                try:
                    nodes, comps = _node_rows(msg.name, wire.ACTUATION_COMPONENTS)
                except wire.WireError:
                    malformed += 1
                    continue
                if effort.shape != nodes.shape or not np.all(np.isfinite(effort)):
                    malformed += 1
                    continue
                commands.setdefault(_t(msg.header.stamp), []).append((nodes, comps, effort))
            else:
                nodes, comps = _node_rows(msg.joint_names, wire.STRAIN_COMPONENTS)
                t0 = _t(msg.header.stamp)
                times = np.array([t0 + _duration(p.time_from_start) for p in msg.points])
                values = np.array([np.asarray(p.positions, dtype=float) for p in msg.points])
                references.append((nodes, comps, times, values))
        elif topic == wire.backbone_topic(namespace):
            backbone[_t(msg.header.stamp)] = np.array(
                [[p.position.x, p.position.y, p.position.z] for p in msg.poses])
        elif topic == wire.DIAGNOSTICS_TOPIC:
            for st in msg.status:
                d = {kv.key: kv.value for kv in st.values}
                d.update(name=st.name, level=int.from_bytes(st.level, "little")
                         if isinstance(st.level, bytes) else int(st.level), message=st.message,
                         stamp=_t(msg.header.stamp))
                diagnostics.append(d)
        elif topic == normalize(namespace) + "/description":
            description = json.loads(msg.data)
    if not states:
        raise ValueError(f"{bag}: no state messages on {namespace}/segment_<k>/state")
    n_nodes = int(max(int(n.max()) for v in states.values() for n, _, _ in v))
    time = np.array(sorted(states))
    T = len(time)
    index = {t: i for i, t in enumerate(time)}
    strain = np.full((T, n_nodes + 1, 6), np.nan)
    actuation = np.full((T, n_nodes + 1, 6), np.nan)
    reference = np.full((T, n_nodes + 1, 6), np.nan)
    positions = np.full((T, n_nodes + 1, 3), np.nan)
    for t, items in states.items():
        for nodes, comps, vals in items:
            strain[index[t], nodes, comps] = vals
    for t, items in commands.items():
        i = _match(time, t)
        if i is not None:
            for nodes, comps, vals in items:
                actuation[i, nodes, comps] = vals
    for nodes, comps, times, values in references:
        for col, (j, c) in enumerate(zip(nodes, comps)):
            inside = (time >= times[0] - STAMP_MATCH_S) & (time <= times[-1] + STAMP_MATCH_S)
            reference[inside, j, c] = np.interp(time[inside], times, values[:, col])
    for t, p in backbone.items():
        i = _match(time, t)
        if i is not None and p.shape[0] == n_nodes + 1:
            positions[i] = p
    return BagSeries(time, strain, reference, actuation, positions, n_nodes,
                     len(segments), diagnostics, description, malformed)


def normalize(ns: str) -> str:
    return wire.normalize_namespace(ns)


def _match(time: np.ndarray, t: float) -> int | None:
    i = int(np.searchsorted(time, t))
    for k in (i - 1, i):
        if 0 <= k < len(time) and abs(time[k] - t) <= STAMP_MATCH_S:
            return k
    return None


def metrics_from_series(series: BagSeries) -> dict:
    """metrics.json content from a bag: NRMSE over the samples where state and reference exist."""
    nodes = np.arange(1, series.n_nodes + 1)
    ok = np.isfinite(series.strain[:, 1:]).all(axis=(1, 2)) & \
        np.isfinite(series.reference[:, 1:]).all(axis=(1, 2))
    ok[0] = False  # t_0 is the initial condition, as in the in-process metrics
    if not ok.any():
        raise ValueError("the bag has no sample with both a full state and a reference")
    s, r = series.strain[ok][:, 1:], series.reference[ok][:, 1:]
    per_segment = series.n_nodes // max(series.n_segments, 1)
    per = nrmse(s, r, nodes)
    seg = nrmse_by_segment(s, r, nodes, lambda j: (j - 1) // per_segment + 1)
    missing_commands = int(np.isnan(series.actuation[1:, 1:, 0]).any(axis=1).sum())
    errors = [d for d in series.diagnostics if d.get("level", 0) >= 2]
    last = series.diagnostics[-1] if series.diagnostics else {}
    return {
        "nrmse_percent": {c: v.mean_percent for c, v in per.items()},
        "nrmse_percent_per_node": {c: v.as_dict()["per_node_percent"] for c, v in per.items()},
        "nrmse_percent_per_segment": {str(k): v for k, v in seg.items()},
        "samples": int(ok.sum()),
        "t_start_s": float(series.time[0]),
        "t_end_s": float(series.time[-1]),
        "samples_without_full_command": missing_commands,
        "malformed_commands_recorded": series.malformed_commands,
        "stopped_with_error": errors[-1] if errors else None,
        "last_diagnostics": last,
        "description": series.description,
    }


def write_report(bag: Path, out_dir: Path, namespace: str = wire.DEFAULT_NAMESPACE,
                 figures: bool = True) -> dict:
    """Write metrics.json (and figures) for a bag into out_dir; returns the metrics."""
    from arm_interface.config import load_arm

    series = read_series(Path(bag), namespace)
    metrics = metrics_from_series(series)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if figures:
        from .figures import write_figures

        desc = series.description or {}
        arm = load_arm(desc.get("arm", "hydrogel")).replace(
            n_nodes=series.n_nodes, n_segments=series.n_segments,
            actuation_model=desc.get("actuation_model", "active_stress"))
        act = np.nan_to_num(series.actuation)
        write_figures(series.time, series.strain, series.reference, act, series.positions, arm,
                      desc.get("scenario", _guess_scenario(metrics)), out_dir)
    return metrics


def _guess_scenario(metrics: dict) -> str:
    comps = set(metrics["nrmse_percent"])
    for name, tracked in (("bending", {"ux", "uy"}), ("torsion", {"uz"}), ("shear", {"vx", "vy"}),
                          ("extension", {"vz"})):
        if tracked <= comps:
            return name
    return "bending"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="soft-arm report", description=__doc__)
    p.add_argument("bag", type=Path, help="rosbag2 directory (metadata.yaml + .mcap)")
    p.add_argument("--out", type=Path, default=None, help="default: <bag>/../report")
    p.add_argument("--namespace", default=wire.DEFAULT_NAMESPACE)
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    out = args.out or args.bag.parent / "report"
    m = write_report(args.bag, out, args.namespace, figures=not args.no_figures)
    print(json.dumps({"nrmse_percent": m["nrmse_percent"], "samples": m["samples"],
                      "stopped_with_error": m["stopped_with_error"]}, indent=2))
    print(f"wrote {out}/metrics.json")
    return 0
