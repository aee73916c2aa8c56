"""`soft-arm report` and `soft-arm repair-bag` on the bags a crash, a full disk or a rogue
publisher leaves: one line on stderr, a non-zero exit, no metrics.json that looks complete
(issue 10 items 1 and 4).

Bags are written with the project's BagWriter (and cut or edited on disk afterwards); the
repaired bag is read back with ``rosbags``, a reader independent of ours.
"""
from __future__ import annotations

import errno
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from geometry_msgs.msg import Pose, PoseArray  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from arm_interface import bag_writer, wire  # noqa: E402
from arm_interface.bag_writer import BagWriter  # noqa: E402
from arm_interface.ros_wire import pack_command, pack_state  # noqa: E402
from soft_arm.cli import main as cli_main  # noqa: E402
from soft_arm.report import read_series  # noqa: E402
from synthetic_runs import (  # noqa: E402
    DESCRIPTION,
    DT,
    N_SEG,
    N_STEPS,
    NODES,
    PER_SEG,
    error_line,
    rows,
    strain_at,
    write_run,
)


def report(tmp_path: Path, bag: Path, *flags: str, capsys) -> tuple[int, str, dict | None]:
    out = tmp_path / "report"
    # these bags hold no <ns>/scenario: scored against their recorded reference, by request
    status = cli_main(["report", str(bag), "--out", str(out), "--allow-no-scenario", *flags])
    err = capsys.readouterr().err
    metrics = out / "metrics.json"
    return status, err, json.loads(metrics.read_text()) if metrics.exists() else None


def test_complete_run_with_figures(tmp_path, capsys):
    write_run(tmp_path / "bag")
    status, err, m = report(tmp_path, tmp_path / "bag", capsys=capsys)
    assert status == 0 and err == "" and m["complete"] is True
    assert m["figures"] == ["snapshots.png", "actuation.png", "tracking.png"]


def test_cut_mcap_is_incomplete_and_writes_nothing(tmp_path, capsys):
    write_run(tmp_path / "bag")
    mcap = tmp_path / "bag" / "bag_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(0.6 * len(data))])  # cut mid-record, as a full disk would
    status, err, m = report(tmp_path, tmp_path / "bag", "--no-figures", capsys=capsys)
    line = error_line(err)
    assert status == 1 and m is None
    assert "cut off" in line and "repair-bag" in line and "/arm/segment_{1,2}/state" in line
    assert "--allow-incomplete" in line
    status, err, m = report(tmp_path, tmp_path / "bag", "--no-figures", "--allow-incomplete",
                            capsys=capsys)
    assert status == 0 and m["complete"] is False and m["completeness"]["truncated"]
    recorded = m["completeness"]["topics"]["/arm/segment_1/state"]["recorded"]
    assert 0 < recorded < N_STEPS + 1 and "incomplete bag" in err


def test_bag_without_metadata_is_flagged(tmp_path, capsys):
    write_run(tmp_path / "bag")
    (tmp_path / "bag" / "metadata.yaml").unlink()
    status, err, m = report(tmp_path, tmp_path / "bag", "--no-figures", capsys=capsys)
    assert status == 1 and m is None and "no readable metadata.yaml" in error_line(err)
    status, _, m = report(tmp_path, tmp_path / "bag", "--no-figures", "--allow-incomplete",
                          capsys=capsys)
    assert status == 0 and m["completeness"]["metadata_yaml"] is False
    assert m["completeness"]["topics"]["/arm/segment_2/command"]["missing"] == 0


def test_killed_recorder_says_what_is_missing_and_repair_agrees_with_rosbags(tmp_path, capsys):
    bag = tmp_path / "bag"
    writer = write_run(bag, last_step=17, close=False)  # the recorder died after step 17
    status, err, m = report(tmp_path, bag, "--no-figures", capsys=capsys)
    line = error_line(err)
    assert status == 1 and m is None
    # states at t_18 .. t_30 were never written: 13 of 31 missing, the first at step 18
    assert "/arm/segment_{1,2}/state: 18 of 31 recorded, 13 missing, the first at t = 1.8 s " \
           "(step 18)" in line, line
    assert "/arm/segment_{1,2}/command: 18 of 30 recorded, 12 missing" in line
    assert cli_main(["repair-bag", str(bag)]) == 0
    capsys.readouterr()
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    status, err, m = report(tmp_path, bag, "--no-figures", "--allow-incomplete", capsys=capsys)
    assert status == 0 and m["completeness"]["truncated"] is None  # closed by the repair
    for k in (1, 2):
        assert counts[wire.state_topic(k)] == 18 == \
            m["completeness"]["topics"][wire.state_topic(k)]["recorded"]
    del writer


def test_lost_samples_are_counted_per_topic(tmp_path, capsys):
    write_run(tmp_path / "bag", lost_states={2: {5, 6, 7}}, lost_commands={1: {9}})
    status, err, m = report(tmp_path, tmp_path / "bag", "--no-figures", capsys=capsys)
    line = error_line(err)
    assert status == 1
    assert "/arm/segment_2/state: 28 of 31 recorded, 3 missing, the first at t = 0.5 s (step 5)" \
        in line
    assert "/arm/segment_1/command: 29 of 30 recorded, 1 missing, the first at t = 0.9 s" in line
    assert "segment_1/state" not in line and "segment_2/command" not in line


def test_commands_of_a_failed_controller_are_the_runs_not_the_bags(tmp_path, capsys):
    """Segment 2's controller died at step 10: the simulator counted 20 zero-actuation steps,
    which explain the 20 missing commands; one more missing is a loss."""
    dead = set(range(10, N_STEPS + 1))
    write_run(tmp_path / "a", lost_commands={2: dead}, zero_actuation={2: 20})
    status, err, m = report(tmp_path, tmp_path / "a", "--no-figures", capsys=capsys)
    assert status == 0 and err == "" and m["complete"] is True
    assert m["completeness"]["topics"]["/arm/segment_2/command"][
        "explained_by_zero_actuation_steps"] == 20
    write_run(tmp_path / "b", lost_commands={2: dead | {3}}, zero_actuation={2: 20})
    status, err, _ = report(tmp_path, tmp_path / "b", "--no-figures", capsys=capsys)
    assert status == 1 and "21 missing (20 explained by the simulator's zero-actuation steps), " \
                              "the first at t = 0.3 s" in error_line(err)


def _rogue(bag: BagWriter, i: int, t_ns: int) -> None:
    """Malformed messages a rogue publisher might add at step 4 (the real ones stay)."""
    if i != 4:
        return
    t = t_ns / 1e9
    short = pack_state(None, t, NODES[rows(1)], np.zeros((PER_SEG, 6)), np.zeros((PER_SEG, 6)))
    short.position = short.position[:-1]  # 17 positions for 18 names
    bag.write_message(wire.state_topic(1), short, 99)
    unknown = pack_state(None, t, NODES[rows(2)], np.zeros((PER_SEG, 6)), np.zeros((PER_SEG, 6)))
    unknown.name = [n.replace("/vx", "/qq") for n in unknown.name]
    bag.write_message(wire.state_topic(2), unknown, 99)
    nan = pack_state(None, t, NODES[rows(2)], np.zeros((PER_SEG, 6)), np.zeros((PER_SEG, 6)))
    nan.position[4] = float("nan")
    bag.write_message(wire.state_topic(2), nan, 99)
    for stamp in (t + 0.05, 1e6):  # off the grid; far in the future
        bag.write_message(wire.state_topic(1), pack_state(
            None, stamp, NODES[rows(1)], np.zeros((PER_SEG, 6)), np.zeros((PER_SEG, 6))), 99)
    wrong_nodes = pack_state(None, t + DT, NODES[rows(2)], np.zeros((PER_SEG, 6)),
                             np.zeros((PER_SEG, 6)))
    bag.write_message(wire.state_topic(1), wrong_nodes, 99)  # segment 2's nodes on segment 1
    cmd = pack_command(t, NODES[rows(1)], np.zeros((PER_SEG, 6)))
    cmd.effort = cmd.effort[:5]
    bag.write_message(wire.command_topic(1), cmd, 99)
    bag.write_message(wire.command_topic(2), pack_command(t, NODES[rows(2)], np.full(
        (PER_SEG, 6), 1e6)), 99)  # well-formed: the simulator's limits judge it, not the report
    bag.write(wire.command_topic(2), b"\x00\x01\x00\x00garbage", 99)  # not CDR of a JointState
    poses = PoseArray(poses=[Pose()])
    bag.write_message(wire.BACKBONE_TOPIC, poses, 99)
    bag.write_message(DESCRIPTION, String(data="{not json"), 99)


def test_malformed_messages_are_skipped_and_counted(tmp_path, capsys):
    write_run(tmp_path / "bag", extra=_rogue)
    status, err, m = report(tmp_path, tmp_path / "bag", capsys=capsys)
    assert status == 0, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("soft-arm report: warning: skipped malformed")
    assert m["complete"] is True
    assert m["completeness"]["skipped_messages"] == {
        "state": 6, "command": 1, "undecodable": 1, "backbone": 1, "description": 1}
    assert m["malformed_commands_recorded"] == 1
    assert m["samples"] == N_STEPS
    # the rogue's states replaced none of the run's, nor added a sample time
    series = read_series(tmp_path / "bag")
    np.testing.assert_array_equal(series.strain[:, 1:], np.stack(
        [strain_at(i * DT) + 0.01 for i in range(N_STEPS + 1)]))
    assert np.all(series.actuation[1:, 4:] == 1.0)  # segment 2's first command at each stamp


def test_malformed_states_in_place_of_the_real_ones_are_missing(tmp_path, capsys):
    def replace(bag, i, t_ns):
        if i in (3, 4):
            bad = pack_state(None, t_ns / 1e9, NODES[rows(2)], np.zeros((PER_SEG, 6)),
                             np.zeros((PER_SEG, 6)))
            bad.velocity = bad.velocity[:2]
            bag.write_message(wire.state_topic(2), bad, 99)

    write_run(tmp_path / "bag", lost_states={2: {3, 4}}, extra=replace)
    status, err, m = report(tmp_path, tmp_path / "bag", "--no-figures", capsys=capsys)
    assert status == 1 and m is None
    assert "/arm/segment_2/state: 29 of 31 recorded, 2 missing, the first at t = 0.3 s" \
        in error_line(err)


def test_killed_simulator_nan_backbone_no_figure_crash(tmp_path, capsys):
    """The simulator died after step 12 with a NaN backbone: incomplete (exit 1, nothing
    written); with --allow-incomplete the metrics say so and the snapshots are left out with one
    line, instead of `ValueError: Axis limits cannot be NaN or Inf`."""
    write_run(tmp_path / "bag", last_step=12, positions=float("nan"))
    status, err, m = report(tmp_path, tmp_path / "bag", capsys=capsys)
    assert status == 1 and m is None and not (tmp_path / "report").exists()
    assert "segment_{1,2}/state: 13 of 31 recorded" in error_line(err)
    status, err, m = report(tmp_path, tmp_path / "bag", "--allow-incomplete", capsys=capsys)
    assert status == 0 and m["complete"] is False
    assert m["figures"] == ["actuation.png", "tracking.png"]
    assert "snapshots.png not drawn: no sample with the whole backbone" in err
    assert "Traceback" not in err


def test_no_state_at_all_and_not_a_bag(tmp_path, capsys):
    write_run(tmp_path / "bag", lost_states={1: set(range(31)), 2: set(range(31))})
    status, err, m = report(tmp_path, tmp_path / "bag", capsys=capsys)
    assert status == 2 and m is None and "no well-formed state message" in error_line(err)
    (tmp_path / "empty").mkdir()
    status, err, m = report(tmp_path, tmp_path / "empty", capsys=capsys)
    assert status == 2 and m is None and "holds no .mcap file" in error_line(err)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    status, err, m = report(tmp_path, tmp_path / "junk", capsys=capsys)
    assert status == 2 and "not an MCAP file" in error_line(err)


# ---- repair-bag on a full disk ----------------------------------------------------------------
def test_repair_bag_on_a_full_disk_leaves_the_bag_as_it_was(tmp_path, capsys, monkeypatch):
    bag = tmp_path / "bag"
    write_run(bag, last_step=10, close=False)
    mcap = bag / "bag_0.mcap"
    before = mcap.read_bytes()
    real_open = open

    class FullDisk:
        """A file whose writes fail as on a full disk (after the first few bytes)."""

        def __init__(self, f):
            self.f, self.n = f, 0

        def write(self, data):
            self.n += len(data)
            if self.n > 64:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(data)

        def __getattr__(self, name):
            return getattr(self.f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

    def full_open(file, mode="r", *args, **kwargs):
        f = real_open(file, mode, *args, **kwargs)
        return FullDisk(f) if str(file).endswith(".repair") and "w" in mode else f

    monkeypatch.setattr(bag_writer, "open", full_open, raising=False)
    status = cli_main(["repair-bag", str(bag)])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert "No space left on device" in lines[0] and lines[0].startswith(
        "soft-arm repair-bag: error: ")
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap", "metadata.yaml"]
    assert mcap.read_bytes() == before
    monkeypatch.undo()
    assert cli_main(["repair-bag", str(bag)]) == 0  # with room on the disk it works


@pytest.mark.parametrize("lost_clock, mode, lacking", [
    ((), "lockstep", []),
    ((7,), "lockstep", [f"{wire.CLOCK_TOPIC}: {N_STEPS} of {N_STEPS + 1}"]),
    ((7,), "realtime", []),  # a real-time run's /clock is not held to every step
])
def test_launcher_holds_a_lockstep_bag_to_a_clock_per_step(tmp_path, lost_clock, mode, lacking):
    """`soft-arm launch`'s completeness check: in lockstep every step's /clock is in the bag."""
    from rosgraph_msgs.msg import Clock

    from soft_arm.launcher import Launch, LaunchSettings

    def clock(bag, i, t_ns):
        bag.add_topic(wire.CLOCK_TOPIC, "rosgraph_msgs/msg/Clock")
        if i not in lost_clock:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 10**9)
            bag.write_message(wire.CLOCK_TOPIC, msg, 9 + 2 * i)

    write_run(tmp_path / "bag", extra=clock)
    launch = Launch(LaunchSettings(mode=mode, namespace="/arm", quiet=True))
    assert launch._check_complete(tmp_path / "bag", N_SEG, N_STEPS, 0) == lacking
