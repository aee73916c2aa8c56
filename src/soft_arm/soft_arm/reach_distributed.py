"""`soft-arm reach --distributed`: the reach benchmark's goals through `soft-arm launch goal`.

The schedule (soft_arm.reach.reach_schedule: every goal with its arrival time) is written as a
goals file and given to the reference node of a lockstep `soft-arm launch goal`
(``goals_file``), which plans each goal itself from its own reference at that time, exactly as
a live goal is planned (reference_gen.goal_server), and adds it before the run starts. A goal
sent live over DDS starts at whichever sample is next when it arrives, so a live replay would
not be repeatable to the sample; a scheduled one starts where the in-process run starts it, and
the two runs then share every float: the distributed bag's strains must equal the in-process
run's to DISTRIBUTED_TOLERANCE (DESIGN.md section 1, lockstep).

Only ideal sensing is replayed (a robustness case changes the plant's sensors and actuators,
which `soft-arm launch` passes as simulator parameters of their own).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: max |distributed - in-process| over every strain of every sample (lockstep: the same floats)
DISTRIBUTED_TOLERANCE = 1e-9


def goals_file_entries(schedule) -> list[dict]:
    """The goals file (reference_gen.goal_server.load_goals_file) of a ReachSchedule: its
    reachable goals, then the unreachable ones, each at its arrival time (s)."""
    out = []
    for g in list(schedule.goals) + list(schedule.unreachable):
        goal = g.goal
        entry = {"t_start": float(g.t), "duration_s": goal.duration_s}
        if goal.shape_points is not None:
            entry["points"] = [list(p) for p in goal.shape_points]
        else:
            entry["position"] = list(goal.position)
            entry["orientation_xyzw"] = (None if goal.orientation_xyzw is None
                                         else list(goal.orientation_xyzw))
        out.append(entry)
    return out


def bag_strains(bag: Path, namespace: str = "/arm") -> tuple[np.ndarray, np.ndarray]:
    """(time (T,) s, strain (T, N+1, 6)) of a bag's states (soft_arm.bag_series)."""
    from .bag_series import read_series

    series = read_series(bag, namespace)
    return series.time, series.strain


def difference(result, bag: Path) -> float:
    """max |bag strain - in-process strain| over the nodes 1..N of every in-process sample
    (inf when the bag lacks one)."""
    time, strain = bag_strains(bag)
    if len(time) != len(result.time) or not np.allclose(time, result.time, atol=1e-9):
        return float("inf")
    return float(np.abs(strain[:, 1:] - result.strain[:, 1:]).max())


def run_distributed(schedule, arm: str, out: Path, domain_id: int | None = None,
                    quiet: bool = True):
    """Launch the schedule's goals (lockstep, ideal sensing) into ``out``; the LaunchResult.
    The goals file is ``out/goals.json``."""
    from .launcher import Launch, LaunchSettings

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    goals = out / "goals.json"
    goals.write_text(json.dumps(goals_file_entries(schedule), indent=1))
    settings = LaunchSettings(scenario="goal", arm=arm, duration=float(schedule.duration),
                              out=out / "launch", domain_id=domain_id, goals_file=str(goals),
                              figures=False, quiet=quiet, ramp_time=0.0)
    return Launch(settings).run()


def compare(schedule, result, launch_result) -> dict:
    """The distributed run against the in-process ``result``: ``distributed`` of reach.json."""
    bag = launch_result.bag
    diff = difference(result, bag) if bag is not None and launch_result.exit_code == 0 \
        else float("inf")
    goals = (launch_result.metrics or {}).get("goals", {}).get("summary")
    return {"exit_code": launch_result.exit_code, "bag": str(bag),
            "max_abs_strain_difference": diff, "tolerance": DISTRIBUTED_TOLERANCE,
            "equal": bool(diff <= DISTRIBUTED_TOLERANCE), "launch_goals": goals,
            "steps_per_s": launch_result.steps_per_s, "wall_time_s": launch_result.wall_time_s}
