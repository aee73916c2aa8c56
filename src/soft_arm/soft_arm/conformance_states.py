"""The checks of `soft-arm conformance` on each state's content (docs/hardware_driver.md
sections 2 and 12): its joint names form a channel list of its segment (joint_names), its values
match the names and are finite (values_finite), and it carries its segment's tag given a run key
(states_tagged). Each judges the states the harness received, as plain data. Imports no ROS.
"""
from __future__ import annotations

import re

import numpy as np

from arm_interface import wire


def tags_result(keyed: bool, states: dict) -> tuple[bool, str]:
    """(passed, one line) of the states_tagged check: with a run key (``keyed``) every state
    received (``states``: segment -> received states, each with ``tagged``: whether its tag
    verified under the segment's key) must carry its tag; without one nothing is checked."""
    if not keyed:
        return True, "not checked (--insecure: the driver was given no run key)"
    received = [(k, s) for k, v in states.items() for s in v]
    if not received:
        return False, "no state received"
    bad = [(k, s) for k, s in received if not s.tagged]
    if not bad:
        return True, f"{len(received)} states, each tagged with its segment's key"
    segments = sorted({k for k, _ in bad})
    k, first = bad[0]
    frame = first.frame_id if len(first.frame_id) <= 24 else first.frame_id[:24] + "..."
    return False, (f"states not tagged with the run key: {len(bad)} of {len(received)} (segments "
                   f"{','.join(map(str, segments))}; segment {k} at t = {first.stamp / 1e9:g} s: "
                   f"frame_id {frame!r})")


_CHANNEL_NAME = re.compile(r"^(0|[1-9][0-9]*)(?:-(0|[1-9][0-9]*))?/([a-z]+)$")


def state_layout_problem(names, nodes) -> str:
    """Why a state's joint names are not a channel list of a segment owning ``nodes`` (sorted
    global node indices), as one line; '' when they are (full or sparse sensing, or no names at
    all: a gap). Returns the first problem found."""
    names = list(names)
    if not names:
        return ""
    if len(names) % 6:
        return f"{len(names)} names: not 6 per channel"
    lo, hi = int(nodes[0]), int(nodes[-1])
    previous = None
    for i in range(0, len(names), 6):
        group = [str(n) for n in names[i:i + 6]]
        m = _CHANNEL_NAME.match(group[0])
        if m is None:
            return (f"name {group[0]!r} is not '<node>/<component>' or "
                    f"'<first>-<last>/<component>'")
        first = int(m.group(1))
        last = int(m.group(2)) if m.group(2) is not None else first
        stem = group[0].split("/")[0]
        if m.group(2) is not None and last <= first:
            return (f"channel {stem!r}: the last node must be after the first (a point sensor "
                    f"at node j is '<j>/vx')")
        expected = [f"{stem}/{c}" for c in wire.STRAIN_COMPONENTS]
        if group != expected:
            return f"channel {stem!r}: names {group}, expected {expected}"
        if first < lo or last > hi:
            return f"channel {stem!r} is outside the segment's nodes {lo}..{hi}"
        if previous is not None and first <= previous[1]:
            return (f"channel {stem!r} does not start after channel {previous[0]!r} ends "
                    f"(channels in increasing node order, not overlapping)")
        previous = (stem, last)
    return ""


def _layout_summary(layouts: dict[int, set[tuple]], nodes: dict[int, tuple]) -> str:
    """'full sensing' or e.g. 'sparse: segment 1 channels 1-5, 6-10; ...' of the layouts seen."""
    sparse = {k: v for k, v in layouts.items()
              if v != {tuple(f"{j}" for j in nodes[k])}}
    if not sparse:
        return "full sensing"
    k = min(sparse)
    shown = " | ".join(", ".join(layout) for layout in sorted(sparse[k]))
    return f"sparse sensing on {len(sparse)} segments (segment {k}: {shown})"


def check_names_and_values(h, states: dict, results: dict) -> None:
    """joint_names and values_finite over every state received (gaps allowed)."""
    bad_names, bad_values = [], []
    layouts: dict[int, set[tuple]] = {}
    gaps = with_rates = 0
    for k, received in states.items():
        for s in received:
            problem = state_layout_problem(s.names, h.nodes[k])
            if problem:
                bad_names.append(f"segment {k} at t = {s.stamp / 1e9:g} s: {problem}")
                break
            if s.names:
                layouts.setdefault(k, set()).add(tuple(n.split("/")[0] for n in s.names[::6]))
            gaps += not s.names
        for s in received:
            n = len(s.names)
            # velocity is optional (a driver without strain rates sends it empty)
            if s.position.size != n or s.velocity.size not in (0, n):
                bad_values.append(f"segment {k} at t = {s.stamp / 1e9:g} s: {s.position.size} "
                                  f"positions, {s.velocity.size} velocities for {n} names")
                break
            if not (np.isfinite(s.position).all() and np.isfinite(s.velocity).all()):
                bad_values.append(f"segment {k} at t = {s.stamp / 1e9:g} s: NaN/Inf")
                break
            with_rates += bool(s.velocity.size)
    n_states = sum(len(v) for v in states.values())
    if not n_states:
        results["joint_names"] = results["values_finite"] = (False, "no state received")
        return
    gap_text = f", {gaps} gaps" if gaps else ""
    results["joint_names"] = (not bad_names, "; ".join(bad_names[:3]) or (
        f"{n_states} states checked: {_layout_summary(layouts, h.nodes)}{gap_text}"))
    rates = "with rates" if with_rates == n_states - gaps else (
        "no rates" if not with_rates else f"rates in {with_rates} of {n_states - gaps}")
    results["values_finite"] = (not bad_values, "; ".join(bad_values[:3]) or (
        f"{n_states} states finite ({rates})"))
