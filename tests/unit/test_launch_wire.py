"""The launcher's judgement of a run from the wire, without DDS (issue 26, parts 3-5):

- DriverView: started, progress, finished, failed and silence from the driver's heartbeat,
  states and driver status, whatever the driver prints;
- first_status_name: the look at a DiagnosticArray's first bytes that spares parsing the other
  nodes' statuses, against rclpy's own serialization;
- the reason of an incomplete run: the first failing node's own line from its log, and the
  summary's figures marked partial.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from soft_arm.launch_children import Child, exit_text
from soft_arm.launch_monitor import DriverView, first_status_name
from soft_arm.launch_summary import RunEnd, figures_line, first_error_line, incomplete_reason


def _status(view: DriverView, message: str, now: float, level: int = 0, **values) -> None:
    view.driver_status("soft_arm/hardware", level, message,
                       {k: str(v) for k, v in values.items()}, now)


def test_states_alone_start_and_advance_a_driver_that_says_nothing_else():
    view = DriverView(total=20)
    assert not view.started and view.silent_for(5.0) is None
    view.beat(1.0)  # a heartbeat during the handshake: alive, not started
    assert not view.started and view.silent_for(4.0) == pytest.approx(3.0)
    view.state(0, 2.0)
    assert view.started and view.step == 0
    view.state(10, 3.0)
    view.state(20, 4.0)
    assert view.step == 20 and view.rate == pytest.approx(10.0)
    assert view.stepped_until == 4.0 and not view.finished


def test_driver_status_says_finished_failed_or_stopped():
    view = DriverView(total=20)
    _status(view, "running", 1.0, step=0, n_steps=30)
    assert view.started and view.total == 30  # the driver's own count wins
    _status(view, "finished: 30 steps in 3.00 s (10.0 steps/s)", 4.0, step=30,
            steps_per_s=10.0)
    assert view.finished and view.finished_rate == 10.0 and view.step == 30
    failed = DriverView(total=20)
    _status(failed, "solver error at step 10 (t = 1 s): no convergence", 2.0, level=2, step=9)
    assert failed.failed.startswith("solver error at step 10") and not failed.finished
    stopped = DriverView(total=20)
    _status(stopped, "stopped by SIGINT after 5 of 20 steps", 2.0, level=1, step=5)
    assert stopped.stopped.startswith("stopped by SIGINT")


def test_failed_segments_from_the_driver_status():
    view = DriverView(total=20)
    _status(view, "running: all segments failed [1, 2]", 1.0, step=3, failed_segments="1,2",
            all_segments_failed="true")
    assert view.failed_segments() == [1, 2] and view.all_segments_failed()


def test_first_status_name_reads_rclpy_serialization():
    pytest.importorskip("rclpy")
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    for frame_id in ("", "x", "hmac-sha256:" + "0" * 64, "abcde"):
        for name in ("soft_arm/simulator", "soft_arm/segment_controller_3", "a"):
            msg = DiagnosticArray()
            msg.header.frame_id = frame_id
            msg.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name=name, message="m",
                                           values=[KeyValue(key="step", value="3")])]
            assert first_status_name(serialize_message(msg)) == name, (frame_id, name)
    assert first_status_name(serialize_message(DiagnosticArray())) is None
    assert first_status_name(b"\x00\x01\x00") is None  # too short: never raises


def _child(tmp_path: Path, name: str, text: str, code: int | None) -> Child:
    log = tmp_path / f"{name}.log"
    log.write_text(f"$ python -m {name}\n" + text)
    proc = SimpleNamespace(returncode=code, poll=lambda: code, pid=0)
    return Child(name, [name], proc, log)  # type: ignore[arg-type]


def test_first_error_line_takes_the_node_own_message(tmp_path):
    c = _child(tmp_path, "segment_controller_1",
               "[INFO] [10.5] [arm.segment_controller_1]: segment 1: nodes 1..10\n"
               "[WARN] [12.25] [arm.segment_controller_1]: rejected state at t = 0.000000 s: "
               "state covers nodes (1, 2), this segment owns (1, 2, 3) (1 layout so far)\n", 0)
    stamp, line = first_error_line(c.log)
    assert stamp == 12.25 and line.startswith("rejected state at t = 0.000000 s: state covers")
    plain = _child(tmp_path, "simulator", "progress 3/20\nerror: solver error at step 4\n", 1)
    assert first_error_line(plain.log) == (float("inf"), "solver error at step 4")


def test_reason_of_an_incomplete_run(tmp_path):
    ok = "[INFO] [1.0] [arm.x]: fine\n"
    layout = ("[WARN] [5.0] [arm.segment_controller_2]: rejected state at t = 0.000000 s: "
              "state covers nodes (2,), this segment owns (3, 4) (1 layout so far)\n")
    driver = _child(tmp_path, "simulator", ok, 0)
    seg1 = _child(tmp_path, "segment_controller_1",
                  layout.replace("5.0", "6.0").replace("_2", "_1"), 0)
    seg2 = _child(tmp_path, "segment_controller_2", layout, 0)
    view = DriverView(total=20)
    _status(view, "finished: 20 steps: all segments failed [1, 2]", 3.0, step=20,
            failed_segments="1,2", all_segments_failed="true")
    reason = incomplete_reason(RunEnd(driver, [driver, seg1, seg2], view), "the bag")
    assert reason.startswith("segment_controller_2: rejected state") and "state covers" in reason
    # a driver killed by a signal could say nothing: the launcher says what happened
    killed = _child(tmp_path, "simulator", ok, -9)
    view = DriverView(total=1200)
    view.state(92, 1.0)
    assert incomplete_reason(RunEnd(killed, [killed], view), "the bag") == \
        "simulator exited with code -9 (killed by SIGKILL) after step 92 of 1200"
    # the driver's own ERROR status comes first
    failed = DriverView(total=20)
    _status(failed, "solver error at step 10", 2.0, level=2, step=9)
    assert incomplete_reason(RunEnd(driver, [driver], failed), "x") == \
        "simulator: solver error at step 10"
    # a stall is the launcher's own line
    assert incomplete_reason(RunEnd(driver, [driver], view, stalled="the driver stalled"),
                             "x") == "the driver stalled"


def test_figures_of_an_incomplete_run_are_marked_partial():
    metrics = {"nrmse_percent": {"ux": 1.47, "uy": 2.79}}
    assert figures_line(metrics, partial=False) == "NRMSE %: ux 1.47, uy 2.79"
    line = figures_line(metrics, partial=True)
    assert line.startswith("partial figures (run incomplete") and "ux 1.47" in line


def test_exit_text():
    assert exit_text(1) == "exited with code 1"
    assert exit_text(-9) == "exited with code -9 (killed by SIGKILL)"


def test_reason_skips_what_a_controller_said_before_the_stepping(tmp_path):
    import time

    before, after = time.time() - 10.0, time.time() + 1.0
    seg = _child(tmp_path, "segment_controller_1",
                 f"[WARN] [{before:.6f}] [arm.segment_controller_1]: segment 1: 1 of 2 command "
                 f"readers matched after 5 s: answering\n"
                 f"[WARN] [{after:.6f}] [arm.segment_controller_1]: rejected state at t = "
                 f"0.000000 s: state covers nodes (1,), this segment owns (1, 2)\n", 0)
    driver = _child(tmp_path, "simulator", "", 0)
    view = DriverView(total=20)
    view.state(0, time.monotonic())
    _status(view, "finished: all segments failed [1]", time.monotonic(), step=20,
            failed_segments="1", all_segments_failed="true")
    reason = incomplete_reason(RunEnd(driver, [driver, seg], view), "the bag")
    assert reason.startswith("segment_controller_1: rejected state"), reason


def _bag(tmp_path: Path, counts: dict[str, int]) -> Path:
    import yaml

    bag = tmp_path / "bag"
    bag.mkdir()
    topics = [{"topic_metadata": {"name": name}, "message_count": n}
              for name, n in counts.items()]
    (bag / "metadata.yaml").write_text(yaml.safe_dump(
        {"rosbag2_bagfile_information": {"topics_with_message_count": topics}}))
    return bag


def test_a_run_whose_end_the_monitor_missed_is_judged_from_the_bag(tmp_path):
    from soft_arm.launch_summary import summarize

    settings = SimpleNamespace(namespace="/arm", mode="lockstep", driver=None, report=False,
                               out=str(tmp_path), figures=False)
    driver = _child(tmp_path, "simulator", "", 0)
    whole = {f"/arm/segment_{k}/state": 21 for k in (1, 2)}
    whole.update({"/arm/backbone": 21, "/clock": 21})

    def judge(counts, view):
        said: list[str] = []
        run = tmp_path / f"run{len(list(tmp_path.glob('run*')))}"
        run.mkdir()
        bag = _bag(run, counts)
        return summarize(settings, RunEnd(driver, [driver], view), bag, 2, 20, True, 0,
                         said.append), said

    # only step 0 heard, no final status; the driver exited 0 and the bag holds every step
    view = DriverView(total=20)
    view.state(0, 1.0)
    summary, said = judge(whole, view)
    assert summary.exit_code == 0 and summary.error is None, said
    assert any("final status was not heard" in line for line in said)
    assert view.step == 20
    # the same, but the bag lacks the last steps: incomplete, with the bag's account
    view = DriverView(total=20)
    view.state(0, 1.0)
    short = dict(whole, **{"/arm/segment_2/state": 12})
    summary, said = judge(short, view)
    assert summary.exit_code != 0
    assert "ended after step 0 of 20 without finishing" in summary.error


def _bag_with_statuses(path: Path, n_segments: int, n_steps: int, statuses) -> Path:
    """A real MCAP bag: every step's state on each segment, the backbone and /clock, and the
    driver's statuses (message, level, values) on /diagnostics, one per 10 ms."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from arm_interface.bag_writer import BagWriter

    t0 = 1_700_000_000 * 10**9
    with BagWriter(path) as bag:
        topics = {f"/arm/segment_{k}/state": ("sensor_msgs/msg/JointState", JointState())
                  for k in range(1, n_segments + 1)}
        topics["/arm/backbone"] = ("geometry_msgs/msg/PoseArray", PoseArray())
        topics["/clock"] = ("rosgraph_msgs/msg/Clock", Clock())
        for name, (type_str, _) in topics.items():
            bag.add_topic(name, type_str)
        bag.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
        for i in range(n_steps + 1):
            for name, (_, msg) in topics.items():
                bag.write(name, serialize_message(msg), t0 + i * 10**7)
        for j, (message, level, values) in enumerate(statuses):
            msg = DiagnosticArray()
            msg.status = [DiagnosticStatus(
                level=bytes([level]), name="soft_arm/simulator", message=message,
                values=[KeyValue(key=key, value=str(v)) for key, v in values.items()])]
            bag.write("/diagnostics", serialize_message(msg), t0 + j * 10**7)
    return path


def test_a_missed_end_takes_the_driver_statuses_from_the_bag(tmp_path):
    pytest.importorskip("rclpy")
    from soft_arm.launch_summary import summarize

    settings = SimpleNamespace(namespace="/arm", mode="lockstep", driver=None, report=False,
                               out=str(tmp_path), figures=False)
    driver = _child(tmp_path, "simulator", "", 0)
    seg = _child(tmp_path, "segment_controller_2",
                 "[WARN] [5.0] [arm.segment_controller_2]: rejected state at t = 0.000000 s: "
                 "state covers nodes (2,), this segment owns (3, 4)\n", 0)
    def judge(name, statuses, children, heard_step=None):
        view = DriverView(total=20)
        if heard_step is not None:
            view.state(heard_step, 1.0)
        said: list[str] = []
        bag = _bag_with_statuses(tmp_path / name, 2, 20, statuses)
        return summarize(settings, RunEnd(driver, children, view), bag, 2, 20, True, 0,
                         said.append), said

    # the monitor heard step 0 only; the bag holds every step and the statuses saying that
    # both segments failed: the run is incomplete, with the controller's reason
    summary, said = judge("failed", [
        ("running", 0, {"step": 0, "n_steps": 20}),
        ("finished: 20 steps: all segments failed [1, 2]", 0,
         {"step": 20, "n_steps": 20, "failed_segments": "1,2", "all_segments_failed": "true"})],
        [driver, seg], heard_step=0)
    assert summary.exit_code != 0, said
    assert summary.error.startswith("run incomplete: segment_controller_2: rejected state"), \
        summary.error
    assert any("2 of its statuses read from the bag" in line for line in said), said
    # the driver's ERROR status, recorded only: its message is the reason
    summary, said = judge("error", [("solver error at step 4", 2, {"step": 3, "n_steps": 20})],
                          [driver])
    assert summary.error == "run incomplete: simulator: solver error at step 4", said
    # a clean finish recorded only: complete
    summary, said = judge("clean", [("finished: 20 steps", 0, {"step": 20, "n_steps": 20})],
                          [driver])
    assert summary.exit_code == 0 and summary.error is None, said
    assert "bag complete: 21 samples on each of 3 topics" in said, said
