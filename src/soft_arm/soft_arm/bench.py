"""`soft-arm bench`: the project's benchmark figures (a benchmark, not a test: no pass/fail).

Rod core (cosserat_sim.bench): Till's cantilever, the hydrogel arm passive and active, scaling in N.
In-process closed loop: steps/s of the bending scenario with eight controllers, both timings.
Distributed system (soft_arm.system_bench): lockstep steps/s of the full system and real-time
deadline misses, and the memory growth of every process over a long lockstep soak.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path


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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="soft-arm bench", description=__doc__)
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    p.add_argument("--only", choices=("core", "closed_loop", "system"), nargs="*",
                   default=["core", "closed_loop", "system"])
    p.add_argument("--quick", action="store_true", help="shorter runs (rough figures)")
    args = p.parse_args(argv)
    figures: dict = {"machine": {"python": platform.python_version(), "cpu": platform.processor(),
                                 "date": time.strftime("%Y-%m-%d %H:%M:%S")}}
    if "core" in args.only:
        from cosserat_sim.bench import run_core_benchmarks

        figures.update(run_core_benchmarks(quick=args.quick))
    if "closed_loop" in args.only:
        figures.update(closed_loop_figures(5.0 if args.quick else 30.0))
    if "system" in args.only:
        try:
            from .system_bench import run_system_benchmarks
        except ImportError as exc:
            figures["system"] = f"not available: {exc}"
        else:
            figures.update(run_system_benchmarks(quick=args.quick))
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
        print(f"wrote {args.json}")
    return 0
