"""`soft-arm reach --out DIR`: the reach benchmark (issue 20, docs/planner.md).

N random reachable goals, each the tip pose (position and orientation) of a random admissible
strain field (forward kinematics, fixed seed), planned one after the other from the previous
solution and played as one goal reference in one in-process run: goal i arrives at t_i, its move
takes the duration rule's time and the window holds WINDOW_HOLD_S beyond it; the first starts
from rest. Then UNREACHABLE_GOALS goals outside the workspace are tried while the arm holds the
last goal: each must be refused with the nearest pose, and the reference (so the arm) stays as
it was. ``--case`` applies a robustness case of `soft-arm robustness` (soft_arm.robustness).

``reach_schedule`` is the whole plan of a benchmark (goals, arrival times, the reference's
description): a distributed run replays it goal by goal and must give the same reference.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from arm_interface.description import ArmDescription
from reference_gen import kinematics as kin
from reference_gen.goals import Goal, GoalReference, plan_goal
from reference_gen.planner import Plan, PlannerSettings, StrainPlanner, strain_bounds

from .experiment import RunSettings, nominal_arm, run
from .goal_run import TARGET_TIP_DEG, TARGET_TIP_PERCENT_L, goal_window_metrics

#: s each goal's window holds the goal after its move
WINDOW_HOLD_S = 4.0
UNREACHABLE_GOALS = 10
#: s between two unreachable goals (the arm holds meanwhile)
UNREACHABLE_SPACING_S = 0.5
#: sampling range of the random strain fields: per segment, bending |ux|, |uy| <= this / l and
#: twist |uz| <= half of it (rad over a segment of length l), within the actuator bounds
SAMPLE_SEGMENT_BENDING_RAD = 0.3
#: unreachable goals lie this many L from the base (beyond the length of the unstretched arm)
UNREACHABLE_DISTANCE_L = (1.15, 1.6)
#: the issue's targets: tip (% L, deg) with ideal sensing and under a robustness case
TARGETS = {None: (TARGET_TIP_PERCENT_L, TARGET_TIP_DEG), "case": (1.0, 1.0)}
TARGET_TIME_TO_REACH_S, TARGET_PLANNING_MEDIAN_MS, TARGET_PLANNING_MAX_MS = 4.0, 2.0, 10.0


@dataclass(frozen=True)
class ScheduledGoal:
    """One goal of the benchmark: arrives at t (s); plan; move (t_start, t_end) s or None when
    refused; window_end s."""

    t: float
    goal: Goal
    plan: Plan
    move: tuple[float, float] | None
    window_end: float

    def as_dict(self) -> dict:
        return {"t_s": self.t, "goal": self.goal.as_dict(), "status": self.plan.status.value,
                "reason": self.plan.reason, "move_s": self.move, "window_end_s": self.window_end}


@dataclass(frozen=True)
class ReachSchedule:
    """The benchmark's plan: goals and unreachable goals in arrival order, the reference they
    make and the run's duration (s)."""

    goals: list
    unreachable: list
    reference: GoalReference
    duration: float

    def as_dict(self) -> dict:
        return {"goals": [g.as_dict() for g in self.goals],
                "unreachable": [g.as_dict() for g in self.unreachable],
                "duration_s": self.duration, "reference": self.reference.description()}


def random_strains(arm: ArmDescription, rng: np.random.Generator, free: str) -> np.ndarray:
    """A random admissible strain field (n_segments, 6) of the planner's parameterization."""
    from reference_gen.planner import FREE_COMPONENTS

    lengths = kin.segment_lengths(arm)
    x = np.tile(kin.UNDEFORMED, (arm.n_segments, 1))
    span = SAMPLE_SEGMENT_BENDING_RAD / lengths[:, None] * np.array([1.0, 1.0, 0.5])
    x[:, 3:] = rng.uniform(-1.0, 1.0, (arm.n_segments, 3)) * span
    if 2 in FREE_COMPONENTS[free]:
        x[:, 2] = 1.0 + rng.uniform(-0.1, 0.1, arm.n_segments)
    keep = np.zeros(6, bool)
    keep[list(FREE_COMPONENTS[free])] = True
    x[:, ~keep] = kin.UNDEFORMED[~keep]
    lower, upper = strain_bounds(arm)
    return np.clip(x, lower, upper)


def sample_goals(arm: ArmDescription, n: int, seed: int, free: str = "bending_twist"):
    """n reachable pose goals (the tip poses of random admissible strain fields) and
    UNREACHABLE_GOALS position goals outside the workspace."""
    rng = np.random.default_rng(seed)
    goals = []
    for _ in range(n):
        positions, rotations = kin.forward(arm, random_strains(arm, rng, free))
        q = kin.rotation_to_quaternion_xyzw(rotations[-1])
        goals.append(Goal(tuple(positions[-1].tolist()), tuple(q.tolist())))
    far = []
    for _ in range(UNREACHABLE_GOALS):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        distance = rng.uniform(*UNREACHABLE_DISTANCE_L) * arm.length
        far.append(Goal(tuple((distance * direction).tolist())))
    return goals, far


def reach_schedule(arm: ArmDescription, goals: int = 50, seed: int = 0,
                   settings: PlannerSettings = PlannerSettings()) -> ReachSchedule:
    """Plan the benchmark (module docstring): every goal from the previous solution."""
    reachable, far = sample_goals(arm, goals, seed, settings.free)
    planner = StrainPlanner(arm, settings)
    reference = GoalReference(arm)
    t = 0.0
    scheduled = []
    for goal in reachable:
        plan = plan_goal(planner, goal, reference.last_target)
        move = reference.add_goal(t, plan) if plan.reached else None
        end = (move[1] if move else t) + WINDOW_HOLD_S
        scheduled.append(ScheduledGoal(t, goal, plan, move, end))
        t = end
    refused = []
    for goal in far:
        plan = plan_goal(planner, goal, reference.last_target)
        move = reference.add_goal(t, plan) if plan.reached else None
        refused.append(ScheduledGoal(t, goal, plan, move, t + UNREACHABLE_SPACING_S))
        t += UNREACHABLE_SPACING_S
    reference.duration = t
    return ReachSchedule(scheduled, refused, reference, t)


def case_run_settings(case: str | None, reference: GoalReference, arm_name: str) -> RunSettings:
    """RunSettings of the benchmark: ideal sensing from rest, or a robustness case with its
    noise scaled on the goal reference's own ranges."""
    base = RunSettings(scenario="goal", arm=arm_name, duration=reference.duration,
                       initial="rest", ramp_time=0.0)
    if case is None:
        return base
    from . import robustness

    settings = robustness.case_settings("bending", case, reference.duration)
    settings = replace(settings, scenario="goal", arm=arm_name, ramp_time=0.0)
    if settings.sensors is not None:
        share = robustness.CASES[case].get("noise", 0.0)
        times = np.arange(int(round(reference.duration / reference.arm.dt)) + 1) * reference.arm.dt
        x, xt, _ = reference.evaluate(times, np.arange(1, reference.arm.n_nodes + 1))
        strain_range = np.ptp(x.reshape(-1, 6), axis=0)
        rate_range = np.ptp(xt.reshape(-1, 6), axis=0)
        settings = replace(settings, sensors=replace(
            settings.sensors, noise_sigma=robustness.noise_sigma(strain_range, share),
            rate_noise_sigma=robustness.noise_sigma(rate_range, share)))
    return settings


def score(schedule: ReachSchedule, result, case: str | None = None) -> dict:
    """reach.json: per goal figures over its window and the summary (module docstring); the
    tip targets are the ideal-sensing ones without a case, the robustness ones with."""
    targets = TARGETS[None if case is None else "case"]
    arm = result.arm
    time = result.time
    tip_p, tip_q = result.positions[:, -1], result.quaternions[:, -1]
    rows = []
    for i, g in enumerate(schedule.goals):
        window = (time >= g.t - 1e-9) & (time <= g.window_end + 1e-9)
        row = goal_window_metrics(time[window], tip_p[window], tip_q[window], g.goal, g.plan,
                                  g.t, arm.length, targets)
        row.update(index=i, t_s=g.t, move_s=g.move, window_end_s=g.window_end)
        rows.append(row)
    t_far = schedule.unreachable[0].t if schedule.unreachable else time[-1]
    holding = time >= t_far - 1e-9
    drift = float(np.linalg.norm(tip_p[holding] - tip_p[holding][0], axis=1).max())
    moves_before = sum(1 for g in schedule.goals if g.move)
    rejected = sum(1 for g in schedule.unreachable
                   if g.move is None and g.plan.status.value == "unreachable")
    far_rows = [{**g.as_dict(), "nearest_tip_position_m": g.plan.tip_position.tolist(),
                 "distance_mm": 1e3 * g.plan.position_error_m,
                 "planning_ms": 1e3 * g.plan.planning_s} for g in schedule.unreachable]
    planning = np.array([r["planning_ms"] for r in rows])
    reach_times = [r["time_to_reach_s"] for r in rows]
    summary = {
        "target_tip_percent_L": targets[0], "target_tip_deg": targets[1],
        "goals": len(rows),
        "reached": sum(r["reached"] for r in rows),
        "tip_position_error_max_percent_L": max(r["tip_position_error_percent_L"] for r in rows),
        "tip_position_error_max_mm": max(r["tip_position_error_mm"] for r in rows),
        "tip_orientation_error_max_deg": max(r["tip_orientation_error_deg"] for r in rows),
        "time_to_reach_max_s": None if any(t is None for t in reach_times) else max(reach_times),
        "planning_ms_median": float(np.median(planning)),
        "planning_ms_max": float(planning.max()),
        "planning_cpu_ms_median": float(np.median([r["planning_cpu_ms"] for r in rows])),
        "planning_cpu_ms_max": float(max(r["planning_cpu_ms"] for r in rows)),
        "unreachable_planning_ms_max": max((r["planning_ms"] for r in far_rows), default=0.0),
        "unreachable_rejected": rejected,
        "unreachable_tried": len(schedule.unreachable),
        "tip_drift_while_refusing_mm": 1e3 * drift,
        "moves": moves_before,
    }
    return {"summary": summary, "goals": rows, "unreachable": far_rows}


def table(report: dict, title: str) -> str:
    s = report["summary"]
    target_l, target_deg = s["target_tip_percent_L"], s["target_tip_deg"]
    reach = s["time_to_reach_max_s"]
    lines = [f"# {title}", "",
             "| figure | measured | target |", "|---|---|---|",
             f"| goals reached | {s['reached']} of {s['goals']} | all |",
             f"| tip position error, max | {s['tip_position_error_max_percent_L']:.4f} % L "
             f"({s['tip_position_error_max_mm']:.4f} mm) | <= {target_l} % L |",
             f"| tip orientation error, max | {s['tip_orientation_error_max_deg']:.4f} deg | "
             f"<= {target_deg} deg |",
             f"| time to within 2x target, max | "
             f"{'never' if reach is None else f'{reach:.1f} s'} | <= {TARGET_TIME_TO_REACH_S} s |",
             f"| planning, median / max (wall) | {s['planning_ms_median']:.2f} / "
             f"{s['planning_ms_max']:.2f} ms | <= {TARGET_PLANNING_MEDIAN_MS} / "
             f"{TARGET_PLANNING_MAX_MS} ms |",
             f"| planning, median / max (CPU) | {s['planning_cpu_ms_median']:.2f} / "
             f"{s['planning_cpu_ms_max']:.2f} ms | |",
             f"| unreachable goals refused | {s['unreachable_rejected']} of "
             f"{s['unreachable_tried']} (tip drift meanwhile {s['tip_drift_while_refusing_mm']:.4f}"
             f" mm) | all, the arm does not move |", ""]
    lines += ["| goal | t (s) | tip error (% L) | orientation (deg) | reach (s) | plan (ms) | "
              "reached |", "|---|---|---|---|---|---|---|"]
    for r in report["goals"]:
        t = r["time_to_reach_s"]
        lines.append(f"| {r['index']} | {r['t_s']:.1f} | {r['tip_position_error_percent_L']:.4f} "
                     f"| {r['tip_orientation_error_deg']:.4f} | "
                     f"{'-' if t is None else f'{t:.1f}'} | {r['planning_ms']:.2f} | "
                     f"{'yes' if r['reached'] else 'no'} |")
    return "\n".join(lines) + "\n"


def figure(report: dict, result, schedule: ReachSchedule, path: Path) -> Path:
    from .figures import _plt

    plt = _plt()
    arm = result.arm
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    time = result.time
    tip = result.positions[:, -1]
    for g in schedule.goals:
        w = (time >= g.t) & (time <= g.window_end)
        d = np.linalg.norm(tip[w] - np.asarray(g.goal.position), axis=1)
        a1.semilogy(time[w], 100 * d / arm.length, "C0", lw=0.8)
    a1.axhline(report["summary"]["target_tip_percent_L"], color="k", ls="--", label="target")
    a1.set_ylabel("tip to goal (% L)")
    a1.legend(fontsize=8)
    ends = [r["window_end_s"] for r in report["goals"]]
    a2.semilogy(ends, [max(r["tip_position_error_percent_L"], 1e-6) for r in report["goals"]],
                "o", label="position (% L)")
    a2.semilogy(ends, [max(r["tip_orientation_error_deg"], 1e-6) for r in report["goals"]],
                "s", label="orientation (deg)")
    a2.set_xlabel("t (s)")
    a2.set_ylabel("at the window's end")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="soft-arm reach", description="Reach benchmark: random "
                                "reachable tip-pose goals one after the other, and unreachable "
                                "ones that must be refused (in-process).")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--goals", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--arm", default="hydrogel", help="preset name or arm YAML")
    p.add_argument("--case", default=None, help="a robustness case (soft-arm robustness)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--distributed", action="store_true",
                   help="also replay the goals through `soft-arm launch goal` (lockstep, ideal "
                        "sensing) and compare (soft_arm.reach_distributed)")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from arm_interface.ros_params import exit_on_config_error

    from .robustness import CASES
    from .run_cli import UsageError, _check_out

    try:
        if args.goals < 1:
            raise UsageError(f"argument --goals: expected an integer >= 1, got {args.goals}")
        if args.case is not None and args.case not in CASES:
            raise UsageError(f"argument --case: expected one of {', '.join(CASES)}, got "
                             f"{args.case!r}")
        if args.distributed and args.case is not None:
            raise UsageError("--distributed replays ideal sensing only (no --case)")
        _check_out(args.out, args.force)
    except UsageError as error:
        print(f"soft-arm reach: error: {error}", file=sys.stderr)
        return 2
    arm = exit_on_config_error("soft-arm reach", lambda: nominal_arm(RunSettings(
        scenario="goal", arm=args.arm)))
    schedule = reach_schedule(arm, args.goals, args.seed)
    settings = case_run_settings(args.case, schedule.reference, args.arm)
    result = run(settings, progress=True, reference=schedule.reference)
    report = score(schedule, result, args.case)
    report["settings"] = {"goals": args.goals, "seed": args.seed, "arm": args.arm,
                          "case": args.case, "window_hold_s": WINDOW_HOLD_S,
                          "planner": json.loads(json.dumps(PlannerSettings().__dict__))}
    report["schedule"] = schedule.as_dict()
    if args.distributed:
        from .reach_distributed import compare, run_distributed

        report["distributed"] = compare(schedule, result,
                                        run_distributed(schedule, args.arm,
                                                        args.out / "distributed"))
    (args.out / "reach.json").write_text(json.dumps(report, indent=2))
    title = f"reach: {args.goals} goals on {arm.name}, case {args.case or 'ideal sensing'}"
    (args.out / "reach.md").write_text(table(report, title))
    if not args.no_figures:
        figure(report, result, schedule, args.out / "reach.png")
    print(json.dumps(report["summary"], indent=2))
    print(f"wrote {args.out}/reach.json, reach.md" + ("" if args.no_figures else ", reach.png"))
    if args.distributed:
        d = report["distributed"]
        print(f"distributed: max |strain - in-process| = {d['max_abs_strain_difference']:.3e} "
              f"({'equal' if d['equal'] else 'NOT equal'} to {d['tolerance']:g})")
        return 0 if d["equal"] else 1
    return 0
