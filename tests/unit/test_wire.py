"""The wire contract: topic/joint names, QoS, time conversion, message packing round trips."""
from __future__ import annotations

import array
import math

import numpy as np
import pytest

from arm_interface import wire
from arm_interface.wire import WireError

ros_wire = pytest.importorskip("arm_interface.ros_wire")
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

NODES = tuple(range(11, 21))  # segment 2 of an N = 80, 8-segment arm


def test_topic_names():
    assert wire.state_topic(3) == "/arm/segment_3/state"
    assert wire.command_topic(8) == "/arm/segment_8/command"
    assert wire.reference_topic(1, "/left_arm/") == "/left_arm/segment_1/reference"
    assert wire.state_topic(2, "") == "/segment_2/state"
    assert wire.CLOCK_TOPIC == "/clock" and wire.DIAGNOSTICS_TOPIC == "/diagnostics"
    assert wire.MARKERS_TOPIC == "/arm/markers" and wire.BACKBONE_TOPIC == "/arm/backbone"
    assert wire.parse_segment_topic("/arm/segment_12/command") == ("/arm", 12, "command")
    assert wire.parse_segment_topic("/arm/segment_0/command") is None
    assert wire.topic_kind("/arm/segment_4/reference") == "reference"
    assert wire.topic_kind("/other/thing") is None
    topics = wire.segment_topics(8)
    assert len(topics) == 8 * 3 + 4 and topics["/arm/segment_5/reference"] == wire.REFERENCE_TYPE
    for bad in (0, -1, 1.5, True):
        with pytest.raises(WireError):
            wire.state_topic(bad)


def test_joint_names():
    names = wire.strain_names([1, 2])
    assert names == ["1/vx", "1/vy", "1/vz", "1/ux", "1/uy", "1/uz",
                     "2/vx", "2/vy", "2/vz", "2/ux", "2/uy", "2/uz"]
    assert wire.actuation_names([7])[::5] == ["7/fx", "7/mz"]
    parsed = wire.parse_names(wire.actuation_names([3, 4]), wire.ACTUATION_COMPONENTS)
    assert parsed[0] == (3, "fx") and parsed[-1] == (4, "mz")
    with pytest.raises(WireError):
        wire.strain_names([1, 1])


@pytest.mark.parametrize(
    "names, message",
    [
        (["1/vx", "1/vy", "1/vz", "1/ux", "1/uy", "1/qq"], "unknown joint name"),
        (["1/vx", "1/vy", "1/vz", "1/ux", "1/uy", "1/uy"], "duplicate"),
        (["1/vx", "1/vy", "1/vz", "1/ux", "1/uy"], "lacks components"),
        (["x/vx"], "unknown joint name"),
        (["01/vx"], "unknown joint name"),
        (wire.actuation_names([1]), "unknown joint name"),  # command names where strains belong
    ],
)
def test_parse_names_rejects(names, message):
    with pytest.raises(WireError, match=message):
        wire.parse_names(names)


def test_parse_names_expected_nodes():
    wire.parse_names(wire.strain_names([5, 6]), expected_nodes=[6, 5])
    with pytest.raises(WireError, match="expected"):
        wire.parse_names(wire.strain_names([5, 6]), expected_nodes=[5, 6, 7])


def test_qos():
    ref = ros_wire.qos_profile("reference")
    assert ref.durability == DurabilityPolicy.TRANSIENT_LOCAL and ref.depth == 1
    assert ref.reliability == ReliabilityPolicy.RELIABLE
    st = ros_wire.qos_profile("state")
    assert st.durability == DurabilityPolicy.VOLATILE and st.depth == wire.STATE_QOS.depth
    assert ros_wire.qos_profile("command", depth=100).depth == 100
    with pytest.raises(WireError):
        ros_wire.qos_profile("nonsense")


def test_time_exact():
    for t in (0.0, 0.1, 0.30000000000000004, 119.9, 1234.000000001, 1.7e9 + 0.25, -0.5):
        ns = wire.seconds_to_nanoseconds(t)
        msg = ros_wire.time_msg(t)
        assert 0 <= msg.nanosec < 1_000_000_000
        assert ros_wire.time_ns(msg) == ns
        back = ros_wire.time_seconds(msg)
        assert back == ns / 1e9
        assert wire.seconds_to_nanoseconds(back) == ns  # idempotent: no drift on re-packing
    # many steps of dt accumulate float error in t, not in the stamps
    t = 0.0
    for i in range(1, 5001):
        t += 0.1
        assert ros_wire.time_ns(ros_wire.time_msg(t)) == i * 100_000_000
    with pytest.raises(WireError):
        wire.seconds_to_nanoseconds(math.nan)


def test_state_round_trip_exact():
    rng = np.random.default_rng(1)
    strain = rng.normal(size=(10, 6))
    rate = rng.normal(size=(10, 6)) * 1e-300  # subnormal-adjacent values survive bit-exactly
    msg = ros_wire.pack_state(None, 12.3, NODES, strain, rate)
    assert list(msg.name) == wire.strain_names(NODES) and len(msg.effort) == 0
    # through CDR bytes, as on the wire
    msg2 = deserialize_message(serialize_message(msg), JointState)
    stamp, nodes, s2, r2 = ros_wire.unpack_state(msg2)
    assert stamp == 12.3 and nodes == NODES
    assert np.array_equal(s2, strain) and np.array_equal(r2, rate)
    assert ros_wire.stamp_ns(msg2) == 12_300_000_000
    # reuse of a message object
    again = ros_wire.pack_state(msg, 12.4, NODES, strain * 2, rate)
    assert again is msg and np.array_equal(ros_wire.unpack_state(msg)[2], strain * 2)


def test_state_in_other_order_is_reordered():
    strain = np.arange(12.0).reshape(2, 6)
    msg = JointState()
    perm = [5, 4, 3, 2, 1, 0, 11, 10, 9, 8, 7, 6]
    names = wire.strain_names([3, 4])
    msg.name = [names[i] for i in perm]
    msg.position = array.array("d", strain.reshape(-1)[perm])
    msg.velocity = array.array("d", -strain.reshape(-1)[perm])
    _, nodes, s, r = ros_wire.unpack_state(msg)
    assert nodes == (3, 4) and np.array_equal(s, strain) and np.array_equal(r, -strain)


def test_state_rejects():
    good = ros_wire.pack_state(None, 0.0, NODES, np.zeros((10, 6)), np.zeros((10, 6)))
    short = deserialize_message(serialize_message(good), JointState)
    short.position = array.array("d", [0.0] * 59)
    with pytest.raises(WireError, match="positions"):
        ros_wire.unpack_state(short)
    novel = deserialize_message(serialize_message(good), JointState)
    novel.velocity = array.array("d")
    with pytest.raises(WireError, match="velocities"):
        ros_wire.unpack_state(novel)
    nan = deserialize_message(serialize_message(good), JointState)
    nan.position[17] = math.nan
    with pytest.raises(WireError, match="NaN"):
        ros_wire.unpack_state(nan)
    dup = deserialize_message(serialize_message(good), JointState)
    dup.name = list(dup.name[:6]) * 10
    with pytest.raises(WireError, match="duplicate"):
        ros_wire.unpack_state(dup)
    with pytest.raises(WireError, match="shape"):
        ros_wire.pack_state(None, 0.0, NODES, np.zeros((9, 6)), np.zeros((10, 6)))
    with pytest.raises(WireError, match="NaN"):
        ros_wire.pack_state(None, 0.0, NODES, np.full((10, 6), np.inf), np.zeros((10, 6)))


def test_command_round_trip_and_rejects():
    act = np.random.default_rng(2).normal(size=(10, 6))
    msg = ros_wire.pack_command(7.05, NODES, act)
    assert list(msg.name) == wire.actuation_names(NODES) and len(msg.position) == 0
    wire_msg = deserialize_message(serialize_message(msg), JointState)
    stamp, a2 = ros_wire.unpack_command(wire_msg, NODES)
    assert stamp == 7.05 and np.array_equal(a2, act)
    # expected nodes in another order: rows follow expected_nodes
    rev = tuple(reversed(NODES))
    assert np.array_equal(ros_wire.unpack_command(wire_msg, rev)[1], act[::-1])
    with pytest.raises(WireError, match="expected"):
        ros_wire.unpack_command(wire_msg, tuple(range(21, 31)))  # another segment's command
    with pytest.raises(WireError, match="unknown joint name"):  # a state sent on a command topic
        ros_wire.unpack_command(ros_wire.pack_state(None, 0.0, NODES, act, act), NODES)
    wrong = deserialize_message(serialize_message(msg), JointState)
    wrong.effort = array.array("d", [0.0] * 61)
    with pytest.raises(WireError, match="efforts"):
        ros_wire.unpack_command(wrong, NODES)
    inf = deserialize_message(serialize_message(msg), JointState)
    inf.effort[0] = -math.inf
    with pytest.raises(WireError, match="NaN or Inf"):
        ros_wire.unpack_command(inf, NODES)


def test_reference_round_trip():
    rng = np.random.default_rng(3)
    T = 50
    times = 3.0 + 0.1 * np.arange(T)
    strain, rate, accel = (rng.normal(size=(T, 10, 6)) for _ in range(3))
    msg = ros_wire.pack_reference(times, NODES, strain, rate, accel)
    assert ros_wire.time_ns(msg.header.stamp) == 3_000_000_000
    assert ros_wire.duration_ns(msg.points[7].time_from_start) == 700_000_000
    msg2 = deserialize_message(serialize_message(msg), JointTrajectory)
    t2, nodes, s2, r2, a2 = ros_wire.unpack_reference(msg2)
    assert nodes == NODES
    assert np.array_equal(t2, np.array([wire.seconds_to_nanoseconds(t) for t in times]) / 1e9)
    assert np.allclose(t2, times, rtol=0, atol=1e-9)
    assert np.array_equal(s2, strain) and np.array_equal(r2, rate) and np.array_equal(a2, accel)
    # positions only
    t3, _, s3, r3, a3 = ros_wire.unpack_reference(ros_wire.pack_reference(times, NODES, strain))
    assert r3 is None and a3 is None and np.array_equal(s3, strain)


def test_reference_rejects():
    times = np.array([0.0, 0.1, 0.1])
    with pytest.raises(WireError, match="increasing"):
        ros_wire.pack_reference(times, NODES, np.zeros((3, 10, 6)))
    with pytest.raises(WireError, match="shape"):
        ros_wire.pack_reference(np.arange(3.0), NODES, np.zeros((3, 9, 6)))
    msg = ros_wire.pack_reference(np.arange(3.0), NODES, np.zeros((3, 10, 6)), np.zeros((3, 10, 6)))
    msg.points[1].velocities = array.array("d")
    with pytest.raises(WireError, match="velocities"):
        ros_wire.unpack_reference(msg)
    msg = ros_wire.pack_reference(np.arange(3.0), NODES, np.zeros((3, 10, 6)))
    msg.points[2].positions[0] = math.nan
    with pytest.raises(WireError, match="NaN"):
        ros_wire.unpack_reference(msg)
    with pytest.raises(WireError, match="no points"):
        ros_wire.unpack_reference(JointTrajectory())
