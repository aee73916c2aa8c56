"""The records of a bag, read one by one (soft_arm.bag_series builds the run's series from them).

Imports no ROS at import time (rclpy's deserializer is imported when a bag is read).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arm_interface import wire

#: two stamps closer than this are the same sample (s)
STAMP_MATCH_S = 1e-6


class Skips:
    """Messages skipped, per kind: how many, and why the first one was."""

    def __init__(self) -> None:
        self.count: dict[str, int] = {}
        self.first: dict[str, str] = {}

    def add(self, kind: str, why: str) -> None:
        self.count[kind] = self.count.get(kind, 0) + 1
        self.first.setdefault(kind, why)


def messages(bag: Path, skips: Skips):
    """(topic, message) of every decodable message; returns (truncated reason, has_metadata)."""
    it = recorded(bag, skips)
    while True:
        try:
            _, topic, msg = next(it)
        except StopIteration as stop:
            return stop.value
        yield topic, msg


def recorded(bag: Path, skips: Skips, topics: frozenset[str] | None = None):
    """(log time ns since the epoch, topic, message) of every decodable message, of ``topics``
    only when given (the others are not decoded); returns (truncated reason, has_metadata)."""
    import yaml
    from rclpy.serialization import deserialize_message

    from arm_interface.bag_writer import BagError, _bag_file, _Scan, _scan, message_class
    from arm_interface.config import parse_yaml

    bag_dir, mcap_file = _bag_file(bag)
    has_metadata = True
    try:
        info = parse_yaml((bag_dir / "metadata.yaml").read_text())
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
        if topics is not None and topic not in topics:
            continue
        if cls is None:
            skips.add("undecodable", f"{topic}: unknown channel or message type")
            continue
        try:
            msg = deserialize_message(m.data, cls)
        except Exception as exc:  # noqa: BLE001 - any bad CDR is one skipped message
            skips.add("undecodable", f"{topic}: {type(exc).__name__}: {exc}")
            continue
        yield m.log_time, topic, msg
    truncated = "" if scan.complete else (scan.error or "no footer")
    return truncated, has_metadata


def t_ns(stamp) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * wire.NS_PER_S + int(stamp.nanosec)


def positive_int(description: dict | None, key: str) -> int:
    """``description[key]`` as an integer > 0, else 0."""
    try:
        value = int((description or {}).get(key, 0))
    except (TypeError, ValueError):
        return 0
    return value if value > 0 else 0


@dataclass(frozen=True)
class Grid:
    """The run's sample times t_i = i dt, i = 0..n_steps, from the description (if any)."""

    dt_s: float = 0.0
    n_steps: int = 0

    @staticmethod
    def of(description: dict | None) -> "Grid":
        try:
            dt = float((description or {}).get("dt", 0.0))
        except (TypeError, ValueError):
            dt = 0.0
        n = positive_int(description, "n_steps")
        return Grid(dt if np.isfinite(dt) and dt > 0 else 0.0, n)

    def index(self, t_ns: int) -> int | None:
        """i with |t - i dt| <= STAMP_MATCH_S, or None (also without a grid)."""
        if not self.dt_s:
            return None
        t = t_ns / 1e9
        i = int(round(t / self.dt_s))
        return i if abs(t - i * self.dt_s) <= STAMP_MATCH_S else None

    def why_off(self, t_ns: int) -> str:
        """Why stamp t_ns (ns) is not one of the run's samples ('' if it is)."""
        if not self.dt_s:
            return "" if t_ns >= 0 else "negative stamp"
        i = self.index(t_ns)
        if i is None:
            return f"stamp not on the run's time grid (dt = {self.dt_s} s)"
        if not 0 <= i <= (self.n_steps or i):
            return f"stamp outside the run (step {i} of 0..{self.n_steps})"
        return ""


def match_time(time: np.ndarray, t: float) -> int | None:
    """Index of the sample of ``time`` (s, sorted) within STAMP_MATCH_S of t, or None."""
    i = int(np.searchsorted(time, t))
    for k in (i - 1, i):
        if 0 <= k < len(time) and abs(time[k] - t) <= STAMP_MATCH_S:
            return k
    return None
