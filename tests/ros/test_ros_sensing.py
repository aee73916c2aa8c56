"""Issue 9 over the wire: the simulator node's sensor model and the controllers' estimator.

One lockstep run through `soft-arm launch` (real processes, real DDS) with seeded noise, no
rates, 2 sensed channels per segment and dropped samples, against the in-process loop
(soft_arm.experiment.run) with the same SensorSettings, EstimatorSettings() and adaptive
feedforward (LawOptions.adaptation_time):

- every recorded state is what the in-process sensor model measures from the in-process strains
  (same draws: one SensorModel, one measure call per sample), to 1e-9, a dropped sample being
  a state with the stamp and no channels;
- every node's position (the backbone) equals the in-process run's to 1e-9, so the controllers'
  estimators and the plant did the same.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402

from arm_interface import wire  # noqa: E402
from ros_support import child_env as _env  # noqa: E402

N_NODES = 40
DURATION_S = 4.0  # hydrogel dt = 0.1 s: 40 steps
ADAPTATION_TIME_S = 2.0  # the adaptive feedforward on, fast enough to move in 40 steps
SIGMA = [1e-3, 1e-3, 1e-3, 0.2, 0.2, 0.2]  # about 1 % of the bending curvature range
SENSED, DROP, SEED = 2, 0.1, 9


def _sensor_settings():
    from cosserat_sim.sensors import SensorSettings

    return SensorSettings(noise_sigma=tuple(SIGMA), publish_rates=False,
                          sensed_nodes_per_segment=SENSED, drop_probability=DROP, seed=SEED)


def _read(bag):
    """({(segment, stamp_ns): JointState}, {stamp_ns: (N+1, 3) positions})."""
    states, backbone = {}, {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            parsed = wire.parse_segment_topic(conn.topic)
            if parsed is not None and parsed[2] == "state":
                msg = reader.deserialize(raw, conn.msgtype)
                states[(parsed[1], msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)] = msg
            elif conn.topic.endswith("/backbone"):
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                backbone[stamp] = np.array([[p.position.x, p.position.y, p.position.z]
                                            for p in msg.poses])
    return states, backbone


def _final_simulator_status(bag) -> dict:
    """The values of the last ``soft_arm/simulator`` status on /diagnostics (rosbags)."""
    last = None
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic == "/diagnostics":
                for status in reader.deserialize(raw, conn.msgtype).status:
                    if status.name == "soft_arm/simulator":
                        last = {v.key: v.value for v in status.values}
    assert last is not None, "no simulator status recorded"
    return last


@pytest.fixture(scope="module")
def runs(tmp_path_factory, domain_ids):
    from segment_controller.estimation import EstimatorSettings
    from segment_controller.law import LawOptions
    from soft_arm.experiment import RunSettings, run

    domain_id = domain_ids()  # conftest: an id of its own
    out = tmp_path_factory.mktemp("sensing") / "run"
    sim = [f"sensor_noise_sigma:={SIGMA}", "publish_rates:=false",
           f"sensed_nodes_per_segment:={SENSED}", f"sensor_drop_probability:={DROP}",
           f"sensor_seed:={SEED}"]
    cmd = [sys.executable, "-m", "soft_arm.launcher", "bending", "--N", str(N_NODES),
           "--duration", str(DURATION_S), "--out", str(out), "--domain-id", str(domain_id),
           "--no-report", "--controller-param", "estimator:=true",
           "--controller-param", f"adaptation_time:={ADAPTATION_TIME_S}"]
    for item in sim:
        cmd += ["--sim-param", item]
    proc = subprocess.run(cmd, env=_env(domain_id), capture_output=True, text=True, timeout=240)
    result = run(RunSettings(scenario="bending", n_nodes=N_NODES, duration=DURATION_S,
                             initial="rest", sensors=_sensor_settings(),
                             estimator=EstimatorSettings(),
                             law_options=LawOptions(adaptation_time=ADAPTATION_TIME_S)))
    return proc, out, result


def test_distributed_sensing_equals_in_process(runs):
    from cosserat_sim.sensors import SensorModel

    proc, out, result = runs
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    states, backbone = _read(out / "bag")
    arm = result.arm
    segments = range(1, arm.n_segments + 1)
    model = SensorModel(_sensor_settings(), [arm.segment_nodes(k) for k in segments])
    gaps = channels = 0
    for i, t in enumerate(result.time):
        stamp = wire.seconds_to_nanoseconds(i * arm.dt)
        # no rates are published, so the model draws nothing for them: zeros stand in
        expected = model.measure(t, result.strain[i], np.zeros_like(result.strain[i]))
        for k in segments:
            msg = states[(k, stamp)]
            assert len(msg.velocity) == 0
            m = expected[k - 1]
            if m is None:
                assert len(msg.name) == 0 and len(msg.position) == 0, (k, i)
                gaps += 1
                continue
            names = [f"{a}-{b}/{c}" if a != b else f"{a}/{c}" for a, b in m.spans
                     for c in wire.STRAIN_COMPONENTS]
            assert list(msg.name) == names
            got = np.asarray(msg.position, dtype=float).reshape(-1, 6)
            np.testing.assert_allclose(got, m.strain, rtol=0, atol=1e-9, err_msg=f"{k}, {i}")
            channels += len(m.spans)
        np.testing.assert_allclose(backbone[stamp], result.positions[i], rtol=0, atol=1e-9,
                                   err_msg=f"backbone at step {i}")
    assert gaps > 0 and channels == SENSED * arm.n_segments * len(result.time) - SENSED * gaps
    # the simulator says on /diagnostics what its sensor model did (no actuator model: -1)
    final = _final_simulator_status(out / "bag")
    assert int(final["sensor_dropped_samples"]) == gaps, final
    assert int(final["actuator_saturated_samples"]) == -1, final
    # the controllers acted (the arm bends): not a run that stayed at rest
    assert np.abs(result.strain[-1][:, 3:5]).max() > 1.0


# ---- the wire form alone (no DDS) --------------------------------------------------------------
def test_measurement_round_trip_sparse_without_rates():
    from arm_interface.ros_wire import WireError, pack_measurement, unpack_measurement

    strain = np.arange(12.0).reshape(2, 6)
    msg = pack_measurement(None, 0.3, [(1, 5), (6, 6)], strain, None)
    assert list(msg.name[:2]) == ["1-5/vx", "1-5/vy"] and msg.name[6] == "6/vx"
    assert len(msg.velocity) == 0
    t, spans, got, rate = unpack_measurement(msg)
    assert t == pytest.approx(0.3) and spans == ((1, 5), (6, 6)) and rate is None
    np.testing.assert_array_equal(got, strain)
    # names in another order are gathered back by component
    msg.name = list(reversed(msg.name))
    msg.position = list(reversed(list(msg.position)))
    np.testing.assert_array_equal(unpack_measurement(msg)[2], strain)
    msg.position = list(msg.position)[:-1]
    with pytest.raises(WireError):
        unpack_measurement(msg)
    for bad in (["5-1/vx"], ["a-b/vx"], ["1/vq"]):
        with pytest.raises(WireError):
            unpack_measurement(pack_measurement(None, 0.0, [], None, None).__class__(
                name=bad, position=[0.0]))


def test_gap_and_full_sensing_forms():
    from arm_interface.ros_wire import pack_measurement, pack_state, unpack_measurement

    t, spans, strain, rate = unpack_measurement(pack_measurement(None, 0.2, [], None, None))
    assert spans == () and strain.shape == (0, 6) and rate is None
    x, xt = np.random.default_rng(1).normal(size=(2, 3, 6))
    full = pack_state(None, 0.1, (1, 2, 3), x, xt)
    assert (list(pack_measurement(None, 0.1, [(1, 1), (2, 2), (3, 3)], x, xt).name)
            == list(full.name))
    _, spans, got, got_rate = unpack_measurement(full)
    assert spans == ((1, 1), (2, 2), (3, 3))
    np.testing.assert_array_equal(got, x)
    np.testing.assert_array_equal(got_rate, xt)


def test_robustness_all_at_once_row_distributed_equals_in_process(tmp_path, ros_domain_id):
    """`soft-arm robustness --distributed`'s row (E x1.3, 1 % noise, no rates, lag 1 s with the
    controllers' lag inversion, 5 % drops, 2 channels), short: the launched run equals the
    in-process one to 1e-9 (states and backbone)."""
    from soft_arm.robustness import DISTRIBUTED_ROW, distributed_row

    key, row = distributed_row(*DISTRIBUTED_ROW, 4.0, tmp_path, ros_domain_id)
    assert "failed" not in row, row.get("failed")
    d = row["distributed"]
    assert d["missing_samples"] == 0 and d["equal_to_1e-9"], d
    assert key == "bending/all_at_once (distributed)" and "nrmse_percent" in row
