"""In-process goal and trajectory runs: `soft-arm run goal --goal X,Y,Z[,QX,QY,QZ,QW]` and
`soft-arm run trajectory --reference FILE` (the sources of reference_gen behind ClosedLoop), the
tip-against-goal metrics and the goal figures (shared with soft_arm.reach).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from arm_interface.description import ArmDescription
from reference_gen.goals import Goal, GoalReference, plan_goal
from reference_gen.kinematics import backbone, quaternion_xyzw_to_rotation
from reference_gen.planner import Plan, PlannerSettings, StrainPlanner

from .shape import rotation_angle, rotations_from_quaternions

#: s the goal run holds the goal after its move, for the integral action to settle (about
#: 2.5 of its time constants with the default gains)
HOLD_AFTER_MOVE_S = 5.0
#: the issue's targets on the tip at the end of a goal's window (ideal sensing)
TARGET_TIP_PERCENT_L, TARGET_TIP_DEG = 0.2, 0.2


class GoalUsageError(ValueError):
    """A bad --goal: one line naming the option."""


def parse_goal(text: str, duration_s: float | None = None) -> Goal:
    """--goal X,Y,Z[,QX,QY,QZ,QW] (m; quaternion x, y, z, w in the base frame)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise GoalUsageError(f"argument --goal: expected X,Y,Z[,QX,QY,QZ,QW] numbers, got "
                             f"{text!r}") from None
    if len(values) not in (3, 7) or not all(math.isfinite(v) for v in values):
        raise GoalUsageError(f"argument --goal: expected 3 or 7 finite numbers "
                             f"(X,Y,Z[,QX,QY,QZ,QW]), got {text!r}")
    orientation = tuple(values[3:]) if len(values) == 7 else None
    return Goal(tuple(values[:3]), orientation, duration_s=duration_s)


def goal_reference(arm: ArmDescription, goal: Goal, settings: PlannerSettings = PlannerSettings(),
                   t_start: float = 0.0, hold_s: float = HOLD_AFTER_MOVE_S):
    """(GoalReference with one move at t_start (s) to the goal, or None when it is refused,
    and the Plan). The reference lasts to the move's end plus hold_s (s)."""
    plan = plan_goal(StrainPlanner(arm, settings), goal)
    if not plan.reached:
        return None, plan
    reference = GoalReference(arm)
    _, t_end = reference.add_goal(t_start, plan, goal.duration_s)
    reference.duration = t_end + hold_s
    return reference, plan


def tip_errors(positions_tip, quaternions_tip, goal_position, goal_rotation, length: float):
    """Tip errors against a goal over time: positions_tip (T, 3) m, quaternions_tip (T, 4)
    (w, x, y, z); goal_rotation (3, 3) or None. Returns (position error (T,) m, orientation
    error (T,) rad; zeros when no orientation)."""
    p = np.asarray(positions_tip, dtype=float)
    err_p = np.linalg.norm(p - np.asarray(goal_position, dtype=float), axis=-1)
    if goal_rotation is None:
        return err_p, np.zeros_like(err_p)
    r = rotations_from_quaternions(quaternions_tip)
    return err_p, rotation_angle(np.swapaxes(r, -1, -2) @ goal_rotation)


def time_to_reach(time, err_p, err_r, t_goal: float, position_bound: float,
                  orientation_bound: float) -> float | None:
    """s after t_goal from which both errors stay within their bounds to the end of the
    window (None: not by then)."""
    time = np.asarray(time, dtype=float)
    inside = (err_p <= position_bound) & (err_r <= orientation_bound)
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return max(0.0, float(time[0] - t_goal))
    if outside[-1] == time.size - 1:
        return None
    return float(time[outside[-1] + 1] - t_goal)


def goal_window_metrics(time, positions_tip, quaternions_tip, goal: Goal, plan: Plan,
                        t_goal: float, length: float,
                        targets: tuple[float, float] = (TARGET_TIP_PERCENT_L, TARGET_TIP_DEG)
                        ) -> dict:
    """Per-goal figures over its window (time (T,) s from the goal's arrival t_goal): the tip
    errors at the window's end, the time to come within 2x the targets (% L, deg) and stay,
    planning; reached: the plan reached and the final errors within the targets."""
    target_l, target_deg = targets
    goal_r = None if goal.orientation_xyzw is None or not np.any(goal.orientation_xyzw) \
        else quaternion_xyzw_to_rotation(goal.orientation_xyzw)
    goal_p = np.asarray(goal.position, dtype=float)
    err_p, err_r = tip_errors(positions_tip, quaternions_tip, goal_p, goal_r, length)
    reach = time_to_reach(time, err_p, err_r, t_goal, 2 * target_l / 100 * length,
                          math.radians(2 * target_deg))
    final_p, final_r = float(err_p[-1]), float(err_r[-1])
    return {
        "goal": goal.as_dict(),
        "plan": {k: v for k, v in plan.as_dict().items() if k != "segment_strains"},
        "tip_position_error_mm": 1e3 * final_p,
        "tip_position_error_percent_L": 100.0 * final_p / length,
        "tip_orientation_error_deg": math.degrees(final_r),
        "time_to_reach_s": reach,
        "planning_ms": 1e3 * plan.planning_s,
        "planning_cpu_ms": 1e3 * plan.planning_cpu_s,
        "reached": bool(plan.reached and final_p <= target_l / 100 * length
                        and math.degrees(final_r) <= target_deg),
    }


def goal_figures(result, plan: Plan, goal: Goal, out_dir: Path, prog: str = "soft-arm") -> list:
    """backbone_at_goal.png (the arm at the end against the planned backbone, two views) and
    tip_path.png (the tip's coordinates and distance to the goal over time)."""
    from .figures import _plt

    plt = _plt()
    arm = result.arm
    s = arm.arc_length(np.arange(arm.n_nodes + 1))
    planned, _ = backbone(arm, plan.segment_strains, s)
    actual = result.positions[-1]
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for ax, (i, j, name) in zip(axes, ((0, 2, "x-z"), (1, 2, "y-z"))):
        ax.plot(1e3 * planned[:, i], 1e3 * planned[:, j], "k--", label="planned (reference)")
        ax.plot(1e3 * actual[:, i], 1e3 * actual[:, j], "C0", label=f"arm at t = "
                f"{result.time[-1]:.1f} s")
        ax.plot(1e3 * goal.position[i], 1e3 * goal.position[j], "r*", ms=12, label="goal")
        ax.set_xlabel(f"{name[0]} (mm)")
        ax.set_ylabel(f"{name[-1]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(name)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    paths = [out_dir / "backbone_at_goal.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    tip = result.positions[:, -1]
    for c, name in enumerate("xyz"):
        a1.plot(result.time, 1e3 * tip[:, c], f"C{c}", label=f"tip {name}")
        a1.axhline(1e3 * goal.position[c], color=f"C{c}", ls=":")
    a1.set_ylabel("mm")
    a1.legend(fontsize=8)
    distance = np.linalg.norm(tip - np.asarray(goal.position), axis=1)
    a2.semilogy(result.time, 100 * distance / arm.length)
    a2.axhline(TARGET_TIP_PERCENT_L, color="k", ls="--", label="target")
    a2.set_ylabel("tip to goal (% L)")
    a2.set_xlabel("t (s)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "tip_path.png")
    fig.savefig(paths[1], dpi=120)
    plt.close(fig)
    return paths


def source_main(args, gains) -> int:
    """`soft-arm run goal|trajectory` after run_cli's common checks: exit 2 on a bad option or
    file (one line), 1 when the planner refuses the goal (nothing runs), else 0."""
    import json
    import sys
    from dataclasses import replace

    from arm_interface.ros_params import exit_on_config_error
    from reference_gen.trajectory import TrajectoryError, load_trajectory

    from .experiment import RunSettings, nominal_arm, run
    from .run_cli import UsageError, _check_out

    prog = f"soft-arm run {args.scenario}"
    try:
        if args.scenario == "goal" and (args.goal is None or args.reference is not None):
            raise UsageError("goal needs --goal X,Y,Z[,QX,QY,QZ,QW] (and no --reference)")
        if args.scenario == "trajectory" and (args.reference is None or args.goal is not None):
            raise UsageError("trajectory needs --reference FILE (and no --goal)")
        if args.scenario not in ("goal", "trajectory"):
            raise UsageError(f"--goal and --reference belong to `run goal` and `run trajectory`, "
                             f"not {args.scenario}")
        if args.goal_duration is not None and not args.goal_duration > 0:
            raise UsageError(f"argument --goal-duration: expected a number > 0 (s), got "
                             f"{args.goal_duration}")
        goal = parse_goal(args.goal, args.goal_duration) if args.goal is not None else None
    except (UsageError, GoalUsageError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    settings = RunSettings(scenario=args.scenario, arm=args.arm, actuation=args.actuation,
                           timing=args.timing, n_nodes=args.n_nodes, dt=args.dt,
                           duration=args.duration, fail_segment=args.fail_segment, gains=gains,
                           initial="rest", ramp_time=0.0, settling_time=args.settling_time)
    arm = exit_on_config_error(prog, lambda: nominal_arm(settings))
    plan = None
    if goal is not None:
        reference, plan = goal_reference(arm, goal)
        if reference is None:
            print(f"{prog}: goal rejected ({plan.status.value}): {plan.reason}", file=sys.stderr)
            return 1
    else:
        try:
            reference = load_trajectory(args.reference, arm)
        except TrajectoryError as error:
            print(f"{prog}: error: {error}", file=sys.stderr)
            return 2
    try:
        if args.fail_segment is not None and not 1 <= args.fail_segment <= arm.n_segments:
            raise UsageError(f"argument --fail-segment: expected a segment 1..{arm.n_segments}")
        _check_out(args.out, args.force)
    except UsageError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    if settings.duration is None:
        settings = replace(settings, duration=reference.duration)
    result = run(settings, progress=True, reference=reference)
    metrics = result.metrics()
    metrics["reference"] = reference.description()
    if plan is not None:
        metrics["goal"] = goal_window_metrics(
            result.time, result.positions[:, -1], result.quaternions[:, -1], goal, plan,
            reference.moves[0].t_start, arm.length)
        metrics["goal"]["move_s"] = [reference.moves[0].t_start, reference.moves[0].t_end]
    result.save(args.out)
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if not args.no_figures:
        from .figures import write_figures

        write_figures(result.time, result.strain, result.reference, result.actuation,
                      result.positions, result.arm, args.scenario, args.out)
        if plan is not None:
            goal_figures(result, plan, goal, args.out)
    summary = {"nrmse_percent": metrics["nrmse_percent"]}
    if plan is not None:
        summary["goal"] = {k: metrics["goal"][k] for k in (
            "tip_position_error_mm", "tip_position_error_percent_L", "tip_orientation_error_deg",
            "time_to_reach_s", "planning_ms", "reached")}
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}/metrics.json, timeseries.npz" + ("" if args.no_figures else ", *.png"))
    return 0
