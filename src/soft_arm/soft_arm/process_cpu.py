"""CPU time per lockstep step of each process of a distributed run (soft_arm.system_bench).

A benchmark run's processes (the simulator or a twin driver, the recorder, the reference node,
eight controllers) are children of the benchmarking process. ``ChildCpuSampler`` reads their
user + system CPU time (``/proc/<pid>/stat``, every thread of the process: its DDS threads
too) every ``period`` s while the run goes on; ``cpu_per_step`` turns two samples inside the
stepping interval into CPU ms per step, by role. Where the CPU goes decides what can make the
lockstep faster: a run that keeps both cores busy is bound by the sum, not by one node's
latency. Linux only (``/proc``); elsewhere the sampler records nothing and the figure is None.
Imports no ROS.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

#: module name (``python -m <module>``) -> role in the figures
ROLES = {
    "simulator_node": "driver",
    "driver_node": "driver",  # soft_arm.floor's twin driver
    "replay_node": "driver",
    "controller_node": "controller",
    "recorder_node": "recorder",
    "reference_node": "reference",
}
TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _role(cmdline: list[str]) -> str | None:
    for i, arg in enumerate(cmdline[:-1]):
        if arg == "-m":
            return ROLES.get(cmdline[i + 1].rsplit(".", 1)[-1])
    return None


def children_cpu_s(parent: int | None = None) -> dict[int, tuple[str, float]]:
    """{pid: (role, CPU s)} of the direct children of ``parent`` (default: this process) that
    are nodes of a run (ROLES); empty where /proc is not readable."""
    parent = os.getpid() if parent is None else parent
    out: dict[int, tuple[str, float]] = {}
    try:
        pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return out
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat", "rb") as fh:
                stat = fh.read().rsplit(b")", 1)[1].split()
            # fields after "(comm)": state, ppid, ..., utime (12), stime (13)
            if int(stat[1]) != parent:
                continue
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmdline = fh.read().decode(errors="replace").split("\0")
        except (OSError, IndexError, ValueError):
            continue
        role = _role(cmdline)
        if role is not None:
            out[pid] = (role, (int(stat[11]) + int(stat[12])) / TICKS_PER_S)
    return out


@dataclass
class CpuSample:
    wall: float  #: time.monotonic(), s
    cpu: dict[int, tuple[str, float]] = field(default_factory=dict)  #: pid -> (role, CPU s)


def cpu_per_step(samples: list[CpuSample], steps_per_s: float, stepping_s: float,
                 margin_s: float = 0.2, min_span_s: float = 0.3,
                 end: float | None = None) -> dict | None:
    """CPU ms per step by role from ``samples`` of a run that stepped at ``steps_per_s`` for
    ``stepping_s`` wall seconds up to ``end`` (time.monotonic(); None: up to the last sample
    holding the driver, which is late by the driver's exit, a second or more on a loaded
    machine: in a short run the whole interval can then fall after the stepping). The two
    samples used lie inside that interval, ``margin_s`` from its ends, at least
    ``min_span_s`` apart; None when there are no such two.

    Returns driver, recorder, reference (ms per step; absent when the run had none),
    controller_each (mean over the controllers) and controllers (their sum), total, and
    cores_busy = total x steps_per_s / 1000 (2 on a saturated 2-core machine), with the span
    used (s)."""
    with_driver = [s for s in samples if any(r == "driver" for r, _ in s.cpu.values())]
    if not with_driver or not steps_per_s > 0.0:
        return None
    end = with_driver[-1].wall if end is None else end
    lo, hi = end - stepping_s + margin_s, end - margin_s
    inside = [s for s in with_driver if lo <= s.wall <= hi]
    if len(inside) < 2 or inside[-1].wall - inside[0].wall < min_span_s:
        return None
    a, b = inside[0], inside[-1]
    steps = steps_per_s * (b.wall - a.wall)
    by_role: dict[str, list[float]] = {}
    for pid, (role, cpu) in b.cpu.items():
        if pid in a.cpu:
            by_role.setdefault(role, []).append(1e3 * (cpu - a.cpu[pid][1]) / steps)
    out: dict = {role: round(sum(v), 3) for role, v in by_role.items() if role != "controller"}
    if "controller" in by_role:
        c = by_role["controller"]
        out["controllers"] = round(sum(c), 3)
        out["controller_each"] = round(sum(c) / len(c), 3)
        out["controller_count"] = len(c)
    total = sum(sum(v) for v in by_role.values())
    out["total"] = round(total, 3)
    out["cores_busy"] = round(total * steps_per_s / 1e3, 3)
    out["span_s"] = round(b.wall - a.wall, 3)
    return out


class ChildCpuSampler:
    """Samples ``children_cpu_s()`` every ``period`` s in a thread, from start() to stop()."""

    def __init__(self, period: float = 0.2):
        self.period = float(period)
        self.samples: list[CpuSample] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            cpu = children_cpu_s()
            if cpu:
                self.samples.append(CpuSample(time.monotonic(), cpu))
            self._stop.wait(self.period)

    def __enter__(self) -> "ChildCpuSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def per_step(self, steps_per_s: float, stepping_s: float,
                 end: float | None = None) -> dict | None:
        return cpu_per_step(self.samples, steps_per_s, stepping_s, end=end)
