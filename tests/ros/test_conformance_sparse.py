"""`soft-arm conformance` and sparse sensing (docs/hardware_driver.md section 2).

- The name rule alone (no DDS): full sensing, sparse channels (``"<first>-<last>/vx"``, points
  ``"<j>/vx"``, mixed) and gaps conform; each malformed layout is named in one line.
- Over DDS: the simulator publishing only what it senses (2 mean channels per segment, no rates,
  dropped samples as gaps) passes every check when the controllers are configured for it
  (``estimator=True``, the CLI's --estimator), and fails ``controller_layout`` alone, in the
  controllers' own words, when they are not; the same driver with overlapping channel names
  (this file run as a script: the simulator node with ``ros_wire.channel_names`` bent) fails
  ``joint_names`` alone, with a one-line reason.
"""
from __future__ import annotations

import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PYTHON = str(VENV_PYTHON if VENV_PYTHON.exists() else sys.executable)


def _overlapping(spans):
    """Each channel after the first starts on the node where the previous one ends."""
    return [spans[0]] + [(spans[i - 1][1], last) for i, (_, last) in enumerate(spans) if i]


def _driver_main() -> int:
    """The simulator node with overlapping channel names (argv[1] == "overlapping")."""
    from arm_interface import ros_wire

    defect = sys.argv.pop(1)
    assert defect == "overlapping", defect
    names = ros_wire.channel_names
    ros_wire.channel_names = lambda spans: names(_overlapping(list(spans)) if spans else spans)
    from cosserat_sim.ros.simulator_node import main

    return main()


if __name__ == "__main__":
    sys.exit(_driver_main())


# ---- tests ------------------------------------------------------------------------------------
from arm_interface import wire  # noqa: E402
from soft_arm.conformance_states import state_layout_problem  # noqa: E402

SEGMENT_2 = tuple(range(11, 21))  # N = 80, 8 segments


def _names(*stems: str) -> list[str]:
    return [f"{s}/{c}" for s in stems for c in wire.STRAIN_COMPONENTS]


@pytest.mark.parametrize("names", [
    [],  # a gap
    wire.strain_names(SEGMENT_2),  # full sensing
    _names("11-20"),  # the segment's mean (sensed_nodes_per_segment = 1)
    _names("11-15", "16-20"),
    _names("11", "14", "20"),  # point sensors (an FBG)
    _names("11-13", "15", "17-20"),  # means and points, not covering every node
])
def test_sparse_layouts_conform(names):
    assert state_layout_problem(names, SEGMENT_2) == ""


@pytest.mark.parametrize("names, why", [
    (_names("11-15", "15-20"), "channel '15-20' does not start after channel '11-15' ends"),
    (_names("16-20", "11-15"), "channel '11-15' does not start after channel '16-20' ends"),
    (_names("15-11"), "channel '15-11': the last node must be after the first"),
    (_names("12-12"), "channel '12-12': the last node must be after the first"),
    (_names("10-15"), "channel '10-15' is outside the segment's nodes 11..20"),
    (_names("16-21"), "channel '16-21' is outside the segment's nodes 11..20"),
    (_names("11-20")[:-1], "5 names: not 6 per channel"),
    (_names("11-20")[1:] + ["11-20/vx"], "channel '11-20': names ['11-20/vy'"),
    (["11..20/" + c for c in wire.STRAIN_COMPONENTS], "name '11..20/vx' is not '<node>/"),
    (["011/" + c for c in wire.STRAIN_COMPONENTS], "name '011/vx' is not '<node>/"),
    (_names("11-15") + ["16-20/vx", "16-20/vy", "16-20/vz", "16-20/ux", "16-20/uy", "16-20/qq"],
     "channel '16-20': names"),
])
def test_malformed_layouts_are_named(names, why):
    problem = state_layout_problem(names, SEGMENT_2)
    assert problem.startswith(why) and "\n" not in problem, problem


def _run(driver: str, domain_id: int, log_dir, estimator: bool = True):
    conformance = pytest.importorskip("soft_arm.conformance")
    report = conformance.run_conformance(driver, domain_id=domain_id, steps=12, log_dir=log_dir,
                                         estimator=estimator)
    print(report.table())
    return report


def test_simulator_sensing_sparse_without_rates_with_gaps_passes(ros_domain_id, tmp_path):
    pytest.importorskip("rclpy")
    driver = (f"{shlex.quote(PYTHON)} -m cosserat_sim.ros.simulator_node --ros-args "
              "-p sensed_nodes_per_segment:=2 -p publish_rates:=false "
              "-p sensor_drop_probability:=0.1 -p sensor_seed:=3")
    report = _run(driver, ros_domain_id, tmp_path)
    assert report.passed, report.table() + "\n" + report.driver_log
    names = report.check("joint_names").reason
    assert "sparse sensing on 8 segments (segment 1: 1-5, 6-10)" in names and " gaps" in names
    assert report.check("values_finite").reason.endswith("(no rates)")


def test_sparse_layout_fails_for_the_default_controllers(ros_domain_id, tmp_path):
    """Without estimator:=true the controllers refuse these states: controller_layout alone
    fails, with the controller's own reason and what to configure."""
    pytest.importorskip("rclpy")
    driver = (f"{shlex.quote(PYTHON)} -m cosserat_sim.ros.simulator_node --ros-args "
              "-p sensed_nodes_per_segment:=2 -p publish_rates:=false")
    report = _run(driver, ros_domain_id, tmp_path, estimator=False)
    assert {c.name for c in report.failed} == {"controller_layout"}, report.table()
    reason = report.check("controller_layout").reason
    assert "\n" not in reason
    assert reason.startswith("segment 1 at t = 0 s: the controllers reject it (unknown joint "
                             "name '1-5/vx'"), reason
    assert "estimator:=true" in reason


def test_driver_with_overlapping_channels_fails_joint_names_alone(ros_domain_id, tmp_path):
    pytest.importorskip("rclpy")
    driver = (f"{shlex.quote(PYTHON)} {shlex.quote(__file__)} overlapping --ros-args "
              "-p sensed_nodes_per_segment:=2 -p publish_rates:=false")
    report = _run(driver, ros_domain_id, tmp_path)
    assert {c.name for c in report.failed} == {"joint_names"}, report.table() + report.driver_log
    reason = report.check("joint_names").reason
    assert "\n" not in reason
    assert reason.startswith("segment 1 at t = 0 s: channel '5-10' does not start after channel "
                             "'1-5' ends (channels in increasing node order, not overlapping)"), \
        reason
