"""`soft-arm reproduce`: every scenario x preset x control mode, one markdown table.

Modes: active_stress implicit, active_stress sampled, distributed_load implicit (paper-literal),
plus one run with a failed segment. Each run also writes its own metrics.json and figures.
"""
from __future__ import annotations

import argparse
import json
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from segment_controller.law import GAIN_PRESETS

from .experiment import RunSettings, run
from .figures import write_figures

#: the paper's reported NRMSE (%), Figs. 2-6 captions
PAPER_NRMSE = {
    "bending": {"ux": 5.0, "uy": 5.3},
    "torsion": {"uz": 4.54},
    "shear": {"vx": 6.15, "vy": 6.3},
    "extension": {"vz": 1.3},
}
#: issue 3's targets for active_stress on hydrogel and silicone_paper: half the paper's figures
TARGET_NRMSE = {"bending": 2.5, "torsion": 2.27, "shear": 3.1, "extension": 0.65}
SCENARIO_ORDER = ("bending", "torsion", "shear", "extension")
ARMS = ("hydrogel", "silicone_paper", "silicone_rubber")
#: (actuation, timing, gain preset)
MODES = (("active_stress", "implicit", "paper"), ("active_stress", "sampled", "paper"),
         ("active_stress", "implicit", "integral"), ("active_stress", "sampled", "integral"),
         ("distributed_load", "implicit", "paper"))
FAILED_SEGMENT_RUN = RunSettings(scenario="bending", arm="hydrogel", actuation="active_stress",
                                 timing="sampled", fail_segment=4,
                                 gains=GAIN_PRESETS["integral"])


def gains_name(s: RunSettings) -> str:
    for name, g in GAIN_PRESETS.items():
        if g == s.gains:
            return name
    return "custom"


def _name(s: RunSettings) -> str:
    tail = f"_fail{s.fail_segment}" if s.fail_segment else ""
    amp = f"_amp{s.amplitude_scale:g}" if s.amplitude_scale is not None else ""
    return f"{s.scenario}-{s.arm}-{s.actuation}-{s.timing}-{gains_name(s)}{amp}{tail}"


def _one(args) -> dict:
    settings, out_dir, figures = args
    d = out_dir / _name(settings)
    try:
        result = run(settings)
    except Exception as exc:  # a failed run is a result of the table, with its reason
        return {"name": _name(settings), "settings": settings, "error": f"{type(exc).__name__}: {exc}",
                "trace": traceback.format_exc(limit=3)}
    result.save(d)
    if figures:
        write_figures(result.time, result.strain, result.reference, result.actuation,
                      result.positions, result.arm, settings.scenario, d)
    m = result.metrics()
    return {"name": _name(settings), "settings": settings, "metrics": m}


def plan(scenarios=SCENARIO_ORDER, arms=ARMS, duration: float | None = None) -> list[RunSettings]:
    runs = [RunSettings(scenario=sc, arm=arm, actuation=act, timing=tim, duration=duration,
                        gains=GAIN_PRESETS[g])
            for sc in scenarios for arm in arms for act, tim, g in MODES]
    runs.append(RunSettings(**{**FAILED_SEGMENT_RUN.__dict__, "duration": duration}))
    return runs


def shear_amplitude_sweep(arm: str, duration: float | None) -> list[RunSettings]:
    """Shear runs at decreasing amplitude scales, to find the largest one an arm can follow."""
    return [RunSettings(scenario="shear", arm=arm, actuation="active_stress", timing="sampled",
                        amplitude_scale=a, duration=duration, gains=GAIN_PRESETS["integral"])
            for a in (10, 7, 5, 3, 2, 1.5, 1, 0.5)]


def table(results: list[dict]) -> str:
    lines = ["| scenario | arm | actuation | timing | gains | component | NRMSE % | paper % | "
             "target % | mean iters |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        s: RunSettings = r["settings"]
        label = s.timing + (f" (segment {s.fail_segment} failed)" if s.fail_segment else "")
        arm = s.arm + (f" (amplitude x{s.amplitude_scale:g})" if s.amplitude_scale else "")
        target = TARGET_NRMSE[s.scenario] if s.actuation == "active_stress" and not s.fail_segment \
            and s.arm in ("hydrogel", "silicone_paper") else None
        if "error" in r:
            lines.append(f"| {s.scenario} | {arm} | {s.actuation} | {label} | {gains_name(s)} "
                         f"| - | failed: {r['error'].splitlines()[0][:140]} | | | |")
            continue
        m = r["metrics"]
        for comp, paper in PAPER_NRMSE[s.scenario].items():
            val = m["nrmse_percent"].get(comp)
            ok = "" if target is None or val is None else (" ✓" if val <= target else " ✗")
            lines.append(f"| {s.scenario} | {arm} | {s.actuation} | {label} | {gains_name(s)} "
                         f"| {comp} | "
                         f"{val:.4g}{ok} | {paper} | {target if target else ''} | "
                         f"{m['solver']['mean_iterations']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="soft-arm reproduce", description=__doc__)
    p.add_argument("--out", type=Path, default=Path("out/reproduce"))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--duration", type=float, default=None, help="shorten every run (s)")
    p.add_argument("--scenarios", nargs="*", default=list(SCENARIO_ORDER))
    p.add_argument("--arms", nargs="*", default=list(ARMS))
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    runs = plan(args.scenarios, args.arms, args.duration)
    if "shear" in args.scenarios and "silicone_rubber" in args.arms:
        runs += shear_amplitude_sweep("silicone_rubber", args.duration)
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [(s, args.out, not args.no_figures) for s in runs]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = []
        for r in pool.map(_one, jobs):
            status = r.get("error") or json.dumps(r["metrics"]["nrmse_percent"])
            print(f"{r['name']}: {status}", flush=True)
            results.append(r)
    md = table(results)
    (args.out / "table.md").write_text(md + "\n")
    (args.out / "results.json").write_text(json.dumps(
        [{"name": r["name"], "error": r.get("error"),
          "nrmse_percent": r.get("metrics", {}).get("nrmse_percent"),
          "per_segment": r.get("metrics", {}).get("nrmse_percent_per_segment"),
          "solver": r.get("metrics", {}).get("solver")} for r in results], indent=2))
    print(md)
    print(f"wrote {args.out}/table.md")
    return 0
