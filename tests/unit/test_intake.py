"""What a node does with a message before acting on it (arm_interface.intake, command_auth,
the byte readers), without ROS: verification never raises, readers fail only with CdrError on
any bytes, replays are told from fresh messages, and a guarded callback survives anything."""
from __future__ import annotations

import random

import numpy as np
import pytest

from arm_interface import cdr, command_auth, intake
from arm_interface.wire_bytes import (
    SegmentCommandWriter,
    SegmentReader,
    SegmentStateWriter,
    TagCheck,
)

RUN_KEY = "ab" * 32
KEY = command_auth.segment_key(RUN_KEY, 3)
NODES = (11, 12, 13, 14, 15)
#: what a stranger may put where a tag belongs: non-ASCII text of the tag's length (once a
#: TypeError out of hmac.compare_digest), unpaired surrogates, other types, near misses
HOSTILE_TAGS = ["\u00e9" * 76, "\udcff" * 76, "", None, 5, 1.5, b"hmac", ["x"], "x" * 10_000,
                command_auth.PREFIX + "\u0660" * 64, command_auth.PREFIX + "0" * 64]


def test_a_genuine_tag_verifies_and_hostile_text_never_raises():
    good = command_auth.tag(KEY, 7, ["11/vx"], b"\x00" * 8)
    assert command_auth.verify(KEY, 7, ["11/vx"], b"\x00" * 8, good)
    assert command_auth.verify_parts(KEY, 7, b"11/vx", (b"\x00" * 8,), good)
    for text in HOSTILE_TAGS + [good[:-1] + "\u00e9", good.upper()]:
        assert not command_auth.verify(KEY, 7, ["11/vx"], b"\x00" * 8, text), text
        assert not command_auth.verify_parts(KEY, 7, b"11/vx", (b"\x00" * 8,), text), text
    # fields a stranger controls besides the tag: names that are no text, stamps past int64
    assert not command_auth.verify(KEY, 7, ["\udcff"], b"", good)
    assert not command_auth.verify(KEY, 7, [5], b"", good)
    assert not command_auth.verify(KEY, 2**70, ["11/vx"], b"\x00" * 8, good)
    assert not command_auth.verify_parts(KEY, 7, b"11/vx", (object(),), good)


def test_documents_references_and_diagnostics_never_raise():
    topic = "/arm/scenario"
    signed = command_auth.sign_json(KEY, topic, {"scenario": "bending"})
    assert command_auth.verify_json(KEY, topic, signed)
    for text in ["[" * 100_000, "{", '{"auth": "\u00e9\u00e9"}', '{"auth": 5}', "[1, 2]",
                 signed.replace("bending", "torsion"), '{"a": NaN, "auth": "x"}']:
        assert not command_auth.verify_json(KEY, topic, text), text[:40]
    times = np.arange(3, dtype=np.int64) * 100_000_000
    strain = np.zeros((3, 1, 6))
    ref = command_auth.reference_tag(KEY, times, ["11/vx"], strain)
    assert command_auth.verify_reference(KEY, times, ["11/vx"], strain, None, None, ref)
    for text in HOSTILE_TAGS:
        assert not command_auth.verify_reference(KEY, times, ["11/vx"], strain, None, None, text)
    assert not command_auth.verify_reference(KEY, np.array([]), ["11/vx"], strain, None, None,
                                             ref)  # no sample time at all
    statuses = [(0, "soft_arm/x", "ok", "x", (("a", "1"),))]
    diag = command_auth.diagnostics_tag(KEY, 5, statuses)
    assert command_auth.verify_diagnostics(KEY, 5, statuses, diag)
    for text in HOSTILE_TAGS:
        assert not command_auth.verify_diagnostics(KEY, 5, statuses, text)
    assert not command_auth.verify_diagnostics(KEY, 5, [(0, "\udcff", "", "", ())], diag)


def _mutations(data: bytes, rng: random.Random, n: int):
    """``n`` mutants of ``data``: flipped bits, truncations, extensions, random bytes."""
    for i in range(n):
        choice = i % 4
        if choice == 0:
            out = bytearray(data)
            for _ in range(rng.randrange(1, 6)):
                j = rng.randrange(len(out))
                out[j] ^= 1 << rng.randrange(8)
            yield bytes(out)
        elif choice == 1:
            yield data[:rng.randrange(len(data))]
        elif choice == 2:
            yield data + rng.randbytes(rng.randrange(1, 64))
        else:
            yield b"\x00\x01\x00\x00" + rng.randbytes(rng.randrange(0, 200))


def test_readers_fail_only_with_cdr_error_and_never_accept_a_mutant():
    rng = random.Random(19)
    state = SegmentStateWriter(NODES, tagged=True).encode(
        500_000_000, np.full((5, 6), 0.25), np.zeros((5, 6)), KEY)
    command = SegmentCommandWriter(NODES, tagged=True).encode(
        500_000_000, np.full((5, 6), -1.5), KEY)
    checks = TagCheck({3: KEY})
    for kind, data in (("state", state), ("command", command)):
        reader = SegmentReader(NODES, kind)
        view, _ = reader.read(data)
        assert reader.tagged_by(KEY, view) and checks.authentic(3, kind, data)
        genuine = reader.read(data)[1]
        for bad in _mutations(data, rng, 3000):
            try:
                got = reader.read(bad)
            except cdr.CdrError:
                got = None
            # a mutant passes only where the tag does not reach (padding, trailing bytes):
            # then what a node would act on is the genuine message's
            if got is not None and reader.tagged_by(KEY, got[0]):
                assert np.array_equal(got[1], genuine) and got[0].stamp_ns == view.stamp_ns
            if checks.authentic(3, kind, bad):
                again = cdr.decode_joint_state(bad)
                values = again.position if kind == "state" else again.effort
                assert np.array_equal(values.reshape(5, 6), genuine)
                assert again.stamp_ns == view.stamp_ns
        assert checks.authentic(3, kind, data)  # the cache of layouts is not poisoned


def test_freshness_accepts_only_newer_stamps_per_key():
    fresh = intake.Freshness()
    assert fresh.is_fresh("state", 0) and fresh.newest("state") is None
    fresh.accept("state", 100)
    assert not fresh.is_fresh("state", 100) and not fresh.is_fresh("state", 99)
    assert fresh.is_fresh("state", 101) and fresh.is_fresh("command", 5)
    fresh.accept("state", 50)  # accepting an older stamp never moves the newest back
    assert fresh.newest("state") == 100


def test_guarded_callback_survives_and_counts_but_lets_interrupts_through():
    errors = []
    rejections = intake.Rejections()

    def on_error(exc):
        errors.append(type(exc).__name__)
        rejections.add(intake.MALFORMED)

    def callback(x):
        if x == "type":
            raise TypeError("comparing strings with non-ASCII characters is not supported")
        if x == "index":
            return [][1]
        if x == "interrupt":
            raise KeyboardInterrupt

    call = intake.guarded(callback, on_error)
    call("type")
    call("index")
    call("fine")
    assert errors == ["TypeError", "IndexError"]
    with pytest.raises(KeyboardInterrupt):
        call("interrupt")
    values = rejections.as_values((intake.REPLAYED,))
    assert values == {"rejected_replay": 0, "rejected_malformed": 2, "rejected_messages": 2}
    assert rejections.unpublished()
    rejections.published()
    assert not rejections.unpublished()


def test_sim_time_survives_any_clock_message():
    """rclpy's own /clock callback raised ValueError on negative seconds, out of the executor;
    the checked one drops that, a replay (older than the newest) and anything unreadable."""
    rclpy = pytest.importorskip("rclpy")
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.time_source import TimeSource
    from rosgraph_msgs.msg import Clock

    from arm_interface.ros_time import harden_time_source

    harden_time_source()
    harden_time_source()  # idempotent
    source = TimeSource()
    clock = rclpy.clock.ROSClock()
    source.attach_clock(clock)
    source.ros_time_is_active = True

    def clock_msg(sec, nanosec=0):
        msg = Clock()
        msg.clock = TimeMsg(sec=sec, nanosec=nanosec)
        return msg

    source.clock_callback(clock_msg(5, 500))
    assert clock.now().nanoseconds == 5_000_000_500
    source.clock_callback(clock_msg(-3))  # rclpy alone: ValueError
    source.clock_callback(clock_msg(4))  # a replay: sim time never moves back
    source.clock_callback(object())
    assert clock.now().nanoseconds == 5_000_000_500
    assert source.rejected_clocks == 3
    source.clock_callback(clock_msg(6))
    assert clock.now().nanoseconds == 6_000_000_000
