"""A real-time run's processes are raised as soft_arm.realtime_priority says, on a real process
(a child in a session of its own, as the launcher starts the nodes): SCHED_RR with its
priority, the nice value on the process and its autogroup, and a refused policy falling back
with its reason."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from soft_arm.realtime_priority import REALTIME_NICE, REALTIME_RR_PRIORITY, raise_priority


@pytest.fixture
def child():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                            start_new_session=True)
    try:
        yield proc.pid
    finally:
        proc.kill()
        proc.wait()


def _autogroup_nice(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/autogroup") as fh:  # "/autogroup-123 nice -10"
            return int(fh.read().split()[-1])
    except OSError:
        return None


def _can_raise() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def test_rr_gives_the_process_sched_rr_and_the_nice_value(child):
    if not _can_raise():
        pytest.skip("no CAP_SYS_NICE here: SCHED_RR is refused")
    assert raise_priority(child, "rr") == ("rr", None)
    assert os.sched_getscheduler(child) == os.SCHED_RR
    assert os.sched_getparam(child).sched_priority == REALTIME_RR_PRIORITY
    assert os.getpriority(os.PRIO_PROCESS, child) == REALTIME_NICE
    if _autogroup_nice(child) is not None:
        assert _autogroup_nice(child) == REALTIME_NICE


def test_nice_leaves_the_policy_ordinary(child):
    if not _can_raise():
        pytest.skip("no CAP_SYS_NICE here: a negative nice is refused")
    assert raise_priority(child, "nice") == ("nice", None)
    assert os.sched_getscheduler(child) == os.SCHED_OTHER
    assert os.getpriority(os.PRIO_PROCESS, child) == REALTIME_NICE
    assert raise_priority(child, "none") == ("none", None)


def test_a_refused_rr_falls_back_to_nice_with_its_reason(child):
    if not _can_raise():
        pytest.skip("no CAP_SYS_NICE here")
    got, why = raise_priority(child, "rr", rr_priority=100)  # past the kernel's 99: refused
    assert got == "nice", why
    assert why.startswith(f"cannot give pid {child} SCHED_RR priority 100: "), why
    assert os.sched_getscheduler(child) == os.SCHED_OTHER
    assert os.getpriority(os.PRIO_PROCESS, child) == REALTIME_NICE


def test_an_unknown_policy_is_an_error(child):
    with pytest.raises(ValueError, match="unknown real-time priority policy 'fifo'"):
        raise_priority(child, "fifo")
