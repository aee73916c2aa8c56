"""Lockstep back-pressure over /clock and the commands (cosserat_sim.ros.record_coverage),
without ROS: the recorder's side (what it says it holds, and when at once) and the simulator's
(a sample waits for every command it took up to the acknowledged step, and for nothing else).
"""
from __future__ import annotations

import struct

from cosserat_sim.ros.record_coverage import Coverage, HeldStamps, stamp_ns

DT = 100_000_000  # ns
CLOCK, CMD = "/clock", {1: "/arm/segment_1/command", 2: "/arm/segment_2/command"}


def cdr(t_ns: int, little: bool = True) -> bytes:
    """The first bytes of a CDR JointState / Clock: encapsulation header, then the stamp."""
    sec, nanosec = divmod(t_ns, 1_000_000_000)
    header = b"\x00\x01\x00\x00" if little else b"\x00\x00\x00\x00"
    return header + struct.pack("<iI" if little else ">iI", sec, nanosec) + b"\x00" * 8


def test_stamp_of_either_byte_order_and_short_bytes():
    assert stamp_ns(cdr(12 * DT)) == 12 * DT == stamp_ns(cdr(12 * DT, little=False))
    assert stamp_ns(b"\x00\x01\x00\x00\x01") is None


def test_recorder_says_what_it_holds_and_at_once_only_when_late():
    held = HeldStamps(CLOCK, CMD)
    assert held.message_data(-1) == [-1, -1, -1, -1]  # READY: nothing held yet
    # in the usual order a step's commands come before its states are all acknowledged
    assert held.written(CMD[1], cdr(3 * DT), acknowledged_ns=2 * DT) is False
    assert held.written(CLOCK, cdr(3 * DT), acknowledged_ns=2 * DT) is False
    # the states of step 5 are in, command 2 of step 4 comes only now: say it at once
    assert held.written(CMD[2], cdr(4 * DT), acknowledged_ns=5 * DT) is True
    assert held.written(CMD[2], cdr(4 * DT), acknowledged_ns=5 * DT) is False  # not newer
    assert held.written("/arm/segment_1/state", cdr(9 * DT), acknowledged_ns=5 * DT) is False
    assert held.message_data(5 * DT) == [5 * DT, 3 * DT, 3 * DT, 4 * DT]
    # a command of the acknowledged step is due later; its /clock is due now (the last sample's
    # has no later acknowledgement to carry it)
    assert held.written(CMD[1], cdr(5 * DT), acknowledged_ns=5 * DT) is False
    assert held.written(CLOCK, cdr(5 * DT), acknowledged_ns=5 * DT) is True


def test_simulator_waits_for_every_command_it_took_and_the_clock():
    cov = Coverage(2)
    assert not cov.holds(0)  # no /clock held yet
    assert cov.update([-1, -1, -1, -1], newest_published_ns=0) is False and cov.heard
    for i in range(4):
        cov.took(i * DT, [1, 2])
    # the recorder has the states and /clock up to step 3, segment 1's commands up to step 3,
    # and segment 2's only up to step 1 (a sample it missed at first, still being repaired)
    assert cov.update([3 * DT, 3 * DT, 3 * DT, 1 * DT], newest_published_ns=4 * DT) is True
    assert cov.holds(1 * DT)
    assert not cov.holds(2 * DT) and not cov.holds(3 * DT)
    assert cov.update([3 * DT, 3 * DT, 3 * DT, 3 * DT], newest_published_ns=4 * DT) is True
    assert cov.holds(3 * DT) and not cov.holds(4 * DT)  # /clock of step 4 not held


def test_what_is_missing_is_said_by_segment():
    cov = Coverage(2)
    for i in range(3):
        cov.took(i * DT, [1, 2])
    cov.update([2 * DT, 2 * DT, 2 * DT, 0], newest_published_ns=3 * DT)
    assert cov.missing(0) == ""
    assert cov.missing(2 * DT) == ("segment 2's command held to 0.000000 s, one taken at "
                                   "0.100000 s")
    assert cov.missing(3 * DT).startswith("/clock held to 0.200000 s, segment 2's")


def test_a_segment_not_heard_is_not_waited_for():
    cov = Coverage(2)
    cov.took(0, [1, 2])
    cov.took(DT, [1])  # segment 2 failed at step 1: zero actuation, its command may never come
    cov.took(2 * DT, [])
    assert cov.update([2 * DT, 2 * DT, 2 * DT, 0], newest_published_ns=3 * DT) is True
    assert cov.holds(2 * DT)


def test_a_held_message_not_the_recorders_is_ignored():
    cov = Coverage(2)
    cov.took(0, [1])
    assert cov.update([0, 0, 0], newest_published_ns=0) is None  # wrong length
    assert cov.update([0, 5 * DT, 5 * DT, 5 * DT], newest_published_ns=DT) is None  # ahead
    assert cov.update([0, -7, 0, 0], newest_published_ns=DT) is None
    assert not cov.heard and not cov.holds(0)


def test_a_stranger_s_future_clock_is_never_reported_and_stalls_nothing():
    """/clock carries no tag: a stranger's from the future must neither be reported as held
    (the simulator would distrust every later report) nor hide the genuine ones."""
    held = HeldStamps(CLOCK, CMD)
    held.written(CLOCK, cdr(1 * DT), acknowledged_ns=0)
    held.written(CLOCK, cdr(10**6 * DT), acknowledged_ns=0)  # forged, far ahead
    assert held.message_data(1 * DT)[1] == 1 * DT
    assert held.written(CLOCK, cdr(2 * DT), acknowledged_ns=2 * DT) is True
    coverage = Coverage(2)
    assert coverage.update(held.message_data(2 * DT), newest_published_ns=2 * DT) is not None
    assert coverage.holds(2 * DT)
