"""`soft-arm bench`: the project's benchmark figures (a benchmark, not a test: no pass/fail).

Rod core (cosserat_sim.bench): Till's cantilever, the hydrogel arm passive and active, scaling in N.
In-process closed loop: steps/s of the bending scenario with eight controllers, both timings, and
``rod_step_us``, the rod step alone for the distributed runs' settings.
Distributed system (soft_arm.system_bench): the DDS floor (the same processes and handshake with
no physics and no law) and the lockstep steps/s of the full system beside it, with and without
the recorder, and their ratios; real-time deadline misses; the memory growth of every process
over a long lockstep soak.

``--system-only`` (under 3 min on the 2-core machine): the floor, the lockstep runs, their
ratios, both in-process rates and ``rod_step_us``, side by side in one run. ``--system-parts``
picks the distributed runs (``--quick --system-parts realtime``: every group of figures with a
single launch, the smoke run tests/ros/test_bench_cli.py makes).
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

#: lockstep steps of the distributed runs, replayed for rod_step_us (soft_arm.system_bench)
ROD_STEPS = 2000
ROD_STEPS_QUICK = 150


def closed_loop_figures(duration: float = 30.0) -> dict:
    from .experiment import RunSettings, run

    out = {}
    for timing in ("implicit", "sampled"):
        run(RunSettings(scenario="bending", timing=timing, duration=1.0))  # compile / warm caches
        r = run(RunSettings(scenario="bending", timing=timing, duration=duration))
        m = r.metrics()
        out[f"in_process_{timing}_steps_per_s"] = {
            "value": m["steps_per_s"], "mean_iterations": m["solver"]["mean_iterations"],
            "steps": m["solver"]["steps"]}
    return out


def rod_step_figures(steps: int = ROD_STEPS, repeats: int = 3) -> dict:
    """``rod_step_us``: wall time of RodSimulator.step() alone (µs per step) for the lockstep
    runs' settings: the bending scenario on hydrogel (the preset's N = 80, dt = 0.1 s), sampled
    timing, from rest, ``steps`` steps. The in-process loop computes the commands once; the rod
    then replays them from the same start ``repeats`` times with only step() timed (the best
    run reported, as cosserat_sim.bench does). ``replay_exact`` says the replay ended on the
    loop's own final strains, bit for bit (the same physics was timed)."""
    import numpy as np

    from arm_interface.config import load_arm

    from .experiment import ClosedLoop, RunSettings

    loop = ClosedLoop(RunSettings(scenario="bending", arm="hydrogel", timing="sampled",
                                  duration=steps * load_arm("hydrogel").dt))
    sim = loop.sim
    start = sim.snapshot()
    commands = []
    for _ in range(steps):
        loop.step()
        commands.append(loop.applied_actuation())
    final = sim.strains
    best = math.inf
    iterations = 0
    for _ in range(repeats):
        sim.restore(start)
        wall, iterations = 0.0, 0
        for command in commands:
            sim.set_actuation(command)
            t0 = time.perf_counter()
            report = sim.step()
            wall += time.perf_counter() - t0
            iterations += report.iterations
        best = min(best, wall)
    return {"value": 1e6 * best / steps, "steps": steps, "repeats": repeats,
            "mean_iterations": iterations / steps, "n_nodes": loop.arm.n_nodes,
            "dt_s": loop.arm.dt, "replay_exact": bool(np.array_equal(sim.strains, final))}


def _load_average() -> float:
    import os

    return round(os.getloadavg()[0], 2)


def _merge(figures: dict, part: dict, source: str) -> None:
    """Add one part's figures; a name two parts both give would silently replace a measured
    figure (or the ``machine`` entry) in the file, so it is an error."""
    clash = sorted(figures.keys() & part.keys())
    if clash:
        raise ValueError(f"soft-arm bench: {source} gives figures already measured: {clash}")
    figures.update(part)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="soft-arm bench", description=__doc__)
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    p.add_argument("--only", choices=("core", "closed_loop", "system"), nargs="*",
                   default=["core", "closed_loop", "system"])
    p.add_argument("--system-only", action="store_true",
                   help="the DDS floor and the lockstep runs side by side, the in-process rates "
                        "and rod_step_us (no rod-core suite, no real-time or soak runs)")
    p.add_argument("--system-parts", nargs="+", default=None,
                   choices=("floor", "lockstep", "realtime", "soak"),
                   help="only these runs of the distributed system (default: all of them; with "
                        "--system-only: floor and lockstep)")
    p.add_argument("--quick", action="store_true", help="shorter runs (rough figures)")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    # the one "machine" entry: the parts' figures below carry none of their own
    figures: dict = {"machine": {"python": platform.python_version(),
                                 "cpu": platform.processor() or platform.machine(),
                                 "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                                 "load_average_before": _load_average()}}
    only = ["closed_loop", "system"] if args.system_only else args.only
    if "core" in only:
        from cosserat_sim.bench import run_core_benchmarks

        _merge(figures, run_core_benchmarks(quick=args.quick), "the rod core")
    if "closed_loop" in only:
        _merge(figures, closed_loop_figures(5.0 if args.quick else 30.0), "the closed loop")
        figures["rod_step_us"] = rod_step_figures(ROD_STEPS_QUICK if args.quick else ROD_STEPS)
    if "system" in only:
        try:
            from .system_bench import run_system_benchmarks
        except ImportError as exc:
            figures["system"] = f"not available: {exc}"
        else:
            parts = tuple(args.system_parts) if args.system_parts else \
                ("floor", "lockstep") if args.system_only else \
                ("floor", "lockstep", "realtime", "soak")
            _merge(figures, run_system_benchmarks(quick=args.quick, only=parts), "the system")
    figures["machine"].update(load_average_after=_load_average(),
                              wall_s=round(time.monotonic() - t0, 1))
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
        print(f"wrote {args.json}")
    return 0
