"""`soft-arm report` on a bag whose ``<ns>/scenario`` did not reach it (issue 19 item 5): the
settling time and the reference come from that document, so the report refuses in one line
with a non-zero exit instead of scoring the run from t_0 against the recorded reference; it
does that only when asked (``--allow-no-scenario``).

The bags are the synthetic complete runs of tests/unit/test_cli_report_broken.py (states, commands,
references, backbone, description, diagnostics; no scenario), full and sparse (one channel
per segment, the layout whose report once said ``settling_time_s`` 0.0 where 0.5 was due).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rclpy")

from sensor_msgs.msg import JointState  # noqa: E402

from arm_interface import wire  # noqa: E402
from arm_interface.ros_wire import pack_measurement  # noqa: E402
from soft_arm.cli import main as cli_main  # noqa: E402
from soft_arm.report import NoScenario, metrics_from_series, read_series  # noqa: E402
from synthetic_runs import N_SEG, NODES, error_line, rows, write_run  # noqa: E402


def _sparse_run(path) -> None:
    """write_run's run with each segment's state replaced by its mean strain (one channel)."""
    def mean_channel(bag, i, t_ns):
        for k in range(1, N_SEG + 1):
            nodes = NODES[rows(k)]
            strain = np.full((1, 6), 0.01)
            strain[0, 3] += np.sin(t_ns / 1e9) * float(nodes.mean())
            msg = pack_measurement(JointState(), t_ns / 1e9, [(int(nodes[0]), int(nodes[-1]))],
                                   strain, np.zeros((1, 6)))
            bag.write_message(wire.state_topic(k), msg, 10 + 2 * i + 1)

    write_run(path, lost_states={k: range(0, 10**6) for k in range(1, N_SEG + 1)},
              extra=mean_channel)


@pytest.mark.parametrize("layout", ["full", "sparse"])
def test_a_bag_without_its_scenario_is_refused_in_one_line(tmp_path, capsys, layout):
    bag = tmp_path / "bag"
    write_run(bag) if layout == "full" else _sparse_run(bag)
    series = read_series(bag)
    assert series.full_sensing is (layout == "full")
    with pytest.raises(NoScenario):
        metrics_from_series(series)

    out = tmp_path / "report"
    status = cli_main(["report", str(bag), "--out", str(out), "--no-figures"])
    line = error_line(capsys.readouterr().err)
    assert status == 2 and not out.exists(), line
    assert f"no /arm/scenario in {bag}" in line and "settling time" in line
    assert "--allow-no-scenario" in line

    # asked for: scored against the recorded reference from t_0, and the settings say so
    status = cli_main(["report", str(bag), "--out", str(out), "--no-figures",
                       "--allow-no-scenario"])
    assert status == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert "recorded reference" in m["settings"]["scored_against"]
    assert m["settings"].get("settling_time_s", 0.0) == 0.0
    assert m["shape"] is None and "no <ns>/scenario" in m["not_computed"]["shape"]
