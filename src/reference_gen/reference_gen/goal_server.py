"""Goals given while a run goes on: what the reference node does with them (imports no ROS).

A goal (a tip pose or a backbone shape, in the arm's base frame, m) is checked, planned from the
current reference (the planner's ``initial`` = the reference's per-segment strains at the goal's
start) and added to the run's GoalReference at a start time the caller chooses: the next sample
no controller has answered yet, so the move begins from the reference's own state there and
nothing the controllers already hold changes (no jump in strain, rate or acceleration). A goal
that is malformed, NaN, in another frame, unreachable (the nearest reachable pose in the reason)
or beyond the limits is rejected with its reason and the reference is left as it was.

Statuses are plain dicts, one JSON object each on ``<ns>/goal_status`` (docs/interfaces.md):
``goal_id`` (1, 2, ... in this run), ``state`` (accepted | rejected | reached | aborted),
``reason``, ``position_error_m``, ``orientation_error_deg`` (null for a position-only goal),
``t`` (s, sim time of the verdict), ``judged_by`` (``plan`` | ``measured_tip``), ``kind``
(pose | shape), ``goal_stamp_ns`` (the goal's header stamp, echoed so a sender finds its own
status), ``t_start`` / ``t_end`` (s of the move), ``target``.

"reached" is judged from the measured tip (the last pose of the plant's backbone) when the node
sees one: within ``tolerance_m`` and ``tolerance_deg`` of the goal at some sample between the
move's end and ``settle_s`` after it, else "aborted" with the distance. Without a measured tip
(a driver with no backbone), and for shape goals (whose points carry no arc length to compare
the backbone against), it is judged from the plan: the reference is at the goal at ``t_end``,
with the plan's own errors. A goal still moving when a newer one is accepted is "aborted"
(superseded): the newer one starts from wherever the reference then is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: the states a goal's status can have
ACCEPTED, REJECTED, REACHED, ABORTED = "accepted", "rejected", "reached", "aborted"
GOAL_STATES = (ACCEPTED, REJECTED, REACHED, ABORTED)
#: a non-zero orientation must be a unit quaternion to this tolerance
QUATERNION_NORM_TOLERANCE = 1e-3
#: at most this many points in a shape goal (more says nothing the backbone's nodes can follow)
MAX_SHAPE_POINTS = 1000


@dataclass(frozen=True)
class GoalRequest:
    """One goal as received. position (3,) m; orientation_xyzw (4,) unit quaternion or None
    (position only); points (M, 3) m for a shape goal; duration_s the move's (None: the arm's
    limits decide)."""

    kind: str  #: "pose" | "shape"
    frame_id: str
    stamp_ns: int = 0
    position: tuple | None = None
    orientation_xyzw: tuple | None = None
    points: tuple | None = None
    duration_s: float | None = None

    def target(self) -> dict:
        """The goal as JSON (SI units)."""
        return {"frame_id": self.frame_id,
                "position_m": None if self.position is None else [float(x) for x in self.position],
                "orientation_xyzw": (None if self.orientation_xyzw is None else
                                     [float(x) for x in self.orientation_xyzw]),
                "points_m": (None if self.points is None else
                             [[float(x) for x in p] for p in self.points])}


def pose_request(frame_id: str, stamp_ns: int, position, orientation_xyzw,
                 duration_s: float | None = None) -> GoalRequest:
    """A tip-pose goal; an orientation of all zeros means position only."""
    q = tuple(float(x) for x in orientation_xyzw) if orientation_xyzw is not None else None
    if q is not None and all(x == 0.0 for x in q):
        q = None
    return GoalRequest("pose", str(frame_id), int(stamp_ns), tuple(float(x) for x in position),
                       q, None, duration_s)


def shape_request(frame_id: str, stamp_ns: int, points, duration_s: float | None = None
                  ) -> GoalRequest:
    """A backbone-shape goal through ``points`` (M, 3) m, base to tip."""
    return GoalRequest("shape", str(frame_id), int(stamp_ns), None, None,
                       tuple(tuple(float(x) for x in p) for p in points), duration_s)


def request_from_dict(d: dict, frame_id: str) -> GoalRequest:
    """A goal from a goals file entry: ``position`` [3] m with ``orientation_xyzw`` [4] (or
    null), or ``points`` [[3], ...] m; ``duration_s`` optional. Raises ValueError."""
    if not isinstance(d, dict):
        raise ValueError(f"a goal must be an object, got {type(d).__name__}")
    duration = d.get("duration_s")
    duration = None if duration is None else float(duration)
    if d.get("points") is not None:
        return shape_request(frame_id, 0, d["points"], duration)
    if d.get("position") is None:
        raise ValueError("a goal needs 'position' or 'points'")
    return pose_request(frame_id, 0, d["position"], d.get("orientation_xyzw"), duration)


def check_request(req: GoalRequest, base_frame: str) -> str | None:
    """Why ``req`` cannot be planned (one line), or None."""
    if req.frame_id != base_frame:
        return f"frame_id {req.frame_id!r}: goals are given in the arm's base frame {base_frame!r}"
    if req.duration_s is not None and not (math.isfinite(req.duration_s) and req.duration_s > 0):
        return f"duration {req.duration_s} s: expected a number > 0"
    if req.kind == "pose":
        if req.position is None or len(req.position) != 3:
            return "a pose goal needs a position (x, y, z) m"
        if not all(math.isfinite(x) for x in req.position):
            return f"position {list(req.position)} m is not finite"
        if req.orientation_xyzw is not None:
            q = req.orientation_xyzw
            if len(q) != 4 or not all(math.isfinite(x) for x in q):
                return f"orientation {list(q)} is not a finite quaternion (x, y, z, w)"
            norm = math.sqrt(sum(x * x for x in q))
            if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
                return (f"orientation {list(q)} has norm {norm:.6g}: expected a unit quaternion "
                        f"(or all zeros for a position-only goal)")
        return None
    if req.kind == "shape":
        pts = req.points or ()
        if not 1 <= len(pts) <= MAX_SHAPE_POINTS:
            return f"a shape goal needs 1 to {MAX_SHAPE_POINTS} points, got {len(pts)}"
        if not all(len(p) == 3 and all(math.isfinite(x) for x in p) for p in pts):
            return "a shape goal's points must be finite (x, y, z) m"
        return None
    return f"unknown goal kind {req.kind!r}"


def quaternion_angle_deg(a, b) -> float:
    """The angle (deg) of the rotation between two unit quaternions (x, y, z, w)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    dot = abs(float(np.dot(a / np.linalg.norm(a), b / np.linalg.norm(b))))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def segment_strains(source, arm, t: float) -> np.ndarray:
    """The reference's per-segment strains (n_seg, 6) at ``t`` (s): a GoalReference's own
    (segment_state), else each segment's nodes averaged (exact for per-segment constant
    strains)."""
    if hasattr(source, "segment_state"):
        return np.array(source.segment_state(float(t))[0], dtype=float)
    out = np.empty((arm.n_segments, 6))
    for k in range(1, arm.n_segments + 1):
        strain = source.evaluate(np.array([float(t)]), np.asarray(arm.segment_nodes(k)))[0]
        out[k - 1] = np.asarray(strain)[0].mean(axis=0)
    return out


@dataclass
class GoalSettings:
    """How goals are judged. Lengths m, angles deg, times s."""

    base_frame: str = "arm_base"
    tolerance_m: float = 0.0  #: measured tip within this of the goal; 0: 1 % of the arm's length
    tolerance_deg: float = 2.0
    settle_s: float = 2.0  #: after the move's end, time the measured tip has to come within it


@dataclass
class _Open:
    """An accepted goal whose verdict is still open; judged on the samples in [t_end,
    deadline] (deadline: settle_s after t_end, or the next goal's start if sooner)."""

    goal_id: int
    req: GoalRequest
    t_start: float
    t_end: float
    deadline: float
    plan_position_error_m: float
    plan_orientation_error_deg: float | None
    best: dict = field(default_factory=dict)


class GoalServer:
    """The goals of one run on one GoalReference ``source``, planned by ``planner``
    (reference_gen.planner.StrainPlanner)."""

    def __init__(self, arm, source, planner, settings: GoalSettings | None = None):
        self.arm, self.source, self.planner = arm, source, planner
        self.settings = settings or GoalSettings()
        self.tolerance_m = self.settings.tolerance_m or 0.01 * float(arm.length)
        self.next_id = 1
        self.open: list[_Open] = []  #: accepted goals without a verdict, in start order
        self.last_start: float = -math.inf

    # -- goals in ---------------------------------------------------------------------------
    def submit(self, req: GoalRequest, t_start: float) -> list[dict]:
        """Check, plan and add ``req`` starting at ``t_start`` (s); the statuses it causes
        (a superseded goal's "aborted", then this one's "accepted" or "rejected")."""
        goal_id, self.next_id = self.next_id, self.next_id + 1
        base = {"goal_id": goal_id, "kind": req.kind, "goal_stamp_ns": int(req.stamp_ns),
                "target": req.target(), "t": float(t_start)}
        reason = check_request(req, self.settings.base_frame)
        if reason is not None:
            return [self._status(base, REJECTED, reason)]
        if t_start <= self.last_start:
            return [self._status(base, REJECTED, f"start t = {t_start:.6f} s is not after the "
                                                 f"previous goal's ({self.last_start:.6f} s)")]
        initial = segment_strains(self.source, self.arm, t_start)
        try:
            if req.kind == "pose":
                plan = self.planner.solve_pose(np.asarray(req.position, dtype=float),
                                               None if req.orientation_xyzw is None else
                                               np.asarray(req.orientation_xyzw, dtype=float),
                                               initial=initial)
            else:
                plan = self.planner.solve_shape(np.asarray(req.points, dtype=float),
                                                initial=initial)
        except ValueError as exc:  # the planner's own refusal of an input
            return [self._status(base, REJECTED, f"invalid: {exc}")]
        status = getattr(plan.status, "name", str(plan.status)).upper()
        if status != "REACHED":
            return [self._status(base, REJECTED, self._refusal(status, plan),
                                 **self._nearest(plan, status))]
        try:
            t0, t1 = self.source.add_goal(float(t_start), plan, req.duration_s)
        except ValueError as exc:  # beyond what the reference can do (limits, order)
            return [self._status(base, REJECTED, f"beyond the limits: {exc}")]
        out = []
        for a in list(self.open):
            if a.t_end > t0 + 1e-9:  # still moving: the new goal takes over from here
                self.open.remove(a)
                out.append(self._status(self._base(a), ABORTED,
                                        f"superseded by goal {goal_id} at t = {t0:.6f} s",
                                        t=float(t0)))
            else:  # its verdict comes from the samples before the new move starts
                a.deadline = min(a.deadline, float(t0))
        self.last_start = float(t0)
        orient = getattr(plan, "orientation_error_rad", None)
        new = _Open(goal_id, req, float(t0), float(t1), float(t1) + self.settings.settle_s,
                    float(plan.position_error_m),
                    None if req.orientation_xyzw is None or orient is None
                    else math.degrees(float(orient)))
        self.open.append(new)
        out.append(self._status({**base, "t": float(t0)}, ACCEPTED, "",
                                position_error_m=float(plan.position_error_m),
                                orientation_error_deg=new.plan_orientation_error_deg,
                                judged_by="plan", t_start=float(t0), t_end=float(t1),
                                planning_s=float(getattr(plan, "planning_s", float("nan")))))
        return out

    def reject(self, req: GoalRequest, t: float, reason: str) -> dict:
        """A "rejected" status for ``req`` that the caller refuses itself (at ``t`` s)."""
        goal_id, self.next_id = self.next_id, self.next_id + 1
        return self._status({"goal_id": goal_id, "kind": req.kind,
                             "goal_stamp_ns": int(req.stamp_ns), "target": req.target(),
                             "t": float(t)}, REJECTED, reason)

    @staticmethod
    def _refusal(status: str, plan) -> str:
        reason = str(getattr(plan, "reason", "") or "")
        if status == "UNREACHABLE":
            p = np.asarray(plan.tip_position, dtype=float)
            return (f"unreachable: {reason + '; ' if reason else ''}nearest reachable tip "
                    f"({p[0]:.6f}, {p[1]:.6f}, {p[2]:.6f}) m, {plan.position_error_m * 1e3:.3f} "
                    f"mm from the goal")
        return f"invalid: {reason or 'beyond the limits'}"

    @staticmethod
    def _nearest(plan, status: str) -> dict:
        if status != "UNREACHABLE":
            return {}
        p = np.asarray(plan.tip_position, dtype=float)
        return {"nearest_position_m": [float(x) for x in p],
                "position_error_m": float(plan.position_error_m)}

    # -- verdicts ---------------------------------------------------------------------------
    def on_tip(self, t: float, position, quaternion_xyzw) -> list[dict]:
        """A measured tip pose at ``t`` (s): position (3,) m, orientation (x, y, z, w)."""
        p = np.asarray(position, dtype=float)
        q = np.asarray(quaternion_xyzw, dtype=float)
        if not (np.isfinite(p).all() and np.isfinite(q).all() and np.linalg.norm(q) > 0.5):
            return []
        out = []
        for a in list(self.open):
            if a.req.kind != "pose" or t < a.t_end - 1e-9:
                continue
            if t <= a.deadline + 1e-9:
                err = float(np.linalg.norm(p - np.asarray(a.req.position)))
                ang = (None if a.req.orientation_xyzw is None
                       else quaternion_angle_deg(q, a.req.orientation_xyzw))
                if not a.best or err < a.best["position_error_m"]:
                    a.best = {"position_error_m": err, "orientation_error_deg": ang}
                if err <= self.tolerance_m and (ang is None or ang <= self.settings.tolerance_deg):
                    self.open.remove(a)
                    out.append(self._status(self._base(a), REACHED, "", position_error_m=err,
                                            orientation_error_deg=ang, judged_by="measured_tip",
                                            t=float(t)))
                continue
            self.open.remove(a)  # past its deadline without coming within the tolerance
            best = a.best or {"position_error_m": None, "orientation_error_deg": None}
            err, ang = best["position_error_m"], best["orientation_error_deg"]
            what = ("no measured tip" if err is None else f"the measured tip came no closer than "
                    f"{err * 1e3:.3f} mm" + (f" / {ang:.3f} deg" if ang is not None else ""))
            out.append(self._status(self._base(a), ABORTED, (
                f"{what} to the goal between the move's end and t = {a.deadline:.3f} s "
                f"(tolerance {self.tolerance_m * 1e3:.3f} mm, "
                f"{self.settings.tolerance_deg:g} deg)"),
                position_error_m=err, orientation_error_deg=ang, judged_by="measured_tip",
                t=float(t)))
        return out

    def on_time(self, t: float, tip_measured: bool) -> list[dict]:
        """Sim time is ``t`` (s): the plan's verdict on each goal whose move ended and that no
        measured tip judges (``tip_measured`` False, or a shape goal)."""
        out = []
        for a in list(self.open):
            if t < a.t_end - 1e-9 or (tip_measured and a.req.kind == "pose"):
                continue
            self.open.remove(a)
            out.append(self._status(self._base(a), REACHED, "",
                                    position_error_m=a.plan_position_error_m,
                                    orientation_error_deg=a.plan_orientation_error_deg,
                                    judged_by="plan", t=float(a.t_end)))
        return out

    def watching_tip(self, t: float, ahead_s: float) -> bool:
        """Whether a pose goal's verdict needs the measured tip within ``ahead_s`` of ``t``."""
        return any(a.req.kind == "pose" and a.t_end <= t + ahead_s for a in self.open)

    def _base(self, a: _Open) -> dict:
        return {"goal_id": a.goal_id, "kind": a.req.kind, "goal_stamp_ns": int(a.req.stamp_ns),
                "target": a.req.target(), "t_start": a.t_start, "t_end": a.t_end}

    @staticmethod
    def _status(base: dict, state: str, reason: str, **extra) -> dict:
        out = {"position_error_m": None, "orientation_error_deg": None, "judged_by": None,
               "t_start": None, "t_end": None, **base, "state": state, "reason": reason}
        out.update(extra)
        return out


def new_goal_reference(arm, duration_s: float):
    """A run's GoalReference (reference_gen.goals): at rest, no goal yet, ``duration_s`` s."""
    from reference_gen.goals import GoalReference

    return GoalReference(arm, duration=float(duration_s))


def load_goals_file(path: str, frame_id: str) -> list[tuple[float, GoalRequest]]:
    """(t_start s, goal) of a goals file: a JSON list of objects, each ``t_start`` (s) and a
    goal as request_from_dict reads it, in increasing ``t_start``. Raises ValueError (one line
    naming the entry)."""
    import json

    with open(path, encoding="utf-8") as fh:
        entries = json.load(fh)
    if not isinstance(entries, list):
        raise ValueError(f"{path}: expected a JSON list of goals")
    out = []
    for i, entry in enumerate(entries):
        try:
            t_start = float(entry["t_start"])
            if not math.isfinite(t_start) or t_start < 0.0:
                raise ValueError(f"t_start {t_start}: expected a time >= 0 s")
            out.append((t_start, request_from_dict(entry, frame_id)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: goal {i}: {exc}") from None
    return out
