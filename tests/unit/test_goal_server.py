"""reference_gen.goal_server on its own (no ROS): checks, verdicts, statuses."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen import goal_server as gs
from reference_gen import kinematics as kin
from reference_gen.planner import PlannerSettings, StrainPlanner


class _Source:
    """A stand-in GoalReference: at rest, each goal a 1 s move (what the server relies on:
    evaluate, add_goal)."""

    def __init__(self, arm):
        self.arm, self.goals = arm, []

    def evaluate(self, times, nodes):
        shape = (len(np.atleast_1d(times)), len(nodes), 6)
        strain = np.broadcast_to(kin.UNDEFORMED, shape).copy()
        return strain, np.zeros(shape), np.zeros(shape)

    def add_goal(self, t_start, plan, duration_s=None):
        self.goals.append((t_start, plan))
        return t_start, t_start + (duration_s or 1.0)


@pytest.fixture(scope="module")
def arm():
    return load_arm("hydrogel")


@pytest.fixture()
def server(arm):
    return gs.GoalServer(arm, _Source(arm), StrainPlanner(arm, PlannerSettings()))


def _reachable(arm):
    x = np.tile(kin.UNDEFORMED, (arm.n_segments, 1))
    x[:, 3] = 5.0
    positions, rotations = kin.forward(arm, x)
    return positions[-1], kin.rotation_to_quaternion_xyzw(rotations[-1])


@pytest.mark.parametrize("request_, reason", [
    (gs.pose_request("world", 0, (0, 0, 0.04), (0, 0, 0, 0)), "frame_id 'world'"),
    (gs.pose_request("", 0, (0, 0, 0.04), (0, 0, 0, 0)), "frame_id ''"),
    (gs.pose_request("arm_base", 0, (float("nan"), 0, 0.04), (0, 0, 0, 0)), "not finite"),
    (gs.pose_request("arm_base", 0, (0, 0, 0.04), (0, 0, 0, 2.0)), "unit quaternion"),
    (gs.pose_request("arm_base", 0, (0, 0, 0.04), (float("inf"), 0, 0, 1)), "finite quaternion"),
    (gs.shape_request("arm_base", 0, []), "1 to"),
    (gs.shape_request("arm_base", 0, [(0, 0, float("nan"))]), "finite"),
])
def test_bad_goals_are_rejected_and_nothing_is_added(server, request_, reason):
    (status,) = server.submit(request_, 1.0)
    assert status["state"] == "rejected" and reason in status["reason"]
    assert server.source.goals == [] and server.open == []
    json.dumps(status)  # one JSON object, as published


def test_unreachable_goal_names_the_nearest_pose(server, arm):
    (status,) = server.submit(gs.pose_request("arm_base", 0, (0.0, 0.0, 10 * arm.length), None),
                              0.5)
    assert status["state"] == "rejected" and "nearest reachable tip" in status["reason"]
    assert len(status["nearest_position_m"]) == 3 and status["position_error_m"] > arm.length
    assert server.source.goals == []


def test_reachable_goal_is_accepted_then_reached_by_the_measured_tip(server, arm):
    p, q = _reachable(arm)
    (status,) = server.submit(gs.pose_request("arm_base", 7, p, q), 0.5)
    assert status["state"] == "accepted" and status["goal_stamp_ns"] == 7
    assert (status["t_start"], status["t_end"]) == (0.5, 1.5)
    assert status["position_error_m"] < 1e-6 * arm.length
    initial = server.source.goals[0][1]
    assert initial.reached
    assert server.on_tip(1.0, p, q) == []  # before the move's end: no verdict
    assert server.on_time(1.6, tip_measured=True) == []  # the tip judges, not the plan
    (done,) = server.on_tip(1.6, p + [0, 0, 1e-4], q)
    assert done["state"] == "reached" and done["judged_by"] == "measured_tip"
    assert math.isclose(done["position_error_m"], 1e-4, rel_tol=1e-6)
    assert done["orientation_error_deg"] < 1e-6


def test_measured_tip_away_from_the_goal_aborts_after_the_settle_time(server, arm):
    p, q = _reachable(arm)
    server.submit(gs.pose_request("arm_base", 0, p, None), 0.5)
    far = p + [0.01, 0, 0]
    assert server.on_tip(2.0, far, q) == []
    (done,) = server.on_tip(1.5 + server.settings.settle_s + 0.1, far, q)
    assert done["state"] == "aborted" and "no closer than 10.000 mm" in done["reason"]
    assert done["orientation_error_deg"] is None  # a position-only goal


def test_without_a_measured_tip_the_plan_judges(server, arm):
    p, _ = _reachable(arm)
    server.submit(gs.pose_request("arm_base", 0, p, None), 0.5)
    (done,) = server.on_time(1.5, tip_measured=False)
    assert done["state"] == "reached" and done["judged_by"] == "plan"


def test_a_newer_goal_aborts_the_moving_one(server, arm):
    p, _ = _reachable(arm)
    (first,) = server.submit(gs.pose_request("arm_base", 1, p, None), 0.5)
    aborted, accepted = server.submit(gs.pose_request("arm_base", 2, p * [1, -1, 1], None), 0.8)
    assert aborted["goal_id"] == first["goal_id"] and aborted["state"] == "aborted"
    assert "superseded" in aborted["reason"] and accepted["state"] == "accepted"
    # a start not after the previous one is refused (the reference cannot move back in time)
    (late,) = server.submit(gs.pose_request("arm_base", 3, p, None), 0.8)
    assert late["state"] == "rejected"
    # a goal whose move ended is not superseded: it is judged on the samples before the next
    (nxt,) = server.submit(gs.pose_request("arm_base", 4, p, None), 1.9)
    assert nxt["state"] == "accepted" and len(server.open) == 2
    (judged,) = server.on_tip(1.85, p * [1, -1, 1], (0, 0, 0, 1))
    assert judged["goal_id"] == accepted["goal_id"] and judged["state"] == "reached"


def test_goals_file(tmp_path):
    path = tmp_path / "goals.json"
    path.write_text(json.dumps([{"t_start": 0.5, "position": [0, 0.01, 0.04]},
                                {"t_start": 2.0, "points": [[0, 0, 0.02], [0, 0, 0.045]]}]))
    (t0, g0), (t1, g1) = gs.load_goals_file(str(path), "arm_base")
    assert (t0, g0.kind, g0.orientation_xyzw) == (0.5, "pose", None)
    assert (t1, g1.kind, len(g1.points)) == (2.0, "shape", 2)
    path.write_text(json.dumps([{"t_start": -1, "position": [0, 0, 0.04]}]))
    with pytest.raises(ValueError, match="goal 0: t_start"):
        gs.load_goals_file(str(path), "arm_base")


def test_quaternions():
    assert gs.quaternion_angle_deg((0, 0, 0, 1), (0, 0, 0, -1)) == pytest.approx(0.0)
    s = math.sin(math.radians(5))
    assert gs.quaternion_angle_deg((0, 0, 0, 1), (s, 0, 0, math.cos(math.radians(5)))) == \
        pytest.approx(10.0)
