"""Trajectory files: keyframes in time of the strain field, minimum-jerk in between.

A file (YAML or CSV; config/trajectories/wave.yaml documents the format in its comments) lists
keyframes (t_i, x_i) per segment or per node; any subset of [vx vy vz ux uy uz] (1, 1/m), the
components not given undeformed (v* = (0, 0, 1), u* = 0). Between two keyframes the strain follows
the rest-to-rest quintic x_i + (x_{i+1} - x_i) r(tau), r = 10 tau^3 - 15 tau^4 + 6 tau^5, the
minimum-jerk path with zero rate and acceleration at each keyframe; so the reference is C2 in time
and its rates and accelerations are analytic. A trajectory starts at rest at t = 0 (an implicit
undeformed keyframe there, unless the file's first keyframe is at t = 0 and undeformed itself)
and holds its last keyframe until ``duration``.

In arc length the field is piecewise constant: interval ((j-1) ds, j ds] carries node j's values
(as the plant's interval j does), so per-segment values are constant across a segment's nodes.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from arm_interface.description import ArmDescription

from .kinematics import UNDEFORMED
from .sources import SegmentSource

COMPONENTS: tuple[str, ...] = ("vx", "vy", "vz", "ux", "uy", "uz")
LAYOUTS: tuple[str, ...] = ("segment", "node")


class TrajectoryError(ValueError):
    """A trajectory file that cannot be followed; one line naming the keyframe and the field."""


class TrajectorySource(SegmentSource):
    """Keyframes times (K,) s (increasing, from 0) and strains (K, N+1, 6) at nodes 0..N.

    ``source`` is the file it came from (for the description), ``layout`` "segment" or "node".
    """

    name = "trajectory"
    ramp_time = 0.0

    def __init__(self, arm: ArmDescription, times, strains, duration: float | None = None,
                 source: str | None = None, layout: str = "segment") -> None:
        self.arm = arm
        self.times = np.array(times, dtype=float)
        self.strains = np.array(strains, dtype=float)
        self.times.setflags(write=False)
        self.strains.setflags(write=False)
        if self.times.ndim != 1 or self.times.size < 1 or np.any(np.diff(self.times) <= 0):
            raise TrajectoryError("keyframe times must be increasing")
        if self.strains.shape != (self.times.size, arm.n_nodes + 1, 6):
            raise TrajectoryError(f"keyframe strains must be ({self.times.size}, "
                                  f"{arm.n_nodes + 1}, 6), got {self.strains.shape}")
        self.duration = float(self.times[-1] if duration is None else duration)
        self.source, self.layout = source, layout

    def evaluate(self, times, nodes):
        """Strain, rate, acceleration (T, n, 6) at times (T,) s and nodes (n,) (scalar: (n, 6))."""
        k = np.atleast_1d(np.asarray(nodes)).astype(int)
        if k.ndim != 1 or k.size == 0 or np.any(k < 0) or np.any(k > self.arm.n_nodes):
            raise ValueError(f"nodes must be a non-empty 1-D array in 0..{self.arm.n_nodes}")
        t = np.asarray(times, dtype=float)
        if t.ndim > 1 or not np.all(np.isfinite(t)):
            raise ValueError("times must be a finite scalar or 1-D array, s")
        tt = np.atleast_1d(t)
        key = self.strains[:, k]
        i = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, self.times.size - 1)
        j = np.minimum(i + 1, self.times.size - 1)
        span = np.where(j > i, self.times[j] - self.times[i], 1.0)
        tau = np.clip((tt - self.times[i]) / span, 0.0, 1.0)
        tau = np.where(j > i, tau, 0.0)[:, None, None]
        inside = ((tau > 0.0) & (tau < 1.0))
        r = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        r1 = np.where(inside, 30.0 * tau**2 * (1.0 - tau) ** 2, 0.0) / span[:, None, None]
        r2 = np.where(inside, 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau),
                      0.0) / span[:, None, None] ** 2
        d = key[j] - key[i]
        x, xt, xtt = key[i] + r * d, r1 * d, r2 * d
        if t.ndim == 0:
            return x[0], xt[0], xtt[0]
        return x, xt, xtt

    def strain_field(self, t, s) -> np.ndarray:
        """The strain at arc lengths s (M,) m: (M, 6) or (T, M, 6) (module docstring)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        length = self.arm.length
        if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < -1e-12 * length) \
                or np.any(s > length * (1 + 1e-12)):
            raise ValueError(f"s must be a 1-D array in [0, L = {length}] m")
        k = np.clip(np.ceil(s / self.arm.ds - 1e-9), 1, self.arm.n_nodes).astype(int)
        strain, _, _ = self.evaluate(t, k)
        return strain

    def without_ramp(self) -> "TrajectorySource":
        return self

    def description(self) -> dict:
        return {"kind": "trajectory", "source": self.source, "layout": self.layout,
                "duration": self.duration, "times": self.times.tolist(),
                "strains": self.strains.tolist()}

    @classmethod
    def from_description(cls, description: dict, arm: ArmDescription) -> "TrajectorySource":
        return cls(arm, description["times"], description["strains"],
                   float(description["duration"]), description.get("source"),
                   description.get("layout", "segment"))


# ---- files ----------------------------------------------------------------------------------
def load_trajectory(path, arm: ArmDescription) -> TrajectorySource:
    """The trajectory in a YAML (.yaml/.yml) or CSV (.csv) file, checked against ``arm``'s
    limits; raises TrajectoryError (one line: file, keyframe index and time, field)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise TrajectoryError(f"{path}: cannot read: {error.strerror or error}") from None
    try:
        if path.suffix.lower() == ".csv":
            layout, keyframes, duration = _read_csv(text, arm)
        else:
            layout, keyframes, duration = _read_yaml(text, arm)
        times, strains = _assemble(keyframes, arm, layout)
        if duration is not None and not (math.isfinite(duration) and duration >= times[-1]):
            raise TrajectoryError(f"duration: must be a number >= the last keyframe's time "
                                  f"{times[-1]} s, got {duration}")
    except TrajectoryError as error:
        raise TrajectoryError(f"{path}: {error}") from None
    return TrajectorySource(arm, times, strains, duration, str(path), layout)


def _where(index: int, t) -> str:
    return f"keyframe {index} (t = {t:g} s)"


def _values(raw, count: int, where: str, name: str) -> np.ndarray:
    """A component's values: one number for every segment/node, or a list of ``count``."""
    if isinstance(raw, bool):
        raise TrajectoryError(f"{where}: field {name}: expected a number or a list of {count}")
    if isinstance(raw, (int, float)):
        values = np.full(count, float(raw))
    elif isinstance(raw, (list, tuple)) and len(raw) == count and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw):
        values = np.array(raw, dtype=float)
    else:
        raise TrajectoryError(f"{where}: field {name}: expected a number or a list of {count} "
                              f"numbers, got {raw!r}")
    if not np.all(np.isfinite(values)):
        raise TrajectoryError(f"{where}: field {name}: NaN or infinite value")
    return values


def _read_yaml(text: str, arm: ArmDescription):
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as error:
        line = getattr(getattr(error, "problem_mark", None), "line", None)
        raise TrajectoryError(f"not valid YAML{'' if line is None else f' (line {line + 1})'}"
                              ) from None
    if not isinstance(doc, dict):
        raise TrajectoryError("expected a mapping with 'keyframes' (and 'per', 'duration')")
    unknown = sorted(set(doc) - {"per", "keyframes", "duration", "description"})
    if unknown:
        raise TrajectoryError(f"unknown top-level field(s) {unknown}; valid: per, keyframes, "
                              f"duration, description")
    layout = doc.get("per", "segment")
    if layout not in LAYOUTS:
        raise TrajectoryError(f"field per: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    frames = doc.get("keyframes")
    if not isinstance(frames, list) or not frames:
        raise TrajectoryError("field keyframes: missing or empty (a list of {t: s, <component>: "
                              "values})")
    count = arm.n_segments if layout == "segment" else arm.n_nodes
    keyframes = []
    for index, frame in enumerate(frames):
        if not isinstance(frame, dict) or "t" not in frame:
            raise TrajectoryError(f"keyframe {index}: field t: missing (each keyframe is a "
                                  f"mapping with t in s)")
        t = frame["t"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise TrajectoryError(f"keyframe {index}: field t: expected a finite number (s), "
                                  f"got {t!r}")
        where = _where(index, t)
        values = {}
        for name, raw in frame.items():
            if name == "t":
                continue
            if name not in COMPONENTS:
                raise TrajectoryError(f"{where}: field {name}: unknown component; valid: "
                                      f"{', '.join(COMPONENTS)}")
            values[name] = _values(raw, count, where, name)
        keyframes.append((float(t), values))
    duration = doc.get("duration")
    if duration is not None and (isinstance(duration, bool)
                                 or not isinstance(duration, (int, float))):
        raise TrajectoryError(f"field duration: expected a number (s), got {duration!r}")
    return layout, keyframes, None if duration is None else float(duration)


def _read_csv(text: str, arm: ArmDescription):
    rows = [r for r in csv.reader(line for line in text.splitlines()
                                  if line.strip() and not line.lstrip().startswith("#"))]
    if not rows:
        raise TrajectoryError("empty CSV (expected a header t,segment|node,<components>)")
    header = [h.strip() for h in rows[0]]
    if len(header) < 2 or header[0] != "t" or header[1] not in LAYOUTS:
        raise TrajectoryError(f"header: expected t,segment|node,<components>, got {header}")
    layout, names = header[1], header[2:]
    for name in names:
        if name not in COMPONENTS:
            raise TrajectoryError(f"header: field {name}: unknown component; valid: "
                                  f"{', '.join(COMPONENTS)}")
    count = arm.n_segments if layout == "segment" else arm.n_nodes
    frames: dict[float, dict] = {}
    order: list[float] = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TrajectoryError(f"line {line}: expected {len(header)} fields, got {len(row)}")
        try:
            t = float(row[0])
            which = int(row[1])
            numbers = [float(v) for v in row[2:]]
        except ValueError:
            raise TrajectoryError(f"line {line}: not a number in {row}") from None
        if t not in frames:
            frames[t] = {name: np.full(count, np.nan) for name in names}
            order.append(t)
        index = order.index(t)
        if not 1 <= which <= count:
            raise TrajectoryError(f"{_where(index, t)}: field {layout}: {which} is not in "
                                  f"1..{count}")
        for name, value in zip(names, numbers):
            frames[t][name][which - 1] = value
    keyframes = []
    for index, t in enumerate(order):
        for name, values in frames[t].items():
            missing = np.flatnonzero(np.isnan(values))
            if missing.size:
                raise TrajectoryError(f"{_where(index, t)}: field {name}: missing or NaN for "
                                      f"{layout} {missing[0] + 1}")
            if not np.all(np.isfinite(values)):
                raise TrajectoryError(f"{_where(index, t)}: field {name}: infinite value")
        keyframes.append((t, frames[t]))
    return layout, keyframes, None


def _assemble(keyframes, arm: ArmDescription, layout: str):
    """Keyframe times (K,) and strains (K, N+1, 6) at nodes 0..N, with the rest at t = 0."""
    times, strains = [], []
    previous = None
    for index, (t, values) in enumerate(keyframes):
        where = _where(index, t)
        if t < 0:
            raise TrajectoryError(f"{where}: field t: must be >= 0 s")
        if previous is not None and t <= previous:
            raise TrajectoryError(f"{where}: field t: times must increase (previous keyframe at "
                                  f"{previous} s)")
        previous = t
        x = np.tile(UNDEFORMED, (arm.n_nodes + 1, 1))
        for name, v in values.items():
            c = COMPONENTS.index(name)
            if layout == "segment":
                per_node = np.repeat(v, arm.nodes_per_segment)
                x[1:1 + per_node.size, c] = per_node
                x[1 + per_node.size:, c] = v[-1]
            else:
                x[1:, c] = v
            x[0, c] = x[1, c]  # the base node by continuity, as the scenarios give it
        _check_keyframe(x, where, arm, layout)
        times.append(t)
        strains.append(x)
    if times[0] > 0:
        times.insert(0, 0.0)
        strains.insert(0, np.tile(UNDEFORMED, (arm.n_nodes + 1, 1)))
    elif np.any(strains[0] != UNDEFORMED):
        raise TrajectoryError(f"{_where(0, 0.0)}: a trajectory starts at rest: the keyframe at "
                              f"t = 0 must be undeformed (or start the first keyframe later)")
    return np.array(times), np.array(strains)


def _check_keyframe(x: np.ndarray, where: str, arm: ArmDescription, layout: str) -> None:
    """|v - v*| <= eps, |u| r0 <= eps (eps = arm.max_actuator_strain, r0 the node's undeformed
    radius: the per-component box behind the simulator's actuator limits), |v| > 0."""
    eps = float(arm.max_actuator_strain)
    radius = np.asarray(arm.radius(arm.arc_length(np.arange(1, arm.n_nodes + 1))), dtype=float)
    deviation = np.abs(x[1:, :3] - UNDEFORMED[:3])
    surface = np.abs(x[1:, 3:]) * radius[:, None]
    for c in range(6):
        column = deviation[:, c] if c < 3 else surface[:, c - 3]
        worst = int(np.argmax(column))
        if column[worst] > eps:
            what = "|v - v*|" if c < 3 else "|u| r0"
            raise TrajectoryError(
                f"{where}: field {COMPONENTS[c]}: {what} = {column[worst]:.4g} at "
                f"{_position(worst + 1, arm, layout)} exceeds the arm's max_actuator_strain "
                f"{eps:g}")
    stretch = np.linalg.norm(x[1:, :3], axis=1)
    if np.any(stretch <= 0):
        worst = int(np.argmin(stretch))
        raise TrajectoryError(f"{where}: field vz: |v| = 0 at {_position(worst + 1, arm, layout)}"
                              f" (a section of zero length)")


def _position(node: int, arm: ArmDescription, layout: str) -> str:
    if layout == "segment":
        return f"segment {arm.segment_of_node(node)}"
    return f"node {node}"
