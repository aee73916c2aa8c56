"""`soft-arm reproduce`: every scenario x preset x control mode, one markdown table.

Modes: active_stress implicit, active_stress sampled, distributed_load implicit (paper-literal),
plus one run with a failed segment. Every mode runs twice: from rest (the default: passive
equilibrium, reference ramped in, scored after the settling time) and `initial=reference` (the
paper's start on the t_0 reference, scored over the whole run). Each run also writes its own
metrics.json and figures; `summary.md` is docs/results.md's table (hydrogel, active_stress, sampled,
default gains).
"""
from __future__ import annotations

import argparse
import json
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from segment_controller.law import GAIN_PRESETS

from .experiment import INITIAL_CONDITIONS, RunSettings, run
from .figures import write_figures
from .metrics import TARGET_NRMSE_PERCENT

#: the paper's reported NRMSE (%), Figs. 2-6 captions
PAPER_NRMSE = {
    "bending": {"ux": 5.0, "uy": 5.3},
    "torsion": {"uz": 4.54},
    "shear": {"vx": 6.15, "vy": 6.3},
    "extension": {"vz": 1.3},
}
#: the targets for active_stress on hydrogel and silicone_paper: half the paper's figures, per
#: component (soft_arm.metrics.TARGET_NRMSE_PERCENT)
TARGET_NRMSE = TARGET_NRMSE_PERCENT
#: the hardware-true plant issue's shape targets (hydrogel, sampled, default gains, from rest)
TARGET_TIP_ORIENTATION_DEG = 0.5
TARGET_BACKBONE_PERCENT_L = 0.5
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
    start = "" if s.initial == "rest" else f"_{s.initial}"
    return f"{s.scenario}-{s.arm}-{s.actuation}-{s.timing}-{gains_name(s)}{amp}{tail}{start}"


def _one(args) -> dict:
    settings, out_dir, figures = args
    d = out_dir / _name(settings)
    try:
        result = run(settings)
    except Exception as exc:  # a failed run is a result of the table, with its reason
        return {"name": _name(settings), "settings": settings,
                "error": f"{type(exc).__name__}: {exc}",
                "trace": traceback.format_exc(limit=3)}
    result.save(d)
    if figures:
        write_figures(result.time, result.strain, result.reference, result.actuation,
                      result.positions, result.arm, settings.scenario, d)
    m = result.metrics()
    return {"name": _name(settings), "settings": settings, "metrics": m}


def plan(scenarios=SCENARIO_ORDER, arms=ARMS, duration: float | None = None,
         initials=INITIAL_CONDITIONS) -> list[RunSettings]:
    runs = [RunSettings(scenario=sc, arm=arm, actuation=act, timing=tim, duration=duration,
                        gains=GAIN_PRESETS[g], initial=initial)
            for sc in scenarios for arm in arms for act, tim, g in MODES for initial in initials]
    runs.append(RunSettings(**{**FAILED_SEGMENT_RUN.__dict__, "duration": duration}))
    return runs


def shear_amplitude_sweep(arm: str, duration: float | None) -> list[RunSettings]:
    """Shear runs at decreasing amplitude scales, to find the largest one an arm can follow."""
    return [RunSettings(scenario="shear", arm=arm, actuation="active_stress", timing="sampled",
                        amplitude_scale=a, duration=duration, gains=GAIN_PRESETS["integral"])
            for a in (10, 7, 5, 3, 2, 1.5, 1, 0.5)]


def _fmt(x) -> str:
    return "" if x is None else f"{x:.4g}"


def table(results: list[dict]) -> str:
    """Every run: NRMSE after the settling time (the paper's metric; over the whole run for a
    start on the reference), the whole-run NRMSE, and the shape errors after settling."""
    lines = ["| scenario | arm | actuation | timing | gains | start | component | NRMSE % | "
             "whole run % | paper % | target % | tip orientation deg | backbone max % L | "
             "mean iters |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        s: RunSettings = r["settings"]
        label = s.timing + (f" (segment {s.fail_segment} failed)" if s.fail_segment else "")
        arm = s.arm + (f" (amplitude x{s.amplitude_scale:g})" if s.amplitude_scale else "")
        targeted = s.actuation == "active_stress" and not s.fail_segment \
            and s.arm in ("hydrogel", "silicone_paper")
        head = f"| {s.scenario} | {arm} | {s.actuation} | {label} | {gains_name(s)} | {s.initial} "
        if "error" in r:
            lines.append(head + f"| - | failed: {r['error'].splitlines()[0][:140]} | | | | | | | |")
            continue
        m = r["metrics"]
        shape = m.get("shape", {})
        for comp, paper in PAPER_NRMSE[s.scenario].items():
            val = m["nrmse_percent"].get(comp)
            target = TARGET_NRMSE[comp] if targeted else None
            ok = "" if target is None or val is None else (" ✓" if val <= target else " ✗")
            lines.append(head + f"| {comp} | {_fmt(val)}{ok} | "
                         f"{_fmt(m['nrmse_percent_whole_run'].get(comp))} | {paper} | "
                         f"{target if target else ''} | "
                         f"{_fmt(shape.get('tip_orientation_error_max_deg'))} | "
                         f"{_fmt(shape.get('backbone_max_error_percent_L'))} | "
                         f"{m['solver']['mean_iterations']:.2f} |")
    return "\n".join(lines)


def summary(results: list[dict], arm: str = "hydrogel") -> str:
    """docs/results.md's table: per scenario, hydrogel, active_stress, sampled, default gains; from
    rest (after settling) with the shape errors, the paper's figure, and the paper's start."""
    from segment_controller.law import DEFAULT_GAINS

    def pick(scenario, initial):
        for r in results:
            s = r["settings"]
            if (s.scenario, s.arm, s.actuation, s.timing, gains_name(s), s.initial,
                    s.fail_segment, s.amplitude_scale) == (scenario, arm, "active_stress",
                                                           "sampled", DEFAULT_GAINS, initial,
                                                           None, None):
                return r.get("metrics")
        return None

    lines = ["| scenario | component | paper % | from rest, after settling % | target % | "
             "tip orientation deg | backbone max % L | mass drift | start on the reference "
             "(paper's start) % | its tip orientation deg | its backbone max % L |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for scenario in SCENARIO_ORDER:
        rest, ref = pick(scenario, "rest"), pick(scenario, "reference")
        if rest is None and ref is None:
            continue
        for comp, paper in PAPER_NRMSE[scenario].items():
            cells = [scenario, comp, f"{paper}"]
            for m, with_target in ((rest, True), (ref, False)):
                if m is None:
                    cells += ["-"] * (5 if with_target else 3)
                    continue
                val = m["nrmse_percent"].get(comp)
                shape = m.get("shape", {})
                tip = shape.get("tip_orientation_error_max_deg")
                bb = shape.get("backbone_max_error_percent_L")
                if with_target:
                    t = TARGET_NRMSE[comp]
                    cells += [f"{_fmt(val)}{' ✓' if val is not None and val <= t else ' ✗'}",
                              f"{t}",
                              _fmt(tip) + (" ✓" if tip is not None
                                           and tip <= TARGET_TIP_ORIENTATION_DEG else " ✗"),
                              _fmt(bb) + (" ✓" if bb is not None
                                          and bb <= TARGET_BACKBONE_PERCENT_L else " ✗"),
                              f"{m.get('mass_drift_relative', float('nan')):.1e}"]
                else:
                    cells += [_fmt(val), _fmt(tip), _fmt(bb)]
            lines.append("| " + " | ".join(cells) + " |")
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
    for arm in ("silicone_paper", "silicone_rubber"):
        if "shear" in args.scenarios and arm in args.arms:
            runs += shear_amplitude_sweep(arm, args.duration)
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
    (args.out / "summary.md").write_text(summary(results) + "\n")
    (args.out / "results.json").write_text(json.dumps(
        [{"name": r["name"], "error": r.get("error"),
          "nrmse_percent": r.get("metrics", {}).get("nrmse_percent"),
          "nrmse_percent_whole_run": r.get("metrics", {}).get("nrmse_percent_whole_run"),
          "shape": r.get("metrics", {}).get("shape"),
          "off_axis_rms": r.get("metrics", {}).get("off_axis_rms"),
          "mass_drift_relative": r.get("metrics", {}).get("mass_drift_relative"),
          "per_segment": r.get("metrics", {}).get("nrmse_percent_per_segment"),
          "solver": r.get("metrics", {}).get("solver")} for r in results], indent=2))
    print(md)
    print(summary(results))
    print(f"wrote {args.out}/table.md, summary.md, results.json")
    return 0
