"""Is a recorded run complete? Counts of a bag's states and commands against the run's n_steps.

A lockstep run of n_steps publishes, per segment k, the states at t_0 .. t_n (n_steps + 1) and
needs a command answering each of t_0 .. t_{n-1} (the answer to t_n comes after the run ended,
so it is not required). The run's n_steps, dt and segment count come from the description the
driver publishes (``<ns>/description``, JSON). A command may be missing for a reason the driver
saw: the simulator counts, per segment, the steps it took with zero actuation because no valid
command came (``zero_actuation_steps`` on /diagnostics: a failed or killed controller); up to that
many missing commands are the run's, not the recording's. In real time a sample the sensor model
dropped is never published (``sensor_dropped_samples``): up to that many missing states and
commands are the sensing's. Anything else missing was lost.

A *gap* (a lockstep sample the sensor lost: a state with the stamp and no channels,
docs/hardware_driver.md section 2) is a recorded state: the recording is complete, the sensing
was not. Gaps are counted apart, per state topic (``details["sensor_gaps"]``), never as missing.
Imports no ROS.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from arm_interface import wire

from .bag_records import Grid
from .bag_series import BagSeries


@dataclass
class Completeness:
    complete: bool
    problems: list[str]  #: one line each, what is missing or wrong
    details: dict = field(default_factory=dict)  #: JSON-able, for metrics.json


def _segment_counts(series: BagSeries, key: str) -> dict[int, int]:
    """Segment -> the simulator's last reported per-segment count ``key`` (absent: none known)."""
    out: dict[int, int] = {}
    for d in series.diagnostics:
        name = str(d.get("name", ""))
        prefix = "soft_arm/simulator/segment_"
        if name.startswith(prefix) and name[len(prefix):].isdigit():
            try:
                out[int(name[len(prefix):])] = int(d.get(key, 0))
            except (TypeError, ValueError):
                pass
    return out


def _zero_actuation_steps(series: BagSeries) -> dict[int, int]:
    return _segment_counts(series, "zero_actuation_steps")


def _missing(have: set[int], expected: range) -> tuple[int, int | None]:
    missing = [i for i in expected if i not in have]
    return len(missing), (missing[0] if missing else None)


def check(series: BagSeries, bag: str = "",
          namespace: str = wire.DEFAULT_NAMESPACE) -> Completeness:
    """What the bag lacks. ``complete`` is True only when nothing below is a problem."""
    problems: list[str] = []
    details: dict = {"truncated": series.truncated or None, "metadata_yaml": series.has_metadata,
                     "skipped_messages": dict(series.skipped), "topics": {},
                     "sensor_gaps": {wire.state_topic(k, namespace): n
                                     for k, n in series.gaps_per_segment().items()}}
    if series.truncated:
        problems.append(f"the .mcap is cut off ({series.truncated}); `soft-arm repair-bag {bag}` "
                        f"closes it")
    elif not series.has_metadata:
        problems.append(f"no readable metadata.yaml (ros2 bag cannot open the bag); "
                        f"`soft-arm repair-bag {bag}` writes it")
    grid = Grid.of(series.description)
    n_segments = series.n_segments
    if series.description is None or not grid.n_steps or not grid.dt_s:
        problems.append(f"no usable {wire.normalize_namespace(namespace)}/description (n_steps, "
                        f"dt): the state and command counts cannot be checked")
        return Completeness(False, problems, details)
    n = grid.n_steps
    details["n_steps"] = n
    zero_steps = _zero_actuation_steps(series)
    # real time: a sample the sensor dropped is never published, nor answered
    dropped = _segment_counts(series, "sensor_dropped_samples")
    groups: dict[tuple, list[int]] = {}  # (kind, recorded, expected, missing, zero, drops, first)
    for k in range(1, n_segments + 1):
        state_idx = {grid.index(t) for t in series.state_stamps.get(k, set())}
        command_idx = {grid.index(t) for t in series.command_stamps.get(k, set())}
        drops = dropped.get(k, 0)
        for kind, have, expected, zero in (
                ("state", state_idx, range(0, n + 1), 0),
                ("command", command_idx, range(0, n), zero_steps.get(k, 0))):
            count, first = _missing(have, expected)
            topic = f"{wire.segment_namespace(k, namespace)}/{kind}"
            details["topics"][topic] = {
                "expected": len(expected), "recorded": len(expected) - count, "missing": count,
                "explained_by_zero_actuation_steps": min(count, zero),
                "explained_by_sensor_drops": min(max(0, count - zero), drops),
                "first_missing_s": None if first is None else first * grid.dt_s}
            if count > zero + drops:
                key = (kind, len(expected) - count, len(expected), count, zero, drops, first)
                groups.setdefault(key, []).append(k)
    for (kind, recorded, expected, count, zero, drops, first), ks in groups.items():
        segs = str(ks[0]) if len(ks) == 1 else "{" + ",".join(map(str, ks)) + "}"
        reasons = ([f"{zero} explained by the simulator's zero-actuation steps"] if zero else []
                   ) + ([f"{drops} by the sensor model's real-time drops"] if drops else [])
        why = f" ({', '.join(reasons)})" if reasons else ""
        problems.append(f"{wire.normalize_namespace(namespace)}/segment_{segs}/{kind}: {recorded} "
                        f"of {expected} recorded, {count} missing{why}, the first at "
                        f"t = {first * grid.dt_s:.6g} s (step {first})")
    return Completeness(not problems, problems, details)


def summary(problems: list[str], limit: int = 4) -> str:
    """The problems on one line: the first ``limit`` of them and how many more."""
    shown = "; ".join(problems[:limit])
    more = len(problems) - limit
    return shown + (f"; and {more} more (see --allow-incomplete's metrics.json)" if more > 0
                    else "")
