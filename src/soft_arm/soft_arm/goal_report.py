"""The goals of a recorded run, scored from the bag (``metrics.json`` ``goals``; soft-arm report).

Each goal is what the reference node's ``<ns>/goal_status`` said of it (reference_gen.goal_server:
the target, the move's t_start and t_end, the final state and its reason) and what the plant's
backbone shows at the end of its move: the measured tip's distance to the target (mm and % of
the arm's length L) and, for a goal with an orientation, the angle between the tip's frame and
the target's (deg), at the recorded sample nearest t_end. A rejected goal is listed with its
reason; nothing of the arm is scored for it.

``goals`` = {"summary": {goals, accepted, reached, rejected, aborted, open,
tip_position_error_max_mm, tip_position_error_max_percent_L, tip_orientation_error_max_deg},
"list": [per goal: goal_id, kind, state, reason, judged_by, t_start_s, t_end_s, target,
tip_position_error_mm, tip_position_error_percent_L, tip_orientation_error_deg,
status_position_error_m, status_orientation_error_deg, nearest_position_m]}.
"""
from __future__ import annotations

import math

import numpy as np

from .bag_records import match_time

FINAL = ("rejected", "reached", "aborted")


def _angle_deg(q_wxyz: np.ndarray, target_xyzw) -> float | None:
    q = np.asarray(q_wxyz, dtype=float)
    if not np.isfinite(q).all() or np.linalg.norm(q) == 0.0:
        return None
    a = np.array([q[1], q[2], q[3], q[0]]) / np.linalg.norm(q)
    b = np.asarray(target_xyzw, dtype=float)
    b = b / np.linalg.norm(b)
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(a @ b)))))


def _measured(series, t_end: float, target: dict, length: float | None) -> dict:
    out = {"tip_position_error_mm": None, "tip_position_error_percent_L": None,
           "tip_orientation_error_deg": None, "measured_at_s": None}
    if series.positions is None or target.get("position_m") is None or t_end is None:
        return out
    i = match_time(series.time, float(t_end))
    if i is None:  # t_end between samples, or past the recorded run
        later = np.flatnonzero(series.time >= t_end - 1e-9)
        if later.size == 0:
            return out
        i = int(later[0])
    tip = series.positions[i, -1]
    if not np.isfinite(tip).all():
        return out
    err = float(np.linalg.norm(tip - np.asarray(target["position_m"], dtype=float)))
    out.update(tip_position_error_mm=err * 1e3, measured_at_s=float(series.time[i]),
               tip_position_error_percent_L=(100.0 * err / length) if length else None)
    if target.get("orientation_xyzw") is not None and series.quaternions is not None:
        out["tip_orientation_error_deg"] = _angle_deg(series.quaternions[i, -1],
                                                      target["orientation_xyzw"])
    return out


def goal_metrics(series, arm=None) -> dict:
    """``goals`` of metrics.json from a BagSeries (its ``goal_statuses``); ``arm`` gives L."""
    length = float(arm.length) if arm is not None else None
    goals: dict[int, dict] = {}
    for status in series.goal_statuses:
        try:
            gid = int(status["goal_id"])
        except (KeyError, TypeError, ValueError):
            continue
        g = goals.setdefault(gid, {"goal_id": gid})
        if status.get("state") == "accepted":
            g.update(t_start_s=status.get("t_start"), t_end_s=status.get("t_end"))
        if status.get("state") in FINAL or "state" not in g:
            g.update(kind=status.get("kind"), state=status.get("state"),
                     reason=status.get("reason", ""), judged_by=status.get("judged_by"),
                     target=status.get("target") or {},
                     status_position_error_m=status.get("position_error_m"),
                     status_orientation_error_deg=status.get("orientation_error_deg"),
                     nearest_position_m=status.get("nearest_position_m"))
            g.setdefault("t_start_s", status.get("t_start"))
            g.setdefault("t_end_s", status.get("t_end"))
    rows = []
    for gid in sorted(goals):
        g = goals[gid]
        if g.get("state") not in FINAL:
            g["state"] = "open"  # accepted, no verdict recorded (the run ended first)
        moved = g.get("state") != "rejected" and g.get("kind") == "pose"
        g.update(_measured(series, g.get("t_end_s"), g.get("target") or {}, length) if moved
                 else _measured(series, None, {}, length))
        rows.append(g)

    def worst(key):
        values = [r[key] for r in rows if r.get(key) is not None]
        return max(values) if values else None

    states = [r["state"] for r in rows]
    return {"summary": {"goals": len(rows), "accepted": sum(s != "rejected" for s in states),
                        "reached": states.count("reached"), "rejected": states.count("rejected"),
                        "aborted": states.count("aborted"), "open": states.count("open"),
                        "tip_position_error_max_mm": worst("tip_position_error_mm"),
                        "tip_position_error_max_percent_L": worst("tip_position_error_percent_L"),
                        "tip_orientation_error_max_deg": worst("tip_orientation_error_deg")},
            "list": rows}
