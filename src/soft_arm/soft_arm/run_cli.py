"""`soft-arm run` and `soft-arm reproduce`: the command lines of the in-process loop
(soft_arm.experiment). Argument checks happen here, before anything is simulated."""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from reference_gen.scenarios import SCENARIOS
from segment_controller.law import DEFAULT_GAINS, GAIN_PRESETS

from .experiment import INITIAL_CONDITIONS, TIMINGS, RunSettings, run

#: reference sources besides the paper scenarios (soft_arm.goal_run)
SOURCES = ("goal", "trajectory")


def _run_parser():
    import argparse

    p = argparse.ArgumentParser(prog="soft-arm run", description="Run one closed-loop scenario "
                                "in-process and write metrics.json, timeseries.npz and figures.")
    p.add_argument("scenario", choices=(*SCENARIOS, *SOURCES),
                   help="a paper scenario, goal (--goal) or trajectory (--reference FILE)")
    p.add_argument("--goal", default=None, metavar="X,Y,Z[,QX,QY,QZ,QW]",
                   help="goal: the tip position (m) and optionally orientation (quaternion x, y, "
                        "z, w) in the base frame; --goal=-0.01,... when X is negative")
    p.add_argument("--goal-duration", type=float, default=None,
                   help="goal: s of the move (default: from the arm's limits, docs/planner.md)")
    p.add_argument("--reference", type=Path, default=None,
                   help="trajectory: the keyframe file (YAML or CSV, config/trajectories/)")
    p.add_argument("--arm", default="hydrogel", help="preset name or arm YAML (default hydrogel)")
    p.add_argument("--actuation", default="active_stress",
                   choices=("active_stress", "distributed_load"))
    p.add_argument("--timing", default="sampled", choices=TIMINGS)
    p.add_argument("--N", dest="n_nodes", type=int, default=None, help="spatial nodes")
    p.add_argument("--dt", type=float, default=None, help="time step, s")
    p.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    p.add_argument("--fail-segment", type=int, default=None, help="segment with a dead actuator")
    p.add_argument("--gains", default=DEFAULT_GAINS, choices=sorted(GAIN_PRESETS),
                   help=f"gain preset (default {DEFAULT_GAINS}; 'paper' is eq. 11 with p = v = 1)")
    p.add_argument("--p", type=float, default=None, help="override p1 = p2")
    p.add_argument("--v", type=float, default=None, help="override v1 = v2")
    p.add_argument("--i", type=float, default=None, help="override the integral gains i1 = i2, 1/s")
    p.add_argument("--amplitude-scale", type=float, default=None)
    p.add_argument("--initial", default="rest", choices=INITIAL_CONDITIONS,
                   help="rest (default): passive equilibrium, as hardware starts; reference: the "
                        "paper's start on the t_0 reference")
    p.add_argument("--settling-time", type=float, default=None,
                   help="s skipped by the scored NRMSE (default: the scenario's settling time)")
    p.add_argument("--out", type=Path, default=Path("out/run"))
    p.add_argument("--force", action="store_true",
                   help="write into an --out directory that is not empty (files are replaced)")
    p.add_argument("--no-figures", action="store_true")
    return p


class UsageError(ValueError):
    """A bad command-line value: one line naming the option."""


def _check_numbers(args) -> None:
    """The numeric options' ranges (argparse checks only their types)."""
    def positive(flag: str, value, unit: str, zero_ok: str = "") -> None:
        if value is not None and not (value > 0 or (zero_ok and value == 0)):
            zero = f" (0: {zero_ok})" if zero_ok else ""
            raise UsageError(f"argument {flag}: expected a number > 0{zero} ({unit}), got {value}")

    positive("--duration", args.duration, "s")
    positive("--dt", args.dt, "s")
    if args.n_nodes is not None and args.n_nodes < 0:
        raise UsageError(f"argument --N: expected an integer >= 1 (0: the preset's), got "
                         f"{args.n_nodes}")
    positive("--amplitude-scale", args.amplitude_scale, "1")
    if args.settling_time is not None and not args.settling_time >= 0:
        raise UsageError(f"argument --settling-time: expected a number >= 0 (s), got "
                         f"{args.settling_time}")
    for flag in ("p", "v", "i"):
        value = getattr(args, flag)
        if value is not None and value != value:
            raise UsageError(f"argument --{flag}: expected a number >= 0, got {value}")


def _check_out(out: Path, force: bool) -> None:
    """--out must be a directory we can write into, empty unless --force; created here."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"argument --out: {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError(f"argument --out: {out} exists and is not empty (its files would be "
                         f"overwritten); choose another directory or pass --force")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise UsageError(f"argument --out: cannot write into {out}: "
                         f"{error.strerror or error}") from None


def run_main(argv: list[str] | None = None) -> int:
    args = _run_parser().parse_args(argv)
    try:
        _check_numbers(args)
    except UsageError as error:
        print(f"soft-arm run: error: {error}", file=sys.stderr)
        return 2
    args.n_nodes = args.n_nodes or None  # --N 0: the preset's, as `soft-arm launch`
    from arm_interface.ros_params import exit_on_config_error
    from reference_gen.ros import RunParameters, run_scenario
    from segment_controller.ros import check_gains

    overrides = {}
    for flag, keys in (("p", ("p1", "p2")), ("v", ("v1", "v2")), ("i", ("i1", "i2"))):
        if getattr(args, flag) is not None:
            overrides.update({k: getattr(args, flag) for k in keys})
    # the nodes' checks (one line naming the key, exit 2) before anything runs
    gains = exit_on_config_error("soft-arm run", lambda: check_gains(args.gains, overrides))
    if args.scenario in SOURCES or args.goal is not None or args.reference is not None:
        from .goal_run import source_main

        return source_main(args, gains)
    scenario = exit_on_config_error("soft-arm run", lambda: run_scenario(RunParameters(
        arm=args.arm, scenario=args.scenario, actuation=args.actuation,
        n_nodes=args.n_nodes or 0, dt=args.dt or 0.0,
        amplitude_scale=args.amplitude_scale or 0.0)))
    try:
        n_segments = scenario.arm.n_segments
        if args.fail_segment is not None and not 1 <= args.fail_segment <= n_segments:
            raise UsageError(f"argument --fail-segment: expected a segment 1..{n_segments} of "
                             f"{scenario.arm.name}, got {args.fail_segment}")
        _check_out(args.out, args.force)
    except UsageError as error:
        print(f"soft-arm run: error: {error}", file=sys.stderr)
        return 2
    settings = RunSettings(scenario=args.scenario, arm=args.arm, actuation=args.actuation,
                           timing=args.timing, n_nodes=args.n_nodes, dt=args.dt,
                           duration=args.duration, fail_segment=args.fail_segment, gains=gains,
                           amplitude_scale=args.amplitude_scale, initial=args.initial,
                           settling_time=args.settling_time)
    result = run(settings, progress=True)
    result.save(args.out)
    if not args.no_figures:
        from .figures import write_figures

        write_figures(result.time, result.strain, result.reference, result.actuation,
                      result.positions, result.arm, settings.scenario, args.out)
    m = result.metrics()
    print(json.dumps({"nrmse_percent": m["nrmse_percent"], "solver": m["solver"],
                      "steps_per_s": m["steps_per_s"]}, indent=2))
    print(f"wrote {args.out}/metrics.json, timeseries.npz" + ("" if args.no_figures else ", *.png"))
    return 0


def reproduce_main(argv: list[str] | None = None) -> int:
    from .reproduce import main

    return main(argv)
