"""`soft-arm report` on bags of real sensors (issue 9): sparse channels, gaps, no strain rates.

Each bag comes from a real run: `soft-arm launch` (simulator, 8 controllers with their
estimators, reference node, recorder, over DDS) with the simulator's sensor model on, and the
launcher's own report. The report is then checked against an independent reading of the same bag
(rosbags, not the project's reader):

- the channels per segment and the gaps per segment (states with the stamp and no names) are
  counted as recorded;
- every component's NRMSE is recomputed here per channel against the scenario's reference
  averaged over the channel's nodes, over the samples the channel has (gaps left out, nothing
  interpolated), after the settling time and over the whole run: equal to 1e-9;
- the shape comes from the recorded backbone; a copy of the bag without it (a driver with no
  shape sensing) reports the shape as null with the reason.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402

from arm_interface import wire  # noqa: E402
from ros_support import child_env as _env  # noqa: E402

N_NODES, DURATION_S, DT = 24, 3.0, 0.1  # 3 nodes per segment, 30 lockstep steps
#: (id, simulator parameters): each one a run of its own
RUNS = {
    # 2 channels of 3 nodes (the mean over 2 nodes, a point), no rates, 15 % of samples lost
    "sparse_no_rates_gaps": ["sensed_nodes_per_segment:=2", "publish_rates:=false",
                             "sensor_drop_probability:=0.15", "sensor_seed:=4"],
    # down to 1: each segment's mean strain alone, with rates, noise
    "segment_mean": ["sensed_nodes_per_segment:=1", "sensor_seed:=5",
                     "sensor_noise_sigma:=[0.0, 0.0, 0.0, 0.05, 0.05, 0.05]"],
    # full sensing, no rates, 5 % of samples lost
    "full_gaps": ["publish_rates:=false", "sensor_drop_probability:=0.05", "sensor_seed:=6"],
}


def _launch(out, domain_id: int, sim_params: list[str], *extra: str) -> subprocess.CompletedProcess:
    """One `soft-arm launch bending` run with its report (figures included); the launcher (and
    with it every node: parent-death signal) is ended by its PID if it outlives the timeout."""
    cmd = [sys.executable, "-m", "soft_arm.launcher", "bending", "--N", str(N_NODES),
           "--duration", str(DURATION_S), "--out", str(out), "--domain-id", str(domain_id),
           "--controller-param", "estimator:=true", *extra]
    for item in sim_params:
        cmd += ["--sim-param", item]
    proc = subprocess.Popen(cmd, env=_env(domain_id), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def _read_states(bag):
    """{segment: {stamp_ns: (channel labels, (C, 6) strain, has velocity)}} read with rosbags."""
    states: dict[int, dict] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is None or parsed[2] != "state":
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            names = list(msg.name)
            labels = [n.split("/")[0] for n in names[::6]]
            assert all(names[6 * i:6 * i + 6] == [f"{c}/{x}" for x in wire.STRAIN_COMPONENTS]
                       for i, c in enumerate(labels)), names
            states.setdefault(parsed[1], {})[stamp] = (
                labels, np.asarray(msg.position, dtype=float).reshape(-1, 6), len(msg.velocity) > 0)
    return states


def _span(label: str) -> tuple[int, int]:
    first, _, last = label.partition("-")
    return int(first), int(last or first)


def _expected_nrmse(states, scored_from: float):
    """{component: mean NRMSE %} over channels, each against the paper's reference averaged over
    its nodes, over the samples after t_0 at or after ``scored_from`` s where it was sensed."""
    scenario = _scenario()
    series: dict[tuple[int, str], list] = {}
    for k, per in states.items():
        for stamp, (labels, strain, _) in per.items():
            for label, x in zip(labels, strain):
                series.setdefault((k, label), []).append((stamp / 1e9, x))
    per_channel: dict[str, list[float]] = {}
    for (_, label), samples in sorted(series.items()):
        first, last = _span(label)
        t = np.array([s[0] for s in samples])
        x = np.array([s[1] for s in samples])
        keep = (t > 1e-9) & (t >= scored_from - 1e-9)
        ref = scenario.evaluate(t[keep], np.arange(first, last + 1))[0].mean(axis=1)
        err = np.sqrt(np.mean((x[keep] - ref) ** 2, axis=0))
        span = ref.max(axis=0) - ref.min(axis=0)
        for c, name in enumerate(wire.STRAIN_COMPONENTS):
            if span[c] > 1e-12:
                per_channel.setdefault(name, []).append(100.0 * err[c] / span[c])
    return {c: float(np.mean(v)) for c, v in per_channel.items()}


@pytest.mark.parametrize("run", list(RUNS))
def test_report_of_a_real_sensor_run(run, ros_domain_id, tmp_path):
    from soft_arm.metrics import default_settling_time

    out = tmp_path / "run"
    started = time.monotonic()
    proc = _launch(out, ros_domain_id, RUNS[run])
    print(f"{run}: launch and report in {time.monotonic() - started:.1f} s")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    states = _read_states(out / "bag")
    n_steps = int(round(DURATION_S / DT))
    assert m["complete"] is True and m["missing"] == []
    assert sorted(states) == list(range(1, 9))
    assert all(len(per) == n_steps + 1 for per in states.values())  # gaps are recorded states

    # channels and gaps as recorded
    sensing = m["sensing"]
    gaps = {str(k): sum(1 for v in per.values() if not v[0]) for k, per in states.items()}
    channels = {str(k): next(v[0] for v in per.values() if v[0]) for k, per in states.items()}
    assert sensing["gaps_per_segment"] == gaps and sensing["gaps"] == sum(gaps.values())
    assert m["completeness"]["sensor_gaps"] == {f"/arm/segment_{k}/state": n
                                                for k, n in gaps.items()}
    assert sensing["channels_per_segment"] == channels
    rates = {v[2] for per in states.values() for v in per.values() if v[0]}
    assert sensing["strain_rates"] == ("recorded" if rates == {True} else
                                       "not recorded (empty velocity)")
    if run == "sparse_no_rates_gaps":
        assert channels["1"] == ["1-2", "3"] and sum(gaps.values()) > 0 and rates == {False}
    elif run == "segment_mean":
        assert channels["2"] == ["4-6"] and sum(gaps.values()) == 0 and rates == {True}
    else:
        assert channels["8"] == ["22", "23", "24"] and sum(gaps.values()) > 0
        assert sensing["form"] == "full"
    assert sensing["scored"].startswith("per sensed channel")

    # NRMSE per channel against the reference averaged over its nodes, gaps left out
    settling = default_settling_time(DURATION_S, "rest")
    assert m["settings"]["settling_time_s"] == settling
    for key, scored_from in (("nrmse_percent", settling), ("nrmse_percent_whole_run", 0.0)):
        want = _expected_nrmse(states, scored_from)
        assert set(m[key]) == set(want) == {"ux", "uy"}, (key, m[key])
        for c, value in want.items():
            assert m[key][c] == pytest.approx(value, rel=1e-9), (key, c)
    scored = {label: sum(1 for stamp, v in per.items() if label in v[0] and stamp > 0
                         and stamp / 1e9 >= settling - 1e-9)
              for per in states.values() for label in next(v[0] for v in per.values() if v[0])}
    assert m["scored_samples_per_channel"] == scored

    # shape from the recorded backbone; figures drawn from what was sensed
    assert m["not_computed"] == {} and m["shape"]["tip_orientation_error_max_deg"] > 0.0
    assert m["shape_source"]["scored_samples"] == sum(
        1 for i in range(1, n_steps + 1) if i * DT >= settling - 1e-9)
    assert {"tracking.png", "snapshots.png", "actuation.png"} <= set(m["figures"])
    if run == "sparse_no_rates_gaps":
        _check_span_mean_and_no_backbone(out, m, tmp_path)
    elif run == "full_gaps":
        _check_channels_equal_nodes(out)


def _scenario():
    from arm_interface.config import load_arm
    from reference_gen.scenarios import get_scenario

    return get_scenario("bending", load_arm("hydrogel", n_nodes=N_NODES), duration=DURATION_S)


def _check_span_mean_and_no_backbone(out, m: dict, tmp_path) -> None:
    """Scored against the reference at each channel's first node instead of its mean, the sparse
    run scores differently (the recomputation discriminates); a copy of the bag without the
    backbone (a driver without shape sensing) scores the same NRMSE, the shape null with the
    reason."""
    from arm_interface.bag_writer import BagWriter
    from soft_arm.cli import main as cli_main
    from soft_arm.report import read_series
    from soft_arm.sensed_metrics import sensed_metrics

    series = read_series(out / "bag")
    node_ref = _scenario().evaluate(series.time, np.arange(N_NODES + 1))[0]
    at_first = np.stack([node_ref[:, a] for _, a, _ in series.channels], axis=1)
    naive = sensed_metrics(series.time, series.channel_strain, at_first, series.channels,
                           m["settings"]["settling_time_s"], DT)
    assert abs(naive["nrmse_percent"]["ux"] / m["nrmse_percent"]["ux"] - 1.0) > 1e-3

    stripped = tmp_path / "no_backbone"
    with AnyReader([out / "bag"]) as reader, BagWriter(stripped) as bag:
        for conn in reader.connections:
            if conn.topic != wire.BACKBONE_TOPIC:
                bag.add_topic(conn.topic, conn.msgtype)
        for conn, t, raw in reader.messages():
            if conn.topic != wire.BACKBONE_TOPIC:
                bag.write(conn.topic, raw, t)
    assert cli_main(["report", str(stripped), "--out", str(tmp_path / "rep"), "--no-figures"]) == 0
    bare = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert bare["nrmse_percent"] == m["nrmse_percent"] and bare["complete"] is True
    assert bare["shape"] is None and bare["shape_whole_run"] is None
    reason = bare["not_computed"]["shape"]
    assert "no <ns>/backbone recorded" in reason and "16 sensed strain channels" in reason, reason


def _check_channels_equal_nodes(out) -> None:
    """Full sensing: on the samples without a gap, the channel scorer gives the in-process
    metrics (soft_arm.metrics.scored_metrics, node by node) to 1e-12."""
    from soft_arm.metrics import scored_metrics
    from soft_arm.report import read_series
    from soft_arm.sensed_metrics import channel_reference, sensed_metrics

    series = read_series(out / "bag")
    keep = np.flatnonzero(np.isfinite(series.strain[:, 1:]).all(axis=(1, 2)))
    assert 5 < keep.size < len(series.time)
    scenario = _scenario()
    time = series.time[keep]
    ref = scenario.evaluate(time, np.arange(N_NODES + 1))[0]
    nodes = scored_metrics(time, series.strain[keep], ref, series.positions[keep], None, None,
                           scenario.arm, scenario, 0.5)
    channels = sensed_metrics(time, series.channel_strain[keep],
                              channel_reference(ref, series.channels), series.channels, 0.5, DT)
    for key in ("nrmse_percent", "nrmse_percent_whole_run", "off_axis_rms"):
        assert set(nodes[key]) == set(channels[key]), key
        for c, v in nodes[key].items():
            assert channels[key][c] == pytest.approx(v, rel=1e-12, abs=1e-15), (key, c)
    for per, key in (("nrmse_percent_per_channel", "nrmse_percent_per_node"),
                     ("nrmse_percent_per_segment", "nrmse_percent_per_segment")):
        assert set(channels[per]) == set(nodes[key]), key
        for name, values in nodes[key].items():
            assert channels[per][name] == pytest.approx(values, rel=1e-12), (key, name)




def test_realtime_drops_are_the_sensings_not_the_recordings(tmp_path, ros_domain_id):
    """Real time: a dropped sample is never published. The simulator counts them per segment
    (``sensor_dropped_samples`` on /diagnostics) and the report explains that many missing
    states and commands by them: the bag is complete, and it says why samples are absent."""
    out = tmp_path / "rt"
    proc = _launch(out, ros_domain_id, ["sensor_drop_probability:=0.2", "sensor_seed:=3"],
                   "--mode", "realtime", "--no-figures")
    text = proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    topics = metrics["completeness"]["topics"]
    dropped = {k: topics[f"/arm/segment_{k}/state"]["explained_by_sensor_drops"]
               for k in range(1, 9)}
    print(f"real-time drops per segment: {dropped}")
    assert sum(dropped.values()) > 0, text[-2000:]
    for k in range(1, 9):
        state = topics[f"/arm/segment_{k}/state"]
        assert state["missing"] == state["explained_by_sensor_drops"], (k, state)
    assert metrics["complete"] is True, metrics["missing"]
    assert proc.returncode == 0, text[-2000:]
    assert f"({sum(dropped.values())} dropped by the sensor model)" in text, text[-2000:]
