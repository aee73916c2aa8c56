"""`soft-arm report BAG`: metrics.json and figures computed from a recorded bag alone.

Works for a simulated run and for a run on real hardware alike: it reads only the wire contract's
topics (per-segment state, command and reference, the backbone poses and /diagnostics), in every
form a driver may publish its states (docs/hardware_driver.md section 2): full sensing, sparse
channels (each scored against the reference averaged over its nodes), no strain rates, and gaps
(counted per segment in ``sensing``, never interpolated). A metric that cannot be computed from
what was recorded (the shape without a backbone) is null, with the reason in ``not_computed``.
Beside the paper's NRMSE, which skips a component whose reference does not vary,
``nrmse_percent_all_components`` scores every component, and ``shape_settling`` is the shape
inside the settling window that ``shape`` skips (soft_arm.complete_scores).

The run's reference and settling time come from the reference node's ``<ns>/scenario``. A bag
without it is refused (one line, exit 2): scored anyway, it would be scored with a settling time
that is not the run's (none, from t_0) against the recorded reference, and nothing would say so.
``--allow-no-scenario`` scores such a bag (a reference that is none of the paper's scenarios)
against its recorded reference from t_0, no settling time, no shape.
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
from .complete_scores import nrmse_all_components, settling_rows, shape_settling
from .completeness import check, summary
from .metrics import default_settling_time, nrmse, nrmse_by_segment
from .sensed_metrics import channel_reference, sensed_metrics, spread_over_nodes

#: exit statuses: the bag is incomplete (no --allow-incomplete); it cannot be reported at all
EXIT_INCOMPLETE = 1
EXIT_UNREADABLE = 2
#: name prefix of a segment controller's own /diagnostics statuses (its index follows)
CONTROLLER_STATUS_PREFIX = "soft_arm/segment_controller_"
#: the gains a controller reports after a live retune (segment_controller.law.ControlGains)
GAIN_NAMES = ("p1", "v1", "p2", "v2", "km1", "km2", "i1", "i2")


class NoScenario(ValueError):
    """The bag has no ``<ns>/scenario``, and scoring against the recorded reference from t_0 was
    not asked for."""


def scored_scenario(series: BagSeries, ramped: bool = False):
    """The paper's reference (no ramp-in) the run is scored against, rebuilt from the reference
    node's ``<ns>/scenario`` JSON; None when the bag has none (a reference of its own: the
    recorded reference is scored, without shape metrics). Raises ValueError on a bad JSON.
    ``ramped``: the reference as the reference node published it, with its ramp-in (what the
    arm is asked to follow inside the settling window, where ``shape_settling`` scores it)."""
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
        if "source" in info:  # a goal run or a trajectory: the source rebuilds itself
            from reference_gen.sources import build_source

            source = build_source(info["source"], arm)
            return source if ramped else source.without_ramp()
        ramp = {"ramp_time": float(info.get("ramp_time", 0.0))} if ramped else {}
        return get_scenario(str(info["scenario"]), arm,
                            amplitude_scale=float(info["amplitude_scale"]),
                            duration=float(info["duration"]), **ramp)
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise ValueError(f"the recorded scenario description is unusable: {exc}") from None


def metrics_from_series(series: BagSeries, allow_no_scenario: bool = False) -> dict:
    """metrics.json content from a bag, the same metrics as an in-process run's
    (soft_arm.metrics.scored_metrics) when the bag holds the scenario: NRMSE against the
    paper's reference after the settling time and over the whole run, shape, off-axis, mass
    drift. Without it, only with ``allow_no_scenario`` (else NoScenario): NRMSE against the
    recorded reference over the samples where both exist, from t_0.

    Under full sensing without gaps every node is scored (as in-process); otherwise (sparse
    channels, gaps) every sensed channel against the reference averaged over its nodes, over the
    samples it has (soft_arm.sensed_metrics). ``sensing`` says which, with the channels and the
    gaps per segment; a metric that cannot be computed from what was recorded is null, with its
    reason in ``not_computed``.
    """
    scenario = scored_scenario(series)
    if scenario is None and not allow_no_scenario:
        raise NoScenario("the scenario the run's settling time and reference come from")
    if series.full_sensing:
        base, ok = _node_metrics(series, scenario)
    else:
        base, ok = _channel_metrics(series, scenario)
    missing_commands = int(np.isnan(series.actuation[1:, 1:, 0]).any(axis=1).sum())
    errors = [d for d in series.diagnostics if d.get("level", 0) >= 2]
    # the simulator's (driver's) last status; the recorder and the controllers publish their own
    driver = [d for d in series.diagnostics if d.get("name") != "soft_arm/recorder"
              and not str(d.get("name", "")).startswith(CONTROLLER_STATUS_PREFIX)]
    last = driver[-1] if driver else {}
    if series.goal_statuses or (series.scenario or {}).get("scenario") == "goal":
        from .goal_report import goal_metrics

        base["goals"] = goal_metrics(series, scenario.arm if scenario is not None else None)
    return {
        **base,
        "sensing": _sensing(series),
        "samples": int(ok.sum()),
        "t_start_s": float(series.time[0]),
        "t_end_s": float(series.time[-1]),
        "samples_without_full_command": missing_commands,
        "malformed_commands_recorded": series.malformed_commands,
        "stopped_with_error": errors[-1] if errors else None,
        "last_diagnostics": last,
        "gain_changes": _gain_changes(series),
        "description": series.description,
    }


def _gain_changes(series: BagSeries) -> list[dict]:
    """Live retunes the controllers reported (``ros2 param set``), in order: the segment, the
    sample after which the new gains took effect (s) and the gains then in effect."""
    out = []
    for d in series.diagnostics:
        name = str(d.get("name", ""))
        if not name.startswith(CONTROLLER_STATUS_PREFIX) or "gains_set_after_t_s" not in d:
            continue
        try:
            out.append({"segment": int(name[len(CONTROLLER_STATUS_PREFIX):]),
                        "after_t_s": float(d["gains_set_after_t_s"]),
                        "gains": {k: float(d[k]) for k in GAIN_NAMES if k in d}})
        except ValueError:
            continue
    return out


def _node_metrics(series: BagSeries, scenario) -> tuple[dict, np.ndarray]:
    """(metrics, scored rows) of a bag with every node's state at every sample."""
    from .metrics import scored_metrics

    nodes = np.arange(1, series.n_nodes + 1)
    full = np.isfinite(series.strain[:, 1:]).all(axis=(1, 2))
    if scenario is None:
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
            **nrmse_all_components(s, r, _length(series)),
            **_no_shape(NO_SCENARIO),
        }
        base.update(_mass_drift(series))
        return base, ok
    if not full[1:].any():
        raise ValueError("the bag has no sample with a full state after t_0")
    if scenario.arm.n_nodes != series.n_nodes:
        raise ValueError(f"the states cover N = {series.n_nodes} nodes, the run's scenario is "
                         f"of an arm with N = {scenario.arm.n_nodes}: not comparable")
    keep = np.flatnonzero(full)
    time = series.time[keep]
    reference = scenario.evaluate(time, np.arange(series.n_nodes + 1))[0]
    quaternions = series.quaternions[keep] if series.quaternions is not None else None
    positions = series.positions[keep]
    whole_backbone = quaternions is not None and bool(
        np.isfinite(quaternions).all() and np.isfinite(positions).all())
    settling = default_settling_time(scenario.duration, "rest")
    base = scored_metrics(time, series.strain[keep], reference, positions,
                          quaternions if whole_backbone else None, series.mass, scenario.arm,
                          scenario, settling)
    dt = scenario.arm.dt
    scored = ~settling_rows(time, settling, dt)
    scored[0] = False
    base.update(nrmse_all_components(series.strain[keep][scored][:, 1:],
                                     reference[scored][:, 1:], scenario.arm.length))
    if whole_backbone:
        base.update(not_computed={}, shape_source=_shape_source(series, int(scored.sum()), 0))
        base["shape_settling"], why = shape_settling(scored_scenario(series, ramped=True), time,
                                                     positions, quaternions, settling, dt)
        if why is not None:
            base["not_computed"]["shape_settling"] = why
    else:  # the backbone is missing at some samples: the shape from those that have it
        base.update(_shape(series, scenario, keep, settling))
    base["settings"] = {"settling_time_s": settling, "initial": "rest",
                        "scenario": scenario.name, "scored_against": "the paper's reference"
                        " rebuilt from <ns>/scenario (no ramp-in)"}
    ok = np.zeros_like(full)
    ok[keep[1:]] = True
    return base, ok


def _channel_metrics(series: BagSeries, scenario) -> tuple[dict, np.ndarray]:
    """(metrics, rows with a sensed sample) of a bag with sparse channels or gaps."""
    rows = np.arange(len(series.time))
    if scenario is not None:
        reference = scenario.evaluate(series.time, np.arange(series.n_nodes + 1))[0]
        settling = default_settling_time(scenario.duration, "rest")
        against = "the paper's reference rebuilt from <ns>/scenario (no ramp-in)"
    else:
        reference, settling = series.reference, 0.0
        against = "the recorded reference (no <ns>/scenario)"
    dt = float((series.description or {}).get("dt", 0.0) or 0.0)
    measured = series.channel_strain
    sensed_reference = channel_reference(reference, series.channels)
    base = sensed_metrics(series.time, measured, sensed_reference, series.channels, settling, dt)
    scored = ~settling_rows(series.time, settling, dt)
    scored[0] = False
    base.update(nrmse_all_components(measured[scored], sensed_reference[scored],
                                     scenario.arm.length if scenario is not None
                                     else _length(series)))
    base["settings"] = {"settling_time_s": settling,
                        "scored_against": against + ", each sensed channel against it averaged "
                        "over the channel's nodes (what its controller tracks)"}
    if scenario is not None:
        base["settings"].update(initial="rest", scenario=scenario.name)
        base.update(_shape(series, scenario, rows, settling))
    else:
        base.update(_no_shape(NO_SCENARIO))
    base.update(_mass_drift(series))
    ok = np.isfinite(measured).any(axis=(1, 2))
    ok[0] = False
    return base, ok


NO_SCENARIO = ("no <ns>/scenario in the bag: there is no reference backbone to compare the "
               "shape with")


def _length(series: BagSeries) -> float | None:
    """The arm's length L (m) from the bag's description, None when it does not say."""
    length = (series.description or {}).get("length")
    return float(length) if isinstance(length, (int, float)) and length > 0 else None


def _no_shape(reason: str) -> dict:
    return {"shape": None, "shape_whole_run": None, "shape_settling": None,
            "not_computed": {"shape": reason, "shape_whole_run": reason,
                             "shape_settling": reason}}


def _shape(series: BagSeries, scenario, rows: np.ndarray, settling: float) -> dict:
    """shape / shape_whole_run from the recorded backbone at ``rows`` (sample indices, the
    first one t_0), or null with the reason when no scored sample has the whole backbone."""
    from .shape import shape_metrics

    time = series.time[rows]
    p, q = series.positions[rows], series.quaternions[rows]
    have = np.isfinite(p).all(axis=(1, 2)) & np.isfinite(q).all(axis=(1, 2))
    have[0] = False  # t_0 is the initial condition
    dt = float((series.description or {}).get("dt", 0.0) or 0.0)
    window = time >= time[0] + settling - 1e-9 * dt  # as soft_arm.metrics.scored_metrics
    window[0] = False
    scored = have & window
    if not scored.any():
        recorded = "" if np.isfinite(series.positions).any() else (
            " (no <ns>/backbone recorded: the driver has no shape sensing)")
        means = sum(1 for _, a, b in series.channels if a != b)
        sparse = (f"; the shape is not reconstructed from the {len(series.channels)} sensed "
                  f"strain channels ({means} of them means over several nodes)") if means else ""
        return _no_shape(f"no scored sample has the whole backbone{recorded}{sparse}")
    settling_shape, why = shape_settling(scored_scenario(series, ramped=True), time, p, q,
                                         settling, dt)
    return {"shape": shape_metrics(scenario, time[scored], p[scored], q[scored]),
            "shape_whole_run": shape_metrics(scenario, time[have], p[have], q[have]),
            "shape_settling": settling_shape,
            "not_computed": {} if why is None else {"shape_settling": why},
            "shape_source": _shape_source(series, int(scored.sum()),
                                          int((window & ~have).sum()))}


def _shape_source(series: BagSeries, scored: int, without: int) -> dict:
    """Where the shape metrics come from: the scored samples with the whole backbone, and those
    left out because it was not recorded at them."""
    return {"topic": "<ns>/backbone (the driver's shape sensing)", "scored_samples": scored,
            "scored_samples_without_backbone": without}


def _mass_drift(series: BagSeries) -> dict:
    if series.mass is None:
        return {}
    return {"mass_drift_relative": float(
        np.max(np.abs(series.mass - series.mass[0])) / series.mass[0])}


def _sensing(series: BagSeries) -> dict:
    """What the driver sensed: the channels per segment, gaps per segment, strain rates."""
    gaps = series.gaps_per_segment()
    states = series.states_with_rates + series.states_without_rates
    rates = ("recorded" if not series.states_without_rates else
             "not recorded (empty velocity)" if not series.states_with_rates else
             f"recorded in {series.states_with_rates} of {states} states")
    means = sum(1 for _, a, b in series.channels if a != b)
    return {
        "form": "full" if not series.sparse_states else "sparse",
        "scored": ("per node" if series.full_sensing else
                   "per sensed channel, against the reference averaged over its nodes"
                   + ("; an error within a channel's nodes is not seen, so this is not the "
                      "per-node NRMSE" if means else "")),
        "channels_per_segment": {str(k): v for k, v in series.channel_names().items()},
        "channels": len(series.channels),
        "channels_averaging_several_nodes": means,
        "gaps_per_segment": {str(k): n for k, n in gaps.items()},
        "gaps": int(sum(gaps.values())),
        "strain_rates": rates,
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
                 figures: bool = True, allow_incomplete: bool = False,
                 allow_no_scenario: bool = False) -> dict:
    """Write metrics.json (and figures) for a bag into out_dir; returns the metrics.

    Raises ReportError (one line) when the bag cannot be read, holds nothing to score, is
    incomplete (see soft_arm.completeness) without ``allow_incomplete``, or has no
    ``<ns>/scenario`` without ``allow_no_scenario``; then nothing is written.
    metrics.json is written last and atomically, so its presence means the report finished;
    with ``allow_incomplete`` it says ``"complete": false`` and lists what is missing.
    """
    from arm_interface.bag_writer import BagError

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
        metrics = metrics_from_series(series, allow_no_scenario)
    except NoScenario:
        ns = wire.normalize_namespace(namespace)
        raise ReportError(
            f"no {ns}/scenario in {bag}: the run's settling time and reference are rebuilt "
            f"from it (the reference node publishes it, latched); --allow-no-scenario scores "
            f"the recorded reference from t_0 instead, with no settling time") from None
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
    strain, reference = series.strain, series.reference
    if not series.full_sensing:  # each channel drawn over the nodes it spans (a figure only)
        strain = spread_over_nodes(series.channel_strain, series.channels, series.n_nodes)
        reference = spread_over_nodes(channel_reference(series.reference, series.channels),
                                      series.channels, series.n_nodes)
    written = write_figures(series.time, strain, reference, act, series.positions,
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
    p.add_argument("--allow-no-scenario", action="store_true",
                   help="score a bag without <ns>/scenario against its recorded reference, "
                        "from t_0 (no settling time, no shape)")
    args = p.parse_args(argv)
    out = args.out or args.bag.parent / "report"
    try:
        m = write_report(args.bag, out, args.namespace, figures=not args.no_figures,
                         allow_incomplete=args.allow_incomplete,
                         allow_no_scenario=args.allow_no_scenario)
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
                      "sensing": {k: m["sensing"][k] for k in ("form", "gaps", "strain_rates")},
                      "not_computed": m["not_computed"],
                      "complete": m["complete"], "stopped_with_error": m["stopped_with_error"]},
                     indent=2))
    print(f"wrote {out}/metrics.json")
    return 0
