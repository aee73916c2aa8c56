"""CPU priority of a real-time run's processes (Linux).

A real-time run is paced by the wall clock, so a node that waits for a core misses deadlines.
The launcher starts every node in a session of its own, and with autogroup scheduling
(``/proc/sys/kernel/sched_autogroup_enabled``) the kernel shares the cores between sessions
first: each node then weighs as much as a CPU-bound neighbour's whole session, and a plain
``nice`` on a node acts only inside its own session. So a node of the control loop is raised in
both places: its own nice value (inherited by the threads it starts after this) and its
session's autogroup nice. Both need CAP_SYS_NICE for a negative value; without it the run goes on
at the normal priority and the caller says so once.
"""
from __future__ import annotations

import os

#: nice value of the control loop's processes in a real-time run (-20 highest, 0 normal)
REALTIME_NICE = -10


def raise_priority(pid: int, nice: int = REALTIME_NICE) -> str | None:
    """Give process ``pid`` (a session leader) and its session's autogroup the nice value
    ``nice``. Returns None on success, else why it could not (one line)."""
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
