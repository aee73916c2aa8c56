"""CPU priority of a real-time run's processes (Linux).

A real-time run is paced by the wall clock, so a node that waits for a core misses deadlines.
Two policies, as robot control loops use them:

- ``rr`` (the default): SCHED_RR at a low real-time priority (:data:`REALTIME_RR_PRIORITY`):
  the run's processes take a core before any ordinary process, whatever its nice value. The
  kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default)
  still leaves ordinary processes a share, so a node that spins cannot lock the machine up.
- ``nice``: the nice value :data:`REALTIME_NICE` on the process and on its session's autogroup.
  The launcher starts every node in a session of its own, and with autogroup scheduling
  (``/proc/sys/kernel/sched_autogroup_enabled``) the kernel shares the cores between sessions
  first: a node then weighs as much as a CPU-bound neighbour's whole session, and a plain
  ``nice`` acts only inside its own session; so both are raised. A weight, not a precedence:
  beside CPU-bound processes a node still waits for its turn now and then.

The policy is set on the process's main thread right after it starts, before it starts any
other (DDS's threads inherit it). Both need CAP_SYS_NICE (``rr`` also an RLIMIT_RTPRIO, or a
cgroup with real-time time); without it ``rr`` falls back to ``nice`` and that to the normal
priority, and the caller says so once.
"""
from __future__ import annotations

import os

POLICIES = ("rr", "nice", "none")
#: nice value of the control loop's processes under ``nice`` (-20 highest, 0 normal)
REALTIME_NICE = -10
#: SCHED_RR priority under ``rr`` (1 lowest, 99 highest): above every ordinary process, below
#: the kernel's own real-time threads
REALTIME_RR_PRIORITY = 10


def _nice(pid: int, nice: int) -> str | None:
    try:
        os.setpriority(os.PRIO_PROCESS, int(pid), int(nice))
    except OSError as exc:
        return f"cannot raise pid {pid} to nice {nice}: {exc.strerror or exc}"
    autogroup = f"/proc/{int(pid)}/autogroup"
    if os.path.exists(autogroup):
        try:
            with open(autogroup, "w") as fh:
                fh.write(str(int(nice)))
        except OSError as exc:
            return f"cannot raise the session of pid {pid} to nice {nice}: {exc.strerror or exc}"
    return None


def raise_priority(pid: int, policy: str = "rr", nice: int = REALTIME_NICE,
                   rr_priority: int = REALTIME_RR_PRIORITY) -> tuple[str, str | None]:
    """Raise process ``pid`` (a session leader) by ``policy`` (one of POLICIES). Returns the
    policy it got ("rr", "nice" or "none") and, when that is less than asked, why (one line)."""
    if policy not in POLICIES:
        raise ValueError(f"unknown real-time priority policy {policy!r}: one of {POLICIES}")
    if policy == "none":
        return "none", None
    # the nice value too under rr: the threads' share among themselves, and the fallback
    refused_nice = _nice(pid, nice)
    if policy == "rr":
        try:
            os.sched_setscheduler(int(pid), os.SCHED_RR, os.sched_param(int(rr_priority)))
            return "rr", None
        except OSError as exc:
            why = f"cannot give pid {pid} SCHED_RR priority {rr_priority}: {exc.strerror or exc}"
            return ("none", f"{why}; {refused_nice}") if refused_nice else ("nice", why)
    return ("none", refused_nice) if refused_nice else ("nice", None)


def describe(policy: str) -> str:
    """The policy in words, for the launcher's line."""
    return {"rr": f"SCHED_RR priority {REALTIME_RR_PRIORITY}", "nice": f"nice {REALTIME_NICE}",
            "none": "the normal CPU priority"}[policy]
