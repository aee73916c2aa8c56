"""reference_gen.goals and reference_gen.sources: goal moves are C2, rebuild exactly from their
description, and a short in-process `run goal` reaches its goal (docs/planner.md)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen import kinematics as kin
from reference_gen.goals import Goal, GoalReference, plan_goal
from reference_gen.planner import StrainPlanner
from reference_gen.scenarios import SCENARIOS, get_scenario
from reference_gen.sources import ReferenceSource, build_source
from soft_arm.reach import random_strains

ARM = load_arm("hydrogel")
NODES = np.arange(ARM.n_nodes + 1)


def pose(seed: int) -> Goal:
    positions, rotations = kin.forward(ARM, random_strains(ARM, np.random.default_rng(seed),
                                                           "bending_twist"))
    return Goal(tuple(positions[-1]), tuple(kin.rotation_to_quaternion_xyzw(rotations[-1])))


def three_moves() -> GoalReference:
    """Three goals, the second and third interrupting the move before them."""
    planner = StrainPlanner(ARM)
    ref = GoalReference(ARM, duration=12.0)
    for t, seed in ((0.5, 1), (1.7, 2), (2.9, 3)):
        plan = plan_goal(planner, pose(seed), ref.last_target)
        assert plan.reached, plan.reason
        ref.add_goal(t, plan)
    return ref


def test_a_goal_reference_starts_at_rest_and_holds_the_goal_after_its_move():
    ref = three_moves()
    x, xt, xtt = ref.evaluate(np.array([0.0, 0.4]), NODES)
    assert np.all(x == kin.UNDEFORMED) and not xt.any() and not xtt.any()
    last = ref.moves[-1]
    x, xt, xtt = ref.evaluate(np.array([last.t_end, last.t_end + 3.0]), NODES)
    assert np.all(x[:, 1:11] == last.target[0]) and np.all(x[:, -1] == last.target[-1])
    assert not xt.any() and not xtt.any()


def test_every_move_boundary_is_c2_and_the_rates_are_the_derivatives():
    ref = three_moves()
    boundaries = [b for m in ref.moves for b in (m.t_start, m.t_end)]
    for tb in boundaries:
        jumps = []
        for h in (1e-4, 1e-6):
            left, right = (ref.evaluate(np.array([t]), NODES) for t in (tb - h, tb + h))
            jumps.append([np.abs(b - a).max() for a, b in zip(left, right)])
        # a continuous quantity's difference across the boundary shrinks with h; a jump would not
        for coarse, fine in zip(*jumps):
            assert fine <= 0.05 * coarse + 1e-9
    t = np.linspace(0.0, 8.0, 8001)
    x, v, a = ref.evaluate(t, [15, 75])
    dt = t[1] - t[0]
    assert np.abs(np.gradient(x, dt, axis=0) - v)[2:-2].max() < 1e-3 * np.abs(v).max() + 1e-9
    assert np.abs(np.gradient(v, dt, axis=0) - a)[2:-2].max() < 2e-2 * np.abs(a).max() + 1e-9


def test_evaluation_is_the_same_whether_goals_come_before_or_after():
    full = three_moves()
    partial = GoalReference(ARM, duration=12.0)
    t = np.linspace(0.0, 12.0, 241)
    for i, move in enumerate(full.moves):
        partial.add_goal(move.t_start, move.target, move.duration)
        before = t < (full.moves[i + 1].t_start if i + 1 < len(full.moves) else np.inf)
        for a, b in zip(partial.evaluate(t[before], NODES), full.evaluate(t[before], NODES)):
            assert np.array_equal(a, b)


def test_the_duration_rule_bounds_the_peak_surface_strain_rate():
    ref = GoalReference(ARM)
    plan = StrainPlanner(ARM).solve_pose(pose(5).position, pose(5).orientation_xyzw)
    _, t_end = ref.add_goal(0.0, plan)
    t = np.linspace(0.0, t_end, 2001)
    _, rate, _ = ref.segment_state(t)
    radius = np.array([np.max(ARM.radius(ARM.arc_length(ARM.segment_nodes(k))))
                       for k in range(1, ARM.n_segments + 1)])
    surface = np.abs(rate[..., 3:]) * radius[:, None]
    assert surface.max() <= ref.max_surface_strain_rate * (1 + 1e-9)
    assert surface.max() >= 0.99 * ref.max_surface_strain_rate or t_end == ref.min_duration_s


def test_an_unreached_plan_does_not_become_a_move():
    ref = GoalReference(ARM)
    plan = StrainPlanner(ARM).solve_pose([0.0, 0.0, 0.06])
    with pytest.raises(ValueError, match="only a reached plan"):
        ref.add_goal(0.0, plan)
    assert ref.moves == []


@pytest.mark.parametrize("kind", ["goal", *SCENARIOS])
def test_every_source_rebuilds_exactly_from_its_json_description(kind):
    if kind == "goal":
        source = three_moves()
    else:
        source = get_scenario(kind, ARM, ramp_time=2.0, duration=7.0)
    assert isinstance(source, ReferenceSource)
    rebuilt = build_source(json.loads(json.dumps(source.description())), ARM)
    t = np.linspace(0.0, 7.0, 71)
    for a, b in zip(source.evaluate(t, NODES), rebuilt.evaluate(t, NODES)):
        assert np.array_equal(a, b)
    s = np.linspace(0.0, ARM.length, 13)
    assert np.array_equal(source.strain_field(t, s), rebuilt.strain_field(t, s))
    assert rebuilt.duration == source.duration


def test_a_goal_reference_strain_field_is_piecewise_constant_per_segment_at_the_nodes():
    ref = three_moves()
    s = ARM.arc_length(NODES)
    field = ref.strain_field(5.0, s)
    assert np.array_equal(field, ref.evaluate(5.0, NODES)[0])


def test_a_short_run_goal_reaches_its_goal(tmp_path):
    """In-process `soft-arm run goal`: the arm's tip ends within 0.05 % L and 0.05 deg of the
    goal 5 s after its move (measured: 0.020 % L, 0.021 deg, within 2x the target after 1 s)."""
    g = pose(11)
    spec = ",".join(f"{v:.12g}" for v in (*g.position, *g.orientation_xyzw))
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "soft_arm.cli", "run", "goal", f"--goal={spec}",
                           "--out", str(out), "--no-figures"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    goal = metrics["goal"]
    assert goal["reached"] and goal["plan"]["status"] == "reached"
    assert goal["tip_position_error_percent_L"] < 0.05
    assert goal["tip_orientation_error_deg"] < 0.05
    assert goal["time_to_reach_s"] is not None and goal["time_to_reach_s"] < 4.0
    assert metrics["reference"]["kind"] == "goal" and "shape" in metrics
    assert math.isfinite(metrics["shape"]["tip_position_error_max_mm"])


def test_run_goal_refuses_an_unreachable_goal_before_running(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "soft_arm.cli", "run", "goal", "--goal",
                           "0,0,0.07", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert "nearest reachable pose" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x" / "metrics.json").exists()


def test_run_goal_refuses_a_malformed_goal_with_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "soft_arm.cli", "run", "goal", "--goal",
                           "0,0", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "--goal" in proc.stderr
