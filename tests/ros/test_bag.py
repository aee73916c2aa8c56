"""MCAP bags: the writer, crash repair, and the recorder node between real processes over DDS.

Bags are read back with two readers independent of our code: ``rosbags`` (rosbag2 Reader +
its own CDR deserializer with the Jazzy type store) and ``mcap`` + ``mcap_ros2``.

Run as a script (``python tests/ros/test_bag.py publish MODE``) this file is the publisher process.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PYTHONPATH = os.pathsep.join(
    str(ROOT / "src" / p) for p in ("arm_interface", "cosserat_sim", "segment_controller",
                                    "reference_gen", "soft_arm")
)
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PYTHON = str(VENV_PYTHON if VENV_PYTHON.exists() else sys.executable)

N_MESSAGES = 150
NODES_1 = tuple(range(1, 11))
NODES_2 = tuple(range(11, 21))
REF_T = 40


# ---- the publisher process --------------------------------------------------------------------
def _state_values(i: int) -> tuple[np.ndarray, np.ndarray]:
    base = np.arange(60.0).reshape(10, 6)
    return base + i, -(base + 0.5 * i)


def _command_values(i: int) -> np.ndarray:
    return np.sin(np.arange(60.0).reshape(10, 6) + i)


def _reference_values() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    times = 0.1 * np.arange(REF_T)
    strain = np.cos(times[:, None, None] + np.arange(60.0).reshape(1, 10, 6))
    return times, strain, -strain, 2 * strain


def _publisher_main(mode: str) -> None:
    import rclpy
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    from arm_interface import ros_wire, wire

    rclpy.init()
    node = rclpy.create_node("bag_test_publisher")

    def wait_matched(pubs, timeout=30.0):
        t_end = time.monotonic() + timeout
        while any(p.get_subscription_count() == 0 for p in pubs):
            if time.monotonic() > t_end:
                raise SystemExit("publisher: no subscriber matched")
            time.sleep(0.02)

    state = node.create_publisher(JointState, wire.state_topic(1), ros_wire.qos_profile("state"))
    if mode == "normal":
        reference = node.create_publisher(JointTrajectory, wire.reference_topic(1),
                                          ros_wire.qos_profile("reference"))
        command = node.create_publisher(JointState, wire.command_topic(2),
                                        ros_wire.qos_profile("command"))
        clock = node.create_publisher(Clock, wire.CLOCK_TOPIC, ros_wire.qos_profile("clock"))
        extra = node.create_publisher(String, "/arm/extra", 10)
        outside = node.create_publisher(String, "/not_the_arm/chatter", 10)
        times, ref, ref_rate, ref_accel = _reference_values()
        # published before the recorder exists: only transient-local durability delivers it
        reference.publish(ros_wire.pack_reference(times, NODES_1, ref, ref_rate, ref_accel))
        print("READY", flush=True)
        wait_matched([state, command, clock, extra])
        print("MATCHED", flush=True)
        for i in range(N_MESSAGES):
            s, r = _state_values(i)
            state.publish(ros_wire.pack_state(None, 0.1 * i, NODES_1, s, r))
            command.publish(ros_wire.pack_command(0.1 * i, NODES_2, _command_values(i)))
            clock.publish(Clock(clock=ros_wire.time_msg(0.1 * i)))
            extra.publish(String(data=f"extra {i}"))
            outside.publish(String(data="not recorded"))
            time.sleep(0.002)
        for p in (state, command, clock, extra):
            p.wait_for_all_acked(Duration(seconds=10))
        print("DONE", flush=True)
        sys.stdin.read()  # stay alive (the reference stays latched) until the test closes stdin
    elif mode == "stream":
        print("READY", flush=True)
        wait_matched([state])
        print("MATCHED", flush=True)
        zeros = np.zeros((10, 6))
        msg = None
        i = 0
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end:
            s = zeros.copy()
            s[0, 0] = i
            msg = ros_wire.pack_state(msg, time.time(), NODES_1, s, zeros)  # stamp = wall time
            state.publish(msg)
            i += 1
            time.sleep(0.005)
    node.destroy_node()
    rclpy.try_shutdown()


# ---- helpers ----------------------------------------------------------------------------------
def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain),
               PYTHONPATH=PYTHONPATH)
    return env


def _start(args: list[str], domain: int, stdin=subprocess.DEVNULL) -> subprocess.Popen:
    return subprocess.Popen([PYTHON, *args], env=_env(domain), stdin=stdin, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=str(ROOT))


def _expect_line(proc: subprocess.Popen, line: str, timeout: float = 40.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        got = proc.stdout.readline()
        if got.strip() == line:
            return
        if not got and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"process did not print {line!r}; stderr:\n{proc.stderr.read()}")


def _recorder(bag: Path, domain: int, *extra: str) -> subprocess.Popen:
    return _start(["-m", "cosserat_sim.ros.recorder_node", "--ros-args", "-p", f"output:={bag}",
                   "-p", "arm.n_segments:=2", *extra], domain)


def _stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 20.0) -> tuple[int, str]:
    if proc.poll() is None and sig is not None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"process {proc.args} did not stop on {sig!r}:\n{err}")
    return proc.returncode, err


def _metadata_counts(bag: Path) -> dict[str, int]:
    import yaml

    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return {}
    return {t["topic_metadata"]["name"]: t["message_count"]
            for t in info["topics_with_message_count"]}


def _rosbag2_metadata(mcap_file: Path) -> dict:
    """The metadata in the file's last ``rosbag2`` record (the one rosbag2's reader keeps), read
    with mcap's own reader; it must equal metadata.yaml's."""
    import yaml
    from mcap.reader import make_reader

    with open(mcap_file, "rb") as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    assert records, f"{mcap_file} has no rosbag2 metadata record"
    info = yaml.safe_load(records[-1].metadata["serialized_metadata"])
    beside = yaml.safe_load((mcap_file.parent / "metadata.yaml").read_text())
    assert beside == {"rosbag2_bagfile_information": info}
    return info


def _rosbags_read(bag: Path) -> dict[str, list]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list] = {}
    with Reader(bag) as reader:
        assert reader.message_count == sum(c.msgcount for c in reader.connections)
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(typestore.deserialize_cdr(raw, conn.msgtype))
    return out


def _mcap_read(mcap_file: Path) -> dict[str, list]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.setdefault(channel.topic, []).append(decoded)
    return out


# ---- in-process: writer, schemas, repair ------------------------------------------------------
def test_writer_round_trip_with_independent_readers(tmp_path):
    from rosgraph_msgs.msg import Clock

    from arm_interface import ros_wire
    from arm_interface.bag_writer import BagWriter, message_definition, read_bag

    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        w.add_topic("/arm/segment_1/state", "sensor_msgs/msg/JointState")
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for i in range(30):
            s, r = _state_values(i)
            w.write_message("/arm/segment_1/state",
                            ros_wire.pack_state(None, 0.1 * i, NODES_1, s, r), 10**18 + i)
            w.write_message("/clock", Clock(clock=ros_wire.time_msg(0.1 * i)), 10**18 + i)
    assert _metadata_counts(bag) == {"/arm/segment_1/state": 30, "/clock": 30}
    text = message_definition("sensor_msgs/msg/JointState")
    assert (text.startswith("# This is a message")
            and "\n" + "=" * 80 + "\nMSG: std_msgs/msg/Header\n" in text)
    assert "MSG: builtin_interfaces/msg/Time" in text
    for msgs in (_rosbags_read(bag), _mcap_read(bag / "bag_0.mcap")):
        assert len(msgs["/arm/segment_1/state"]) == 30 and len(msgs["/clock"]) == 30
        m = msgs["/arm/segment_1/state"][7]
        assert list(m.name) == ros_wire.wire.strain_names(NODES_1)
        assert np.array_equal(np.asarray(m.position).reshape(10, 6), _state_values(7)[0])
        assert m.header.stamp.nanosec == 700_000_000
    ours = list(read_bag(bag))
    assert [m.topic for m in ours[:2]] == ["/arm/segment_1/state", "/clock"]
    assert ros_wire.unpack_state(ours[14].msg)[0] == 0.7


def test_repair_truncated_file_at_any_cut(tmp_path):
    from std_msgs.msg import String

    from arm_interface.bag_writer import BagError, BagWriter, read_bag, repair_bag

    src = tmp_path / "src"
    w = BagWriter(src, chunk_size=2048)
    w.add_topic("/arm/text", "std_msgs/msg/String")
    sent = [f"message {i} " + "x" * (i % 50) for i in range(400)]
    for i, text in enumerate(sent):
        w.write_message("/arm/text", String(data=text), 10**15 + 1000 * i)
    w.close()
    data = (src / "src_0.mcap").read_bytes()
    recovered = []
    for frac in (0.02, 0.3, 0.55, 0.8, 0.97, 0.999):
        cut = tmp_path / f"cut{frac}"
        cut.mkdir()
        (cut / f"cut{frac}_0.mcap").write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(BagError, match="cut off"):
            list(read_bag(cut))
        report = repair_bag(cut)
        assert not report.was_complete and report.stop_reason
        msgs = _rosbags_read(cut).get("/arm/text", [])
        assert [m.data for m in msgs] == sent[: len(msgs)]  # a prefix, nothing garbled
        assert report.messages == len(msgs) == _metadata_counts(cut).get("/arm/text", 0)
        recovered.append(len(msgs))
    assert recovered == sorted(recovered) and recovered[-1] > 350 and recovered[0] < 50
    # a complete bag survives repair unchanged in content
    assert repair_bag(src).was_complete and len(_rosbags_read(src)["/arm/text"]) == 400


def test_repair_rejects_non_bags(tmp_path, capsys):
    from arm_interface.bag_writer import BagError, repair_bag, repair_main

    with pytest.raises(BagError, match="not a bag directory: it holds no .mcap file"):
        repair_bag(tmp_path)
    with pytest.raises(BagError, match="no such directory"):
        repair_bag(tmp_path / "missing")
    (tmp_path / "x.mcap").write_bytes(b"this is not mcap data")
    with pytest.raises(BagError, match="not an MCAP file"):
        repair_bag(tmp_path)
    (tmp_path / "x.mcap").unlink()
    assert repair_main([str(tmp_path)]) == 2
    assert "not a bag directory" in capsys.readouterr().err
    with pytest.raises(BagError, match="not an empty directory"):
        (tmp_path / "junk").write_text("x")
        from arm_interface.bag_writer import BagWriter
        BagWriter(tmp_path)


# ---- real processes over DDS ------------------------------------------------------------------
def test_recorder_records_everything_published(tmp_path):
    from arm_interface import ros_wire

    domain = 47
    bag = tmp_path / "run"
    pub = _start([str(Path(__file__)), "publish", "normal"], domain, stdin=subprocess.PIPE)
    rec = None
    try:
        _expect_line(pub, "READY")
        rec = _recorder(bag, domain)
        _expect_line(pub, "MATCHED")
        _expect_line(pub, "DONE")
        # every message is acknowledged by the recorder's readers; SIGINT now must lose none
        # of them (the recorder drains its readers before closing the bag)
        rc, err = _stop(rec, signal.SIGINT)
        assert rc == 0, err
        assert "closed" in err
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
        _stop(pub, sig=None)  # closing its stdin ends it

    counts = _metadata_counts(bag)
    expected = {"/arm/segment_1/state": N_MESSAGES, "/arm/segment_2/command": N_MESSAGES,
                "/clock": N_MESSAGES, "/arm/extra": N_MESSAGES, "/arm/segment_1/reference": 1}
    for topic, n in expected.items():
        assert counts.get(topic) == n, (topic, counts)
    assert "/not_the_arm/chatter" not in counts
    info = _rosbag2_metadata(bag / "run_0.mcap")  # the .mcap alone says as much
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {t: topics[t]["message_count"] for t in expected} == expected
    assert info["ros_distro"] == "jazzy" and info["message_count"] == sum(counts.values())
    # RIHS01 hashes as Jazzy publishes them
    assert topics["/arm/segment_1/state"]["topic_metadata"]["type_description_hash"] == \
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    assert topics["/arm/extra"]["topic_metadata"]["type_description_hash"] == \
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"

    times, ref, ref_rate, ref_accel = _reference_values()
    for msgs in (_rosbags_read(bag), _mcap_read(bag / "run_0.mcap")):
        # plus the recorder's own status on /diagnostics (soft_arm/recorder: nothing lost)
        assert {t: len(v) for t, v in msgs.items() if t != "/diagnostics"} == expected
        for i, m in enumerate(msgs["/arm/segment_1/state"]):
            assert list(m.name) == ros_wire.wire.strain_names(NODES_1)
            s, r = _state_values(i)
            assert np.array_equal(np.asarray(m.position), s.reshape(-1))
            assert np.array_equal(np.asarray(m.velocity), r.reshape(-1))
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == round(0.1 * i * 1e9)
        for i, m in enumerate(msgs["/arm/segment_2/command"]):
            assert list(m.name) == ros_wire.wire.actuation_names(NODES_2)
            assert np.array_equal(np.asarray(m.effort), _command_values(i).reshape(-1))
        assert [c.clock.sec * 10**9 + c.clock.nanosec for c in msgs["/clock"]] == [
            round(0.1 * i * 1e9) for i in range(N_MESSAGES)]
        assert [m.data for m in msgs["/arm/extra"]] == [f"extra {i}" for i in range(N_MESSAGES)]
        traj = msgs["/arm/segment_1/reference"][0]
        assert len(traj.points) == REF_T
        assert np.array_equal(np.asarray(traj.points[13].positions), ref[13].reshape(-1))
        assert np.array_equal(np.asarray(traj.points[13].accelerations), ref_accel[13].reshape(-1))
        assert traj.points[13].time_from_start.nanosec == 300_000_000


def test_recorder_killed_loses_under_a_second(tmp_path):
    from arm_interface.bag_writer import BagError, read_bag, repair_bag

    domain = 48
    bag = tmp_path / "killed"
    pub = _start([str(Path(__file__)), "publish", "stream"], domain)
    rec = None
    try:
        _expect_line(pub, "READY")
        rec = _recorder(bag, domain)
        _expect_line(pub, "MATCHED")
        time.sleep(2.5)
        t_kill = time.time()
        rec.send_signal(signal.SIGKILL)
        rec.communicate(timeout=10)
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
        _stop(pub, signal.SIGTERM)

    assert (bag / "metadata.yaml").exists()  # provisional metadata: still recognisable as a bag
    with pytest.raises(BagError, match="repair-bag"):
        list(read_bag(bag))
    report = repair_bag(bag)
    assert not report.was_complete
    everything = _rosbags_read(bag)
    msgs = everything["/arm/segment_1/state"]
    # (besides the states: the recorder's own status on /diagnostics)
    assert report.messages == sum(len(v) for v in everything.values()) and len(msgs) > 100
    assert _rosbag2_metadata(bag / "killed_0.mcap")["message_count"] == report.messages
    seq = [int(m.position[0]) for m in msgs]
    assert seq == list(range(seq[0], seq[0] + len(seq)))  # contiguous: nothing dropped inside
    last_stamp = msgs[-1].header.stamp.sec + msgs[-1].header.stamp.nanosec * 1e-9
    print(f"killed recorder: {len(msgs)} messages recovered, the last {t_kill - last_stamp:.3f} s "
          "before the kill")
    assert t_kill - last_stamp < 1.0
    assert len(_mcap_read(bag / "killed_0.mcap")["/arm/segment_1/state"]) == len(msgs)


def test_recorder_without_output_fails_clearly(tmp_path):
    proc = _start(["-m", "cosserat_sim.ros.recorder_node"], 49)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "parameter 'output'" in err


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "publish":
        _publisher_main(sys.argv[2])
    else:
        sys.exit("usage: test_bag.py publish normal|stream")
