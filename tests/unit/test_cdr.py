"""arm_interface.cdr against rclpy's own serializer: the bytes a node builds with numpy are the
standard messages, byte for byte, and reading them back gives the values that were sent."""
import array

import numpy as np
import pytest

from arm_interface import cdr
from arm_interface.ros_wire import channel_names

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from geometry_msgs.msg import Pose, PoseArray  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from arm_interface.bag_writer import serialize_exact  # noqa: E402

COMPONENTS = ("vx", "vy", "vz", "ux", "uy", "uz")


def _same_but_padding(ours: bytes, theirs: bytes, padding) -> bool:
    """Equal bytes, but for the padding offsets (rclpy leaves them uninitialized)."""
    a, b = bytearray(ours), bytearray(theirs)
    if len(a) != len(b):
        return False
    assert all(a[i] == 0 for i in padding)  # ours are zeros
    for i in padding:
        b[i] = 0
    return a == b


def _joint_state(names, position, velocity, effort, sec=12, nanosec=345_678_901, frame_id=""):
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = array.array("d", position)
    msg.velocity = array.array("d", velocity)
    msg.effort = array.array("d", effort)
    return msg


CASES = {
    # a state of N = 80's first segment (10 nodes), with rates
    "state": ([f"{j}/{c}" for j in range(10) for c in COMPONENTS], 60, 60, 0, ""),
    # an authenticated command (frame_id = an HMAC tag)
    "command": ([f"{j}/f{c[1]}" for j in range(70, 81) for c in COMPONENTS], 0, 0, 66,
                "hmac-sha256:" + "ab" * 32),
    # sparse sensing without rates; odd-length names shift every alignment
    "sparse": (channel_names([(0, 4), (5, 9)]) + ["x"], 13, 0, 0, "odd"),
    "empty": ([], 0, 0, 0, ""),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_joint_state_encoder_matches_rclpy_byte_for_byte(case):
    names, n_pos, n_vel, n_eff, frame_id = CASES[case]
    rng = np.random.default_rng(7)
    pos, vel, eff = rng.normal(size=n_pos), rng.normal(size=n_vel), rng.normal(size=n_eff)
    enc = cdr.JointStateEncoder(names, n_pos, n_vel, n_eff, frame_id_length=len(frame_id))
    data = enc.encode(12, 345_678_901, pos, vel, eff, frame_id=frame_id)
    assert _same_but_padding(data, serialize_exact(
        _joint_state(names, pos, vel, eff, frame_id=frame_id)), enc.padding)
    back = rclpy_serialization.deserialize_message(data, JointState)
    assert list(back.name) == names and np.array_equal(back.position, pos)
    # the encoder is reused: a second message overwrites every value
    data2 = enc.encode(13, 1, pos + 1.0, vel - 1.0, eff * 2.0, frame_id=frame_id)
    assert _same_but_padding(data2, serialize_exact(_joint_state(
        names, pos + 1.0, vel - 1.0, eff * 2.0, sec=13, nanosec=1, frame_id=frame_id)),
        enc.padding)


@pytest.mark.parametrize("case", sorted(CASES))
def test_decode_reads_rclpy_bytes(case):
    names, n_pos, n_vel, n_eff, frame_id = CASES[case]
    rng = np.random.default_rng(8)
    pos, vel, eff = rng.normal(size=n_pos), rng.normal(size=n_vel), rng.normal(size=n_eff)
    data = rclpy_serialization.serialize_message(
        _joint_state(names, pos, vel, eff, sec=-3, nanosec=999_999_999, frame_id=frame_id))
    view = cdr.decode_joint_state(data)
    assert (view.sec, view.nanosec, view.frame_id) == (-3, 999_999_999, frame_id)
    assert view.stamp_ns == -3 * 10**9 + 999_999_999
    assert view.names() == names
    matcher = cdr.NamesMatcher(names)
    assert matcher.matches(view.names_raw)  # whatever rclpy left in the padding
    if names:
        assert not cdr.NamesMatcher(names[:-1] + [names[-1] + "x"]).matches(view.names_raw)
        assert not cdr.NamesMatcher(names[::-1]).matches(view.names_raw) or names == names[::-1]
    assert np.array_equal(view.position, pos) and np.array_equal(view.velocity, vel)
    assert np.array_equal(view.effort, eff)
    # the hot path: the expected names recognized in one compare, the same fields
    fast = cdr.decode_joint_state(data, matcher)
    assert fast.names_matched and fast.names() == names and fast.frame_id == frame_id
    assert np.array_equal(fast.position, pos) and np.array_equal(fast.effort, eff)
    if names:
        other = cdr.decode_joint_state(data, cdr.NamesMatcher(names[:-1] + ["zz"]))
        assert not other.names_matched and other.names() == names
        assert np.array_equal(other.velocity, vel)


@pytest.mark.parametrize("case", sorted(CASES))
def test_fixed_layout_reader_reads_its_layout_exactly_and_nothing_else(case):
    """The hot path's parse-free reader: its own layout's bytes read as decode_joint_state
    reads them; rclpy's bytes of the same layout too, or None when rclpy left garbage in the
    padding (never a wrong view); any other names, lengths or frame_id length: None."""
    names, n_pos, n_vel, n_eff, frame_id = CASES[case]
    rng = np.random.default_rng(9)
    pos, vel, eff = rng.normal(size=n_pos), rng.normal(size=n_vel), rng.normal(size=n_eff)
    enc = cdr.JointStateEncoder(names, n_pos, n_vel, n_eff, frame_id_length=len(frame_id))
    reader = cdr.FixedLayoutReader(enc)

    def same(view, data):
        ref = cdr.decode_joint_state(data)
        return (view.names_matched and (view.sec, view.nanosec, view.frame_id)
                == (ref.sec, ref.nanosec, ref.frame_id)
                and view.names_raw == enc.names_matcher.block
                and all(np.array_equal(getattr(view, a), getattr(ref, a))
                        for a in ("position", "velocity", "effort")))

    data = enc.encode(-3, 999_999_999, pos, vel, eff, frame_id=frame_id)
    assert same(reader.read(data), data)
    theirs = rclpy_serialization.serialize_message(
        _joint_state(names, pos, vel, eff, sec=7, nanosec=8, frame_id=frame_id))
    view = reader.read(theirs)
    assert view is None or same(view, theirs)
    longer = enc.encode(1, 2, pos, vel, eff, frame_id=frame_id) + b"\x00" * 8
    assert reader.read(longer) is None
    others = [_joint_state(names + ["extra"], pos, vel, eff, frame_id=frame_id),
              _joint_state(names, list(pos) + [1.0], vel, eff, frame_id=frame_id),
              _joint_state(names, pos, vel, eff, frame_id=frame_id + "x")]
    if names:
        others.append(_joint_state(names[:-1] + [names[-1][:-1] + "#"], pos, vel, eff,
                                   frame_id=frame_id))
    for msg in others:
        assert reader.read(serialize_exact(msg)) is None


def test_decode_refuses_malformed_bytes_with_a_reason():
    data = cdr.JointStateEncoder(CASES["state"][0], 60, 60, 0).encode(1, 2, np.zeros(60),
                                                                        np.zeros(60))
    for bad in (data[:40], data[:-100], b"\x00\x00\x00\x00" + data[4:], b""):
        with pytest.raises(cdr.CdrError):
            cdr.decode_joint_state(bad)


def test_encoder_refuses_wrong_sizes():
    enc = cdr.JointStateEncoder(["a"], 1, 0, 0, frame_id_length=3)
    with pytest.raises(cdr.CdrError, match="frame_id"):
        enc.encode(0, 0, [1.0], frame_id="toolong")
    with pytest.raises(cdr.CdrError, match="2 values"):
        enc.encode(0, 0, [1.0, 2.0], frame_id="abc")


def test_pose_array_encoder_matches_rclpy_byte_for_byte():
    rng = np.random.default_rng(9)
    n = 81
    positions = rng.normal(size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    enc = cdr.PoseArrayEncoder(n, "arm_base")
    data = enc.encode(5, 6, positions, q)
    msg = PoseArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 5, 6
    msg.header.frame_id = "arm_base"
    for (x, y, z), (w, qx, qy, qz) in zip(positions.tolist(), q.tolist()):
        p = Pose()
        p.position.x, p.position.y, p.position.z = x, y, z
        p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z = w, qx, qy, qz
        msg.poses.append(p)
    assert _same_but_padding(data, serialize_exact(msg), enc.padding)
    back = rclpy_serialization.deserialize_message(data, PoseArray)
    assert back.poses[3].orientation.w == q[3, 0] and back.poses[3].position.z == positions[3, 2]


# ---- arm_interface.wire_bytes: the contract's states and commands as bytes -------------------

def test_state_bytes_are_the_contract_message_with_its_tag():
    from arm_interface import command_auth, wire_bytes
    from arm_interface.ros_wire import pack_state

    nodes = tuple(range(10, 20))
    rng = np.random.default_rng(10)
    strain, rate = rng.normal(size=(10, 6)), rng.normal(size=(10, 6))
    key = command_auth.segment_key(command_auth.new_run_key(), 2)
    t_ns = 12_300_000_000
    data = wire_bytes.SegmentStateWriter(nodes, tagged=True).encode(t_ns, strain, rate, key)
    ref = pack_state(None, t_ns / 1e9, nodes, strain, rate)
    back = rclpy_serialization.deserialize_message(data, JointState)
    assert list(back.name) == list(ref.name)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (12, 300_000_000)
    assert np.array_equal(back.position, ref.position)
    assert np.array_equal(back.velocity, ref.velocity)
    # the tag is the one ros_wire's path computes and verifies
    assert command_auth.verify(key, t_ns, back.name, bytes(back.position) + bytes(back.velocity),
                               back.header.frame_id)


def test_reader_takes_its_own_layout_and_leaves_the_rest_to_the_general_path():
    from arm_interface import command_auth, wire_bytes
    from arm_interface.ros_wire import pack_command, pack_measurement

    nodes = tuple(range(70, 81))
    reader = wire_bytes.SegmentReader(nodes, "command")
    rng = np.random.default_rng(11)
    actuation = rng.normal(size=(11, 6))
    key = command_auth.segment_key(command_auth.new_run_key(), 8)
    msg = pack_command(4.5, nodes, actuation)
    msg.header.frame_id = command_auth.tag(key, 4_500_000_000, msg.name, bytes(msg.effort))
    # rclpy's bytes (uninitialized padding) of the expected layout: read from the views
    view, values = reader.read(rclpy_serialization.serialize_message(msg))
    assert view.stamp_ns == 4_500_000_000 and np.array_equal(values, actuation)
    assert reader.tagged_by(key, view)
    assert not reader.tagged_by(command_auth.segment_key(command_auth.new_run_key(), 8), view)
    # bytes of the writer read back the same
    data = wire_bytes.SegmentCommandWriter(nodes, tagged=True).encode(4_500_000_000, actuation,
                                                                      key)
    view2, values2 = reader.read(data)
    assert np.array_equal(values2, actuation) and view2.frame_id == msg.header.frame_id
    # another segment's names, a state on the command topic, a sparse state: the general path
    assert reader.read(rclpy_serialization.serialize_message(
        pack_command(4.5, tuple(range(60, 71)), actuation))) is None
    state_reader = wire_bytes.SegmentReader(nodes, "state")
    assert state_reader.read(rclpy_serialization.serialize_message(msg)) is None
    sparse = pack_measurement(None, 4.5, [(70, 75), (76, 80)], rng.normal(size=(2, 6)), None)
    assert state_reader.read(rclpy_serialization.serialize_message(sparse)) is None


def test_tag_check_takes_only_the_segments_own_tags_whatever_the_layout():
    from arm_interface import command_auth, wire_bytes
    from arm_interface.ros_wire import pack_measurement

    run_key = command_auth.new_run_key()
    keys = {k: command_auth.segment_key(run_key, k) for k in (1, 2)}
    check = wire_bytes.TagCheck(keys)
    writer = wire_bytes.SegmentStateWriter(tuple(range(10)), tagged=True)
    for i in range(3):  # the same layout again and again (recognized in one compare)
        data = writer.encode(i * 100_000_000, np.full((10, 6), float(i)), np.ones((10, 6)),
                             keys[1])
        assert check.authentic(1, "state", data)
        assert not check.authentic(2, "state", data)  # segment 2's key: not this tag
    # the layout changes (sparse, no rates, rclpy's bytes): parsed, and checked the same way
    msg = pack_measurement(None, 0.3, [(0, 4), (5, 9)], np.ones((2, 6)), None)
    msg.header.frame_id = command_auth.tag(keys[1], 300_000_000, msg.name,
                                           bytes(msg.position) + bytes(msg.velocity))
    assert check.authentic(1, "state", rclpy_serialization.serialize_message(msg))
    msg.position[0] = 2.0  # one value changed after tagging
    assert not check.authentic(1, "state", rclpy_serialization.serialize_message(msg))
    assert not check.authentic(1, "state", b"\x00\x01\x00\x00garbage")
    assert not check.authentic(3, "state", data)  # no key for segment 3
