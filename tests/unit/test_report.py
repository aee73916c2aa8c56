"""`soft-arm report`: metrics from a bag alone, checked on a bag written with known contents."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rclpy")

from std_msgs.msg import String  # noqa: E402

from arm_interface import wire  # noqa: E402
from arm_interface.bag_writer import BagWriter  # noqa: E402
from arm_interface.ros_wire import pack_command, pack_reference, pack_state  # noqa: E402
from soft_arm.report import main as report_main  # noqa: E402
from soft_arm.report import metrics_from_series, read_series  # noqa: E402

N_SEG, PER_SEG, T, DT = 2, 3, 40, 0.1
DESCRIPTION = "/arm/description"


def known_run():
    """Strains = reference + a known error, on 2 segments of 3 nodes; times (T,)."""
    times = np.arange(T) * DT
    nodes = np.arange(1, N_SEG * PER_SEG + 1)
    reference = np.zeros((T, len(nodes), 6))
    reference[:, :, 2] = 1.0
    reference[:, :, 3] = np.sin(times)[:, None] * nodes[None, :]  # ux varies, by node
    error = np.zeros_like(reference)
    error[:, :, 3] = 0.01 * np.cos(3 * times)[:, None]
    return times, nodes, reference, reference + error


def description(n_steps: int = T - 1) -> String:
    return String(data=json.dumps({"arm": "hydrogel", "scenario": "bending", "n_steps": n_steps,
                                   "dt": DT, "n_nodes": N_SEG * PER_SEG, "n_segments": N_SEG,
                                   "actuation_model": "active_stress"}))


def write_bag(path, malformed: bool):
    times, nodes, reference, strain = known_run()
    with BagWriter(path) as bag:
        bag.add_topic(DESCRIPTION, "std_msgs/msg/String")
        bag.write_message(DESCRIPTION, description(), 0)
        for k in range(1, N_SEG + 1):
            bag.add_topic(wire.state_topic(k), wire.STATE_TYPE)
            bag.add_topic(wire.command_topic(k), wire.COMMAND_TYPE)
            bag.add_topic(wire.reference_topic(k), wire.REFERENCE_TYPE)
        for k in range(1, N_SEG + 1):
            rows = slice((k - 1) * PER_SEG, k * PER_SEG)
            ref = pack_reference(times, nodes[rows], reference[:, rows])
            bag.write_message(wire.reference_topic(k), ref, 0)
        for i, t in enumerate(times):
            ns = int(round(t * 1e9))
            for k in range(1, N_SEG + 1):
                rows = slice((k - 1) * PER_SEG, k * PER_SEG)
                state = pack_state(None, t, nodes[rows], strain[i, rows], np.zeros((PER_SEG, 6)))
                bag.write_message(wire.state_topic(k), state, ns)
                cmd = pack_command(t, nodes[rows], np.full((PER_SEG, 6), float(k)))
                bag.write_message(wire.command_topic(k), cmd, ns + 1)
                if malformed and k == 2 and i == 5:
                    cmd.effort = list(cmd.effort[:-1])  # wrong length, as a rogue would send
                    bag.write_message(wire.command_topic(k), cmd, ns + 2)
    return times, nodes, reference, strain


@pytest.mark.parametrize("malformed", [False, True])
def test_report_metrics_match_the_known_error(tmp_path, malformed):
    times, nodes, reference, strain = write_bag(tmp_path / "bag", malformed)
    series = read_series(tmp_path / "bag")
    assert series.n_nodes == 6 and series.n_segments == 2
    np.testing.assert_allclose(series.time, times, rtol=0, atol=1e-9)
    np.testing.assert_allclose(series.strain[:, 1:], strain, rtol=0, atol=0)
    np.testing.assert_allclose(series.reference[:, 1:], reference, rtol=0, atol=1e-9)
    assert np.all(series.actuation[:, 1:4] == 1.0) and np.all(series.actuation[:, 4:7] == 2.0)
    m = metrics_from_series(series, allow_no_scenario=True)  # the bag holds no scenario
    # independent NRMSE of ux over samples 1..T-1 (t_0 is the initial condition)
    e, r = (strain - reference)[1:, :, 3], reference[1:, :, 3]
    want = np.mean(np.sqrt(np.mean(e**2, 0)) / (r.max(0) - r.min(0))) * 100
    assert m["nrmse_percent"]["ux"] == pytest.approx(want, rel=1e-9)
    assert set(m["nrmse_percent"]) == {"ux"}
    assert m["malformed_commands_recorded"] == (1 if malformed else 0)
    assert m["samples"] == T - 1 and m["stopped_with_error"] is None


def test_report_command_writes_metrics(tmp_path, capsys):
    write_bag(tmp_path / "bag", False)
    assert report_main([str(tmp_path / "bag"), "--out", str(tmp_path / "rep"), "--no-figures",
                        "--allow-no-scenario"]) == 0
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert "ux" in m["nrmse_percent"]
    assert m["complete"] is True and m["missing"] == []
    assert m["completeness"]["topics"]["/arm/segment_2/state"] == {
        "expected": T, "recorded": T, "missing": 0, "explained_by_zero_actuation_steps": 0,
        "explained_by_sensor_drops": 0, "first_missing_s": None}
    assert m["completeness"]["topics"]["/arm/segment_1/command"]["expected"] == T - 1
    out = capsys.readouterr()
    assert "nrmse_percent" in out.out and out.err == ""


def test_report_on_a_directory_without_states_fails_clearly(tmp_path):
    with BagWriter(tmp_path / "empty") as bag:
        bag.add_topic(wire.CLOCK_TOPIC, wire.CLOCK_TYPE)
    with pytest.raises(ValueError, match="no well-formed state message"):
        read_series(tmp_path / "empty")
