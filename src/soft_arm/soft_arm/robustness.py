"""`soft-arm robustness --out DIR`: the four scenarios on hydrogel, in-process, against realistic
sensors, actuators and model mismatch (issue 9, DESIGN.md section 5b, docs/robustness.md).

Every row uses the same default gains, estimator (EstimatorSettings()), adaptive feedforward
(LawOptions.adaptation_time = ADAPTATION_TIME: each controller learns its own section's modulus
scale) and, where the case has an actuator lag, the lag-aware feedforward with the lag known to
the controllers. Cases:

- ``nominal``: the paper's start on the t_0 reference (``initial="reference"``, scored from
  t_0), ideal sensors and actuators;
- ``from_rest``: the default run as hardware starts (at rest in passive equilibrium, 2 s ramp-in,
  scored after the declared settling time), ideal sensors and actuators; every case below starts
  the same way and adds one effect, so each row isolates it;
- ``E_x0.7``, ``E_x1.3``, ``tau_x2``: the plant's E or damping time scaled (controllers nominal);
- ``noise_1pct``, ``noise_3pct``: white strain noise, sigma = 1 % / 3 % of each component's
  reference range (a component whose range is zero takes the largest range of its kind, v or
  u), and rate noise of the same share of each rate's reference range;
- ``no_rates_noise_1pct``: 1 % strain noise, no rates on the wire;
- ``lag_0.5s``, ``lag_2s``: first-order actuator lag;
- ``drop_5pct``: 5 % of the segment samples lost;
- ``sparse_1_per_segment``: each segment senses only its mean strain, no rates;
- ``all_at_once``: E x1.3, 1 % noise, no rates, lag 1 s, 5 % drops, 2 sensed
  channels per segment.

``--baseline`` runs the controllers of main before issue 9 (no estimator, no lag-aware
feedforward, no adaptation); rows that need an estimator (no rates, sparse) are skipped there.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, fields, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from arm_interface.config import load_arm
from cosserat_sim.actuators import ActuatorSettings
from cosserat_sim.sensors import SensorSettings
from reference_gen.scenarios import SCENARIOS, get_scenario
from segment_controller.estimation import EstimatorSettings
from segment_controller.law import LawOptions

from .experiment import RunSettings, run
from .metrics import TARGET_NRMSE_PERCENT

ARM = "hydrogel"
#: half the paper's NRMSE per component, % (issue 9's targets)
TARGET_NRMSE = TARGET_NRMSE_PERCENT
TARGET_TIP_DEG, TARGET_BACKBONE_PERCENT_L = 1.0, 1.0
#: case -> its effects (initial, E scale, tau scale, noise share, rates, lag s, drop, sensed)
CASES: dict[str, dict] = {
    "nominal": {"initial": "reference"},
    "from_rest": {},
    "E_x0.7": {"E": 0.7},
    "E_x1.3": {"E": 1.3},
    "tau_x2": {"tau": 2.0},
    "noise_1pct": {"noise": 0.01},
    "noise_3pct": {"noise": 0.03},
    "no_rates_noise_1pct": {"noise": 0.01, "rates": False},
    "lag_0.5s": {"lag": 0.5},
    "lag_2s": {"lag": 2.0},
    "drop_5pct": {"drop": 0.05},
    "sparse_1_per_segment": {"sensed": 1, "rates": False},
    "all_at_once": {"initial": "rest", "E": 1.3, "noise": 0.01, "rates": False, "lag": 1.0,
                    "drop": 0.05, "sensed": 2},
}
SEED = 9
#: T_a (s) of every controller's adaptive feedforward (segment_controller.adaptation) outside
#: --baseline: 8 s (shortened by the adaptation itself on a fast reference); shorter times adapt
#: faster but amplify noise (docs/robustness.md, "Design constants")
ADAPTATION_TIME = 8.0


def reference_ranges(scenario: str, duration: float | None = None) -> tuple[np.ndarray, ...]:
    """(strain range (6,), rate range (6,)) of the scenario's reference on hydrogel over its
    run (all nodes 1..N and sample times): max - min per component."""
    arm = load_arm(ARM)
    sc = get_scenario(scenario, arm)
    times = np.arange(int(round((duration or sc.duration) / arm.dt)) + 1) * arm.dt
    x, xt, _ = sc.evaluate(times, np.arange(1, arm.n_nodes + 1))
    return (np.ptp(x.reshape(-1, 6), axis=0), np.ptp(xt.reshape(-1, 6), axis=0))


def noise_sigma(ranges: np.ndarray, share: float) -> tuple[float, ...]:
    """sigma per component = share x its range; a zero-range component takes the largest range
    of its kind (v: components 0-2, u: 3-5)."""
    r = np.array(ranges, dtype=float)
    for group in (slice(0, 3), slice(3, 6)):
        g = r[group]
        g[g <= 1e-12] = g.max()
    return tuple(float(v) for v in share * r)


def case_settings(scenario: str, case: str, duration: float | None = None,
                  baseline: bool = False) -> RunSettings:
    """The RunSettings of one row (module docstring)."""
    if case not in CASES:
        raise ValueError(f"unknown case {case!r}; expected one of {', '.join(CASES)}")
    c = CASES[case]
    settings = RunSettings(scenario=scenario, arm=ARM, timing="sampled", duration=duration,
                           initial=c.get("initial", "rest"),
                           plant_youngs_scale=c.get("E", 1.0),
                           plant_damping_scale=c.get("tau", 1.0))
    sensor_keys = ("noise", "rates", "drop", "sensed")
    if any(k in c for k in sensor_keys):
        strain_range, rate_range = reference_ranges(scenario, duration)
        share = c.get("noise", 0.0)
        settings = replace(settings, sensors=SensorSettings(
            noise_sigma=noise_sigma(strain_range, share),
            rate_noise_sigma=noise_sigma(rate_range, share),
            drop_probability=c.get("drop", 0.0), publish_rates=c.get("rates", True),
            sensed_nodes_per_segment=c.get("sensed"), seed=SEED))
    if "lag" in c:
        settings = replace(settings, actuators=ActuatorSettings(lag=c["lag"]))
    if not baseline:
        settings = replace(settings, estimator=EstimatorSettings(),
                           law_options=LawOptions(actuator_lag=c.get("lag", 0.0),
                                                  adaptation_time=ADAPTATION_TIME))
    return settings


def run_row(scenario: str, case: str, duration: float | None, baseline: bool
            ) -> tuple[str, dict]:
    """One row: its key and {nrmse_percent, nrmse_percent_whole_run, shape, off_axis_rms,
    mass_drift_relative, settings, solver} (metrics.json's keys), or {"skipped": why}."""
    key = f"{scenario}/{case}"
    try:
        settings = case_settings(scenario, case, duration, baseline)
        settings.validate()
    except ValueError as error:
        return key, {"skipped": str(error)}
    try:
        metrics = run(settings).metrics()
    except Exception as error:  # a diverged row is a result (and solver errors do not pickle)
        return key, {"failed": f"{type(error).__name__}: {error}",
                     "settings": _jsonable(asdict(settings))}
    keep = ("nrmse_percent", "nrmse_percent_whole_run", "shape", "off_axis_rms",
            "mass_drift_relative", "settings", "solver")
    row = {k: metrics[k] for k in keep if k in metrics}
    row["settings"]["case"] = case
    return key, _jsonable(row)


#: the row the distributed system is checked on (issue 9 item 5)
DISTRIBUTED_ROW = ("bending", "all_at_once")


def launch_args(settings: RunSettings) -> list[str]:
    """`soft-arm launch` flags running ``settings`` (sampled, from rest, the preset's N) through
    the ROS nodes: the sensor/actuator models and plant scales as simulator parameters, the
    estimator and the law options as controller parameters."""
    if settings.initial != "rest" or settings.plant_arm is not None \
            or settings.plant_density_scale != 1.0 or settings.fail_segment is not None:
        raise ValueError("only from-rest rows without plant_arm/density/fail_segment run "
                         "distributed")

    def listed(x):
        return "[" + ", ".join(repr(float(v)) for v in x) + "]"

    sim: dict[str, str] = {"plant_youngs_scale": repr(float(settings.plant_youngs_scale)),
                           "plant_damping_scale": repr(float(settings.plant_damping_scale))}
    ctl: dict[str, str] = {}
    sn = settings.sensors
    if sn is not None:
        sim.update(sensor_noise_sigma=listed(sn.noise_sigma),
                   sensor_rate_noise_sigma=listed(sn.rate_noise_sigma),
                   sensor_bias=listed(sn.bias), sensor_quantization=listed(sn.quantization),
                   sensor_drop_probability=repr(sn.drop_probability),
                   publish_rates=str(sn.publish_rates).lower(),
                   sensed_nodes_per_segment=str(sn.sensed_nodes_per_segment or 0),
                   sensor_seed=str(int(sn.seed)))
    ac = settings.actuators
    if ac is not None:
        if ac.max_force or ac.max_moment:
            raise ValueError("actuator saturation: use the simulator's max_force/max_moment")
        sim.update(actuator_lag=repr(ac.lag), actuator_force_rate_limit=repr(ac.force_rate_limit),
                   actuator_moment_rate_limit=repr(ac.moment_rate_limit))
    es = settings.estimator
    if es is not None:
        ctl["estimator"] = "true"
        ctl.update({f.name: (str(v).lower() if isinstance(v, bool) else repr(v))
                    for f in fields(es) for v in [getattr(es, f.name)]})
    lo = settings.law_options
    if lo is not None:
        ctl.update(actuator_lag=repr(lo.actuator_lag), lag_inversion=lo.lag_inversion,
                   max_force=repr(lo.max_force), max_moment=repr(lo.max_moment),
                   adaptation_time=repr(lo.adaptation_time))
    out = [settings.scenario, "--arm", settings.arm]
    if settings.duration is not None:
        out += ["--duration", repr(float(settings.duration))]
    for name, value in sim.items():
        out += ["--sim-param", f"{name}:={value}"]
    for name, value in ctl.items():
        out += ["--controller-param", f"{name}:={value}"]
    return out


def compare_with_bag(settings: RunSettings, result, bag: Path) -> dict:
    """Max |distributed - in-process| over the run: every recorded state against what the
    in-process sensor model measures from the in-process strains (same seed, same draws; a
    dropped sample must be an empty state), and every node's position (the backbone), m."""
    from rosbags.highlevel import AnyReader

    from arm_interface import wire
    from cosserat_sim.sensors import SensorModel

    states, backbone = {}, {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if (parsed is None or parsed[2] != "state") and not conn.topic.endswith("/backbone"):
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if parsed is not None:
                states[(parsed[1], stamp)] = np.asarray(msg.position, dtype=float)
            else:
                backbone[stamp] = np.array([[p.position.x, p.position.y, p.position.z]
                                            for p in msg.poses])
    arm = result.arm
    segments = range(1, arm.n_segments + 1)
    model = SensorModel(settings.sensors or SensorSettings(),
                        [arm.segment_nodes(k) for k in segments])
    rates = np.zeros_like(result.strain[0])  # the recorded rates are not compared
    state_diff = position_diff = 0.0
    missing = 0
    for i, t in enumerate(result.time):
        stamp = wire.seconds_to_nanoseconds(i * arm.dt)
        measured = model.measure(t, result.strain[i], rates)
        for k in segments:
            got, m = states.get((k, stamp)), measured[k - 1]
            if got is None:
                missing += 1
                continue
            want = np.empty(0) if m is None else m.strain.reshape(-1)
            state_diff = max(state_diff, float(np.abs(got - want).max(initial=0.0))
                             if got.shape == want.shape else np.inf)
        if stamp not in backbone:
            missing += 1
            continue
        position_diff = max(position_diff,
                            float(np.abs(backbone[stamp] - result.positions[i]).max()))
    return {"max_state_diff": state_diff, "max_position_diff_m": position_diff,
            "missing_samples": missing, "equal_to_1e-9": bool(
                missing == 0 and state_diff <= 1e-9 and position_diff <= 1e-9)}


def distributed_row(scenario: str, case: str, duration: float | None, out: Path,
                    domain_id: int | None) -> tuple[str, dict]:
    """The row run through `soft-arm launch` (lockstep, real processes) and compared with its
    in-process run: the in-process metrics plus compare_with_bag's figures under
    ``distributed``."""
    import subprocess

    settings = case_settings(scenario, case, duration)
    settings.validate()
    result = run(settings)
    run_dir = out / f"distributed_{scenario}_{case}"
    cmd = [sys.executable, "-m", "soft_arm.launcher", *launch_args(settings), "--out",
           str(run_dir), "--no-report", "--quiet"]
    if domain_id is not None:
        cmd += ["--domain-id", str(domain_id)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    key = f"{scenario}/{case} (distributed)"
    if proc.returncode != 0:
        return key, {"failed": f"soft-arm launch exit {proc.returncode}: "
                               f"{(proc.stderr or proc.stdout)[-2000:]}"}
    metrics = result.metrics()
    row = {k: metrics[k] for k in ("nrmse_percent", "shape") if k in metrics}
    row["distributed"] = compare_with_bag(settings, result, run_dir / "bag")
    row["command"] = " ".join(cmd[2:])
    return key, _jsonable(row)


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return _jsonable(asdict(value))
    return value


def meets_targets(row: dict) -> bool:
    """True when a row meets the strain and shape targets (TARGET_*)."""
    if "nrmse_percent" not in row:
        return False
    ok = all(v <= TARGET_NRMSE[c] for c, v in row["nrmse_percent"].items())
    shape = row.get("shape", {})
    return (ok and shape.get("tip_orientation_error_max_deg", 0.0) <= TARGET_TIP_DEG
            and shape.get("backbone_max_error_percent_L", 0.0) <= TARGET_BACKBONE_PERCENT_L)


def table(results: dict) -> str:
    """robustness.md: one row per scenario/case."""
    lines = ["| scenario/case | NRMSE % (target: half the paper's) | tip orientation deg | "
             "backbone max % L | targets met |", "|---|---|---|---|---|"]
    for key, row in results.items():
        if "skipped" in row or "failed" in row:
            why = row.get("skipped") or row["failed"].splitlines()[0][:120]
            lines.append(f"| {key} | {'skipped' if 'skipped' in row else 'failed'}: {why} | | | "
                         f"no |")
            continue
        nrmse = ", ".join(f"{c} {v:.3g} (<= {TARGET_NRMSE[c]})"
                          for c, v in row["nrmse_percent"].items())
        shape = row.get("shape", {})
        lines.append(f"| {key} | {nrmse} | {shape.get('tip_orientation_error_max_deg', 0):.3g} | "
                     f"{shape.get('backbone_max_error_percent_L', 0):.3g} | "
                     f"{'yes' if meets_targets(row) else 'no'} |")
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="soft-arm robustness", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, required=True, help="directory for robustness.json/.md")
    p.add_argument("--scenarios", default=",".join(SCENARIOS),
                   help=f"comma-separated subset of {','.join(SCENARIOS)}")
    p.add_argument("--cases", default=",".join(CASES),
                   help=f"comma-separated subset of {','.join(CASES)}")
    p.add_argument("--duration", type=float, default=None,
                   help="s per run (default: each scenario's own)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument("--distributed", action="store_true",
                   help=f"also run {'/'.join(DISTRIBUTED_ROW)} through `soft-arm launch` and "
                        f"compare it with its in-process run (1e-9)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS domain of the --distributed run (default: the launcher's)")
    p.add_argument("--baseline", action="store_true",
                   help="the controllers before issue 9: no estimator, no lag-aware "
                        "feedforward, no adaptation")
    return p


def _pick(text: str, valid, what: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x not in valid]
    if bad or not names:
        raise SystemExit(f"soft-arm robustness: unknown {what} {bad}; valid: {', '.join(valid)}")
    return names


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    scenarios = _pick(args.scenarios, SCENARIOS, "scenario(s)")
    cases = _pick(args.cases, CASES, "case(s)")
    if args.duration is not None and not args.duration > 0:
        raise SystemExit(f"soft-arm robustness: --duration must be > 0 s, got {args.duration}")
    rows = [(s, c) for s in scenarios for c in cases]
    jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(rows)))
    results: dict[str, dict] = {}
    from tqdm import tqdm

    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_row, s, c, args.duration, args.baseline) for s, c in rows]
        for future in tqdm(as_completed(futures), total=len(futures), desc="robustness",
                           unit="run", file=sys.stderr):
            key, row = future.result()
            results[key] = row
    ordered = {f"{s}/{c}": results[f"{s}/{c}"] for s, c in rows}
    code = 0
    if args.distributed:
        args.out.mkdir(parents=True, exist_ok=True)
        key, row = distributed_row(*DISTRIBUTED_ROW, args.duration, args.out, args.domain_id)
        ordered[key] = row
        equal = row.get("distributed", {}).get("equal_to_1e-9", False)
        print(f"{key}: {'equals' if equal else 'DIFFERS from'} the in-process row: "
              f"{row.get('distributed', row.get('failed'))}")
        code = 0 if equal else 1
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "robustness.json").write_text(json.dumps(ordered, indent=2))
    (args.out / "robustness.md").write_text(table(ordered))
    print(table({k: v for k, v in ordered.items() if "(distributed)" not in k}))
    return code


if __name__ == "__main__":
    sys.exit(main())
