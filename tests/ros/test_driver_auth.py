"""External drivers authenticated (docs/hardware_driver.md section 12, soft_arm.driver_auth).

- examples/tag_state.py, the standard-library example a hardware driver copies, makes tags
  byte-identical to arm_interface.command_auth's for states of several stamps, layouts and
  values, and the controller's verifiers (its fast path on the CDR bytes, its general path, the
  recorder's TagCheck) accept them; it accepts the controllers' commands and rejects any other
  frame_id without raising;
- the launcher's verdict on a driver's tags (TagTally, no DDS);
- `soft-arm launch --driver` through real processes: the simulator as an external driver gets
  the run key and its run completes authenticated; the simulator with the key taken from its
  environment (a driver that does not tag) ends the run with exit 6 and one line; the same with
  --insecure completes and metrics.json says "authenticated": false.
"""
from __future__ import annotations

import importlib.util
import json
import shlex
import struct
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from arm_interface import command_auth, wire
from ros_support import child_env

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
RUN_KEY = "5a" * 32


def _example():
    spec = importlib.util.spec_from_file_location("tag_state", ROOT / "examples" / "tag_state.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tag_state = _example()


def _state(stamp_ns: int, names: list[str], position, velocity):
    """A JointState-shaped stand-in (what the example takes: header, name, position, velocity)."""
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id="")
    return SimpleNamespace(header=header, name=names, position=list(position),
                           velocity=list(velocity), effort=[])


#: (segment, stamp ns, names, position, velocity): full sensing with rates, a late stamp,
#: sparse channels without rates, a gap (no names, no values), awkward floats
MESSAGES = [
    (1, 0, wire.strain_names(range(1, 11)), np.tile([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], 10),
     np.zeros(60)),
    (3, 123_456_789_012, wire.strain_names(range(21, 31)),
     np.linspace(-30.0, 30.0, 60), np.linspace(1e-300, 5e3, 60)),
    (8, 4_200_000_000, [f"71-75/{c}" for c in wire.STRAIN_COMPONENTS]
     + [f"80/{c}" for c in wire.STRAIN_COMPONENTS],
     [-0.0, 1e-17, 1.0000001, 2.5, -7.25, 3.0e8] * 2, []),
    (5, 100_000_000, [], [], []),
]


@pytest.mark.parametrize("k, stamp, names, position, velocity", MESSAGES)
def test_example_tag_is_command_auths(k, stamp, names, position, velocity):
    key = command_auth.segment_key(RUN_KEY, k)
    assert tag_state.segment_key(RUN_KEY, k) == key
    msg = _state(stamp, names, position, velocity)
    tag_state.tag_state(msg, key)
    values = (np.asarray(position, dtype="<f8").tobytes()
              + np.asarray(velocity, dtype="<f8").tobytes())
    assert msg.header.frame_id == command_auth.tag(key, stamp, names, values)
    assert command_auth.verify(key, stamp, names, values, msg.header.frame_id)
    # another segment's key, another stamp or one value changed: not this tag
    assert not command_auth.verify(command_auth.segment_key(RUN_KEY, k % 8 + 1), stamp, names,
                                   values, msg.header.frame_id)
    assert not command_auth.verify(key, stamp + 1, names, values, msg.header.frame_id)
    if len(position):
        changed = _state(stamp, names, position, velocity)
        changed.position[0] += 1e-9
        tag_state.tag_state(changed, key)
        assert changed.header.frame_id != msg.header.frame_id


def _joint_state(stamp_ns: int, names, position, velocity, effort=()):
    import array

    from sensor_msgs.msg import JointState

    from arm_interface.ros_wire import time_msg_from_ns

    msg = JointState()
    time_msg_from_ns(stamp_ns, msg.header.stamp)
    msg.name = list(names)
    msg.position = array.array("d", np.asarray(position, dtype=float).tobytes())
    msg.velocity = array.array("d", np.asarray(velocity, dtype=float).tobytes())
    msg.effort = array.array("d", np.asarray(effort, dtype=float).tobytes())
    return msg


@pytest.mark.parametrize("k, stamp, names, position, velocity", MESSAGES)
def test_controller_and_recorder_accept_the_examples_tags(k, stamp, names, position, velocity):
    """On the wire: the rclpy message tagged by the example, serialized, passes the verifier a
    controller uses for its layout and the recorder's; a flipped tag digit passes neither."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message

    from arm_interface.wire_bytes import SegmentReader, TagCheck

    key = command_auth.segment_key(RUN_KEY, k)
    msg = _joint_state(stamp, names, position, velocity)
    tag_state.tag_state(msg, key)
    data = serialize_message(msg)
    nodes = tuple(range(10 * (k - 1) + 1, 10 * k + 1))
    checks = TagCheck({k: key})
    assert checks.authentic(k, "state", data)
    fast = SegmentReader(nodes, "state").read(data) if names == wire.strain_names(nodes) else None
    if fast is not None:  # the controller's hot path: the expected layout, read from the bytes
        assert SegmentReader(nodes, "state").tagged_by(key, fast[0])
    # the controller's general path (sparse sensing, gaps): verify over the message's arrays
    assert command_auth.verify(key, stamp, list(msg.name),
                               bytes(msg.position) + bytes(msg.velocity), msg.header.frame_id)
    last = msg.header.frame_id[-1]
    msg.header.frame_id = msg.header.frame_id[:-1] + ("0" if last != "0" else "1")
    assert not TagCheck({k: key}).authentic(k, "state", serialize_message(msg))


def test_example_verifies_the_controllers_commands():
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from arm_interface.wire_bytes import SegmentCommandWriter

    k, nodes = 2, tuple(range(11, 21))
    key = command_auth.segment_key(RUN_KEY, k)
    actuation = np.arange(60, dtype=float).reshape(10, 6) * 1e-4 - 2e-3
    data = SegmentCommandWriter(nodes, tagged=True).encode(700_000_000, actuation, key)
    msg = deserialize_message(data, JointState)
    assert tag_state.command_is_authentic(msg, key)
    assert not tag_state.command_is_authentic(msg, command_auth.segment_key(RUN_KEY, 3))
    for frame_id in ("", "hmac-sha256:" + "0" * 64, "é" * 76, "hmac-sha256:\x00", "x" * 500):
        msg.header.frame_id = frame_id
        assert tag_state.command_is_authentic(msg, key) is False
    bad = SimpleNamespace(header=SimpleNamespace(stamp=msg.header.stamp, frame_id=None),
                          name=msg.name, effort=msg.effort)
    assert tag_state.command_is_authentic(bad, key) is False
    odd = SimpleNamespace(header=SimpleNamespace(stamp=msg.header.stamp, frame_id="x"),
                          name=msg.name, effort=["not a number"])
    assert tag_state.command_is_authentic(odd, key) is False


def test_example_tags_struct_bytes():
    """The bytes covered, spelled out: int64 ns stamp, names, float64 values (little-endian)."""
    import hashlib
    import hmac

    key = b"\x01" * 32
    names = ["4/vx", "4/vy"]
    expected = hmac.new(key, struct.pack("<q", 5) + b"4/vx\n4/vy" + struct.pack("<3d", 1, 2, 3),
                        hashlib.sha256).hexdigest()
    assert tag_state.message_tag(key, 5, names, [1.0, 2.0], [3.0]) == "hmac-sha256:" + expected


# ---- the launcher's verdict (no DDS) ------------------------------------------------------------
def test_tally_verdict():
    from soft_arm.driver_auth import TagTally

    t = TagTally(n_segments=2, settle_s=1.0)
    assert t.verdict(0.0) is None
    t.record(1, False, True, 0.0)
    assert t.verdict(5.0) is None  # segment 2 has sent nothing yet
    t.record(2, False, True, 0.2)
    assert t.verdict(0.5) is None  # not settled
    line = t.verdict(1.5, publishers=1)
    assert line.startswith("states not tagged with the run key: 2 states on all 2 segments")
    assert "empty header.frame_id" in line and "1 publisher on" in line and "--insecure" in line
    assert "\n" not in line
    # one verified state anywhere (the driver tags; a stranger sent the rest): no verdict
    t.record(2, True, False, 1.6)
    assert t.verdict(9.0) is None
    mistagged = TagTally(n_segments=1, settle_s=0.0)
    mistagged.record(1, False, False, 0.0)
    assert "a tag that does not verify" in mistagged.verdict(0.0)


# ---- through real processes ---------------------------------------------------------------------
DURATION_S = "2.0"  # hydrogel: dt = 0.1 s, 20 lockstep steps


def _env(domain_id: int) -> dict[str, str]:
    env = child_env(domain_id)
    for name in (command_auth.RUN_KEY_ENV, command_auth.SEGMENT_KEY_ENV):
        env.pop(name, None)
    return env


def _launch(driver: str, out: Path, domain_id: int, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [PYTHON, "-m", "soft_arm.launcher", "bending", "--duration", DURATION_S, "--out", str(out),
         "--domain-id", str(domain_id), "--no-figures", "--command-timeout", "0.5",
         "--driver", driver, *extra],
        env=_env(domain_id), capture_output=True, text=True, timeout=180)


SIMULATOR = f"{shlex.quote(PYTHON)} -m cosserat_sim.ros.simulator_node"
#: the simulator with the run key taken out of its environment: a driver that does not tag
UNTAGGED = f"env -u {command_auth.RUN_KEY_ENV} {SIMULATOR}"


@pytest.fixture
def launch_env(ros_domain_id):
    pytest.importorskip("rclpy")
    return ros_domain_id


def test_launch_external_driver_is_given_the_run_key(launch_env, tmp_path):
    proc = _launch(SIMULATOR, tmp_path / "run", launch_env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["authenticated"] is True
    assert "authenticated: yes" in proc.stdout
    for log in (tmp_path / "run" / "logs").glob("segment_controller_*.log"):
        assert "not tagged" not in log.read_text(), log  # every state of the driver verified


def test_launch_driver_without_tags_ends_with_one_line(launch_env, tmp_path):
    proc = _launch(UNTAGGED, tmp_path / "run", launch_env)
    assert proc.returncode == 6, proc.stdout[-3000:] + proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("soft-arm launch: error: states not tagged with the run key: "), \
        proc.stderr[-2000:]
    assert "empty header.frame_id" in last and "--insecure" in last
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_launch_driver_without_tags_runs_insecure(launch_env, tmp_path):
    proc = _launch(UNTAGGED, tmp_path / "run", launch_env, "--insecure")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    warnings = [line for line in proc.stderr.splitlines() if "--insecure" in line]
    assert len(warnings) == 1 and "any process on the ROS domain can steer" in warnings[0]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["authenticated"] is False
    assert metrics["complete"] is True
    assert "authenticated: NO (--insecure)" in proc.stdout
