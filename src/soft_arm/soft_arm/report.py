"""`soft-arm report BAG`: metrics.json and figures computed from a recorded bag alone.

Works for a simulated run and for a run on real hardware alike: it reads only the wire contract's
topics (per-segment state, command and reference, the backbone poses and /diagnostics).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from arm_interface import wire

from .bag_series import BagSeries, read_series  # noqa: F401 - re-exported (tests, users)
from .completeness import check, summary
from .metrics import default_settling_time, nrmse, nrmse_by_segment

#: exit statuses: the bag is incomplete (no --allow-incomplete); it cannot be reported at all
EXIT_INCOMPLETE = 1
EXIT_UNREADABLE = 2


def scored_scenario(series: BagSeries):
    """The paper's reference (no ramp-in) the run is scored against, rebuilt from the reference
    node's ``<ns>/scenario`` JSON; None when the bag has none (a reference of its own: the
    recorded reference is scored, without shape metrics). Raises ValueError on a bad JSON."""
    info = series.scenario
    if not info:
        return None
    from arm_interface.config import ConfigError, load_arm
    from reference_gen.scenarios import get_scenario

    try:
        overrides = {"n_nodes": int(info["n_nodes"]), "dt": float(info["dt"])}
        if info.get("actuation"):
            overrides["actuation_model"] = str(info["actuation"])
        arm = load_arm(str(info["arm"]), **overrides)
        if float(info.get("tip_radius", 0.0)) > 0.0:
            arm = arm.replace(tip_radius=float(info["tip_radius"]))
        return get_scenario(str(info["scenario"]), arm,
                            amplitude_scale=float(info["amplitude_scale"]),
                            duration=float(info["duration"]))
    except (KeyError, TypeError, ConfigError) as exc:
        raise ValueError(f"the recorded scenario description is unusable: {exc}") from None


def metrics_from_series(series: BagSeries) -> dict:
    """metrics.json content from a bag, the same metrics as an in-process run's
    (soft_arm.experiment.scored_metrics) when the bag holds the scenario: NRMSE against the
    paper's reference after the settling time and over the whole run, shape, off-axis, mass
    drift. Without it: NRMSE against the recorded reference over the samples where both exist."""
    from .experiment import scored_metrics

    nodes = np.arange(1, series.n_nodes + 1)
    scenario = scored_scenario(series)
    full = np.isfinite(series.strain[:, 1:]).all(axis=(1, 2))
    if scenario is not None:
        if not full[1:].any():
            raise ValueError("the bag has no sample with a full state after t_0")
        keep = np.flatnonzero(full)
        time = series.time[keep]
        reference = scenario.evaluate(time, np.arange(series.n_nodes + 1))[0]
        quaternions = series.quaternions[keep] if series.quaternions is not None else None
        positions = series.positions[keep]
        if quaternions is not None and not (np.isfinite(quaternions).all()
                                            and np.isfinite(positions).all()):
            quaternions = None  # backbone samples missing: no shape metrics
        settling = default_settling_time(scenario.duration, "rest")
        base = scored_metrics(time, series.strain[keep], reference, positions, quaternions,
                              series.mass, scenario.arm, scenario, settling)
        base["settings"] = {"settling_time_s": settling, "initial": "rest",
                            "scenario": scenario.name, "scored_against": "the paper's reference"
                            " rebuilt from <ns>/scenario (no ramp-in)"}
        ok = np.zeros_like(full)
        ok[keep[1:]] = True
    else:
        ok = full & np.isfinite(series.reference[:, 1:]).all(axis=(1, 2))
        ok[0] = False  # t_0 is the initial condition, as in the in-process metrics
        if not ok.any():
            raise ValueError("the bag has no sample with both a full state and a reference")
        s, r = series.strain[ok][:, 1:], series.reference[ok][:, 1:]
        per_segment = series.n_nodes // max(series.n_segments, 1)
        per = nrmse(s, r, nodes)
        seg = nrmse_by_segment(s, r, nodes, lambda j: (j - 1) // per_segment + 1)
        base = {
            "nrmse_percent": {c: v.mean_percent for c, v in per.items()},
            "nrmse_percent_per_node": {c: v.as_dict()["per_node_percent"]
                                       for c, v in per.items()},
            "nrmse_percent_per_segment": {str(k): v for k, v in seg.items()},
            "settings": {"scored_against": "the recorded reference (no <ns>/scenario)"},
        }
        if series.mass is not None:
            base["mass_drift_relative"] = float(
                np.max(np.abs(series.mass - series.mass[0])) / series.mass[0])
    missing_commands = int(np.isnan(series.actuation[1:, 1:, 0]).any(axis=1).sum())
    errors = [d for d in series.diagnostics if d.get("level", 0) >= 2]
    # the simulator's (driver's) last status; the recorder publishes its own on /diagnostics
    driver = [d for d in series.diagnostics if d.get("name") != "soft_arm/recorder"]
    last = driver[-1] if driver else {}
    return {
        **base,
        "samples": int(ok.sum()),
        "t_start_s": float(series.time[0]),
        "t_end_s": float(series.time[-1]),
        "samples_without_full_command": missing_commands,
        "malformed_commands_recorded": series.malformed_commands,
        "stopped_with_error": errors[-1] if errors else None,
        "last_diagnostics": last,
        "description": series.description,
    }


class ReportError(RuntimeError):
    """The report cannot be made; ``str()`` is one line, ``status`` the exit status."""

    def __init__(self, message: str, status: int = EXIT_UNREADABLE):
        super().__init__(message)
        self.status = status


def _write_json_atomically(path: Path, data: dict) -> None:
    """metrics.json appears whole or not at all: written beside, then renamed over."""
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_report(bag: Path, out_dir: Path, namespace: str = wire.DEFAULT_NAMESPACE,
                 figures: bool = True, allow_incomplete: bool = False) -> dict:
    """Write metrics.json (and figures) for a bag into out_dir; returns the metrics.

    Raises ReportError (one line) when the bag cannot be read, holds nothing to score, or is
    incomplete (see soft_arm.completeness) without ``allow_incomplete``; then nothing is written.
    metrics.json is written last and atomically, so its presence means the report finished;
    with ``allow_incomplete`` it says ``"complete": false`` and lists what is missing.
    """
    from cosserat_sim.ros.bag_writer import BagError

    bag, out_dir = Path(bag), Path(out_dir)
    try:
        series = read_series(bag, namespace)
    except (BagError, ValueError, OSError) as exc:
        raise ReportError(f"cannot read {bag}: {_one_line(exc)}") from None
    completeness = check(series, str(bag), namespace)
    if not completeness.complete and not allow_incomplete:
        raise ReportError(f"incomplete bag {bag}: {summary(completeness.problems)}; "
                          f"--allow-incomplete scores what was recorded", EXIT_INCOMPLETE)
    try:
        metrics = metrics_from_series(series)
    except ValueError as exc:
        raise ReportError(f"nothing to score in {bag}: {exc}") from None
    metrics.update(complete=completeness.complete, missing=completeness.problems,
                   completeness=completeness.details)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"cannot create --out {out_dir}: {exc.strerror or exc}") from None
    if figures:
        metrics["figures"] = _figures(series, metrics, out_dir)
    try:
        _write_json_atomically(out_dir / "metrics.json", metrics)
    except OSError as exc:
        raise ReportError(f"cannot write {out_dir / 'metrics.json'}: {exc.strerror or exc}") \
            from None
    return metrics


def _figures(series: BagSeries, metrics: dict, out_dir: Path) -> list[str]:
    """The figures written (names); each one that cannot be drawn is one line on stderr."""
    from arm_interface.config import ConfigError, load_arm

    from .figures import write_figures

    desc = series.description or {}
    try:
        arm = load_arm(str(desc.get("arm", "hydrogel"))).replace(
            n_nodes=series.n_nodes, n_segments=max(series.n_segments, 1),
            actuation_model=desc.get("actuation_model", "active_stress"))
    except (ConfigError, ValueError, TypeError) as exc:
        print(f"soft-arm report: warning: no figures: the arm of the bag: {_one_line(exc)}",
              file=sys.stderr)
        return []
    act = np.where(np.isfinite(series.actuation), series.actuation, np.nan)
    written = write_figures(series.time, series.strain, series.reference, act, series.positions,
                            arm, desc.get("scenario", _guess_scenario(metrics)), out_dir,
                            prog="soft-arm report")
    return [p.name for p in written]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _guess_scenario(metrics: dict) -> str:
    comps = set(metrics["nrmse_percent"])
    for name, tracked in (("bending", {"ux", "uy"}), ("torsion", {"uz"}), ("shear", {"vx", "vy"}),
                          ("extension", {"vz"})):
        if tracked <= comps:
            return name
    return "bending"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="soft-arm report", description=__doc__.split("\n")[0],
        epilog=f"Exit status: 0 done; {EXIT_INCOMPLETE} the bag is incomplete (nothing written "
               f"unless --allow-incomplete); {EXIT_UNREADABLE} the bag cannot be reported "
               f"(nothing written).")
    p.add_argument("bag", type=Path, help="rosbag2 directory (metadata.yaml + .mcap)")
    p.add_argument("--out", type=Path, default=None, help="default: <bag>/../report")
    p.add_argument("--namespace", default=wire.DEFAULT_NAMESPACE)
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="score an incomplete bag (metrics.json then says \"complete\": false)")
    args = p.parse_args(argv)
    out = args.out or args.bag.parent / "report"
    try:
        m = write_report(args.bag, out, args.namespace, figures=not args.no_figures,
                         allow_incomplete=args.allow_incomplete)
    except ReportError as exc:
        print(f"soft-arm report: error: {exc}", file=sys.stderr)
        return exc.status
    skipped = {k: v for k, v in m["completeness"]["skipped_messages"].items() if v}
    if skipped:
        print(f"soft-arm report: warning: skipped malformed messages {skipped}", file=sys.stderr)
    if not m["complete"]:
        print(f"soft-arm report: warning: incomplete bag: {summary(m['missing'])}",
              file=sys.stderr)
    print(json.dumps({"nrmse_percent": m["nrmse_percent"], "samples": m["samples"],
                      "complete": m["complete"], "stopped_with_error": m["stopped_with_error"]},
                     indent=2))
    print(f"wrote {out}/metrics.json")
    return 0
