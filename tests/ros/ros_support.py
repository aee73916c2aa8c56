"""What the process tests share: the environment of a child process, the run's processes found
by their domain, and `soft-arm launch` as a followed subprocess.

A plain module beside the tests (not a conftest): the test files that are also run as scripts
(a rogue publisher, a hostile process) import it from their own folder.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

PYTHON = sys.executable
REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")
#: a launcher progress line: "[soft-arm launch] ... step <i>/<n>"
STEP_LINE = re.compile(r"\] step (\d+)/(\d+)")


def child_env(domain_id: int, **extra: str) -> dict[str, str]:
    """os.environ for a child on ``domain_id``: this host only, the sources importable (a bare
    checkout), unbuffered output; ``extra`` added last."""
    from arm_interface.dds_transport import transport_environment

    paths = [str(REPO / "src" / p) for p in PACKAGES]
    old = os.environ.get("PYTHONPATH", "")
    # the launcher's transport (loopback UDP): over shared memory a killed node stalls the rest
    env = transport_environment(dict(os.environ), "udp")
    return dict(env, ROS_DOMAIN_ID=str(domain_id),
                PYTHONPATH=os.pathsep.join(paths + ([old] if old else [])), PYTHONUNBUFFERED="1",
                **extra)


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def children_of(pid: int) -> dict[int, bytes]:
    """{pid: command line} of the direct children of ``pid``."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat[1]) == pid:
            out[int(entry)] = cmd
    return out


def run_processes(domain_id: int, module: str = "") -> list[int]:
    """PIDs of the node processes on ``domain_id`` (by their environment and command line)
    whose command line holds ``module``, the launcher itself excepted."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={domain_id}".encode() not in environ:
            continue
        if b".ros." in cmd and module.encode() in cmd and b"soft_arm.launcher" not in cmd:
            found.append(int(pid))
    return found


def stop_nodes(procs: dict[str, subprocess.Popen]) -> dict[str, int]:
    """Stop a hand-started run as the launcher does: the simulator first, the recorder last,
    each by SIGINT and, after 15 s, SIGKILL; {name: exit code}."""
    order = ["simulator"] + [n for n in procs if n not in ("simulator", "recorder")] + \
        ["recorder"]
    for name in order:
        p = procs.get(name)
        if p is None or p.poll() is not None:
            continue
        os.kill(p.pid, signal.SIGINT)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            p.wait(timeout=5)
    return {n: p.returncode for n, p in procs.items()}


class Launch:
    """`soft-arm launch <scenario>` as a subprocess whose output lines are followed: the newest
    progress step, the launcher's children (taken at each ``wait_step``), its whole output."""

    def __init__(self, domain_id: int, out: Path, *args: str, n_nodes: int,
                 scenario: str = "bending"):
        self.domain_id = domain_id
        self.out = out
        self.lines: list[str] = []
        self.step = -1
        self.pids: dict[int, bytes] = {}
        self.proc = subprocess.Popen(
            [PYTHON, "-m", "soft_arm.launcher", scenario, "--N", str(n_nodes), "--out", str(out),
             "--domain-id", str(domain_id), "--no-figures", *args],
            env=child_env(domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            m = STEP_LINE.search(line)
            if m:
                self.step = int(m.group(1))

    def wait_step(self, step: int, timeout: float = 180.0) -> None:
        """Until the launcher reports ``step`` (AssertionError with its output if it ends or
        ``timeout`` s pass first)."""
        end = time.monotonic() + timeout
        while self.step < step:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"no step {step} (at {self.step}): " + self.text()[-3000:])
            time.sleep(0.02)
        self.pids = children_of(self.proc.pid)

    def wait(self, timeout: float) -> int:
        """The launcher's exit code, its output all read (AssertionError after ``timeout`` s)."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError("launcher still running: " + self.text()[-3000:])
        self.thread.join(timeout=5.0)
        return code

    def text(self) -> str:
        return "".join(self.lines)

    def cleanup(self) -> None:
        """Ends what this test started, by PID: the launcher (SIGINT, then SIGKILL), then any
        child or node of its domain left."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        for pid in set(self.pids) | set(run_processes(self.domain_id)):
            if alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
