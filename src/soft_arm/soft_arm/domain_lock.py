"""One run per ROS domain and namespace on this machine, claimed before any node starts.

Two runs on the same ``ROS_DOMAIN_ID`` and namespace would share every topic. The simulator
refuses to start next to another driver's states (cosserat_sim.ros.simulator_node), but by then
the second run's reference node and recorder are up: its latched ``<ns>/scenario`` and its
diagnostics reached the first run's bag, and the first run's report was scored against the
second run's scenario (measured: a bending run reported uz 166 % against a torsion reference,
200 samples instead of 4000, and the second simulator's refusal as its own error). So
``soft-arm launch`` holds an exclusive ``flock`` on a file per (domain, namespace) for the whole
run. It is free the moment the holder exits, however it exits (the kernel drops the lock with
the last descriptor, SIGKILL included), and costs no discovery wait. Every process is limited
to this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), so a per-machine lock covers what
can collide; runs started without the launcher still meet the simulator's own check.
"""
from __future__ import annotations

import fcntl
import os
import re
import tempfile
from pathlib import Path

LOCK_DIR_ENV = "SOFT_ARM_LOCK_DIR"  #: where the lock files live (default: <tmp>/soft-arm-locks)


class DomainBusy(RuntimeError):
    """Another run holds this domain and namespace."""


def lock_path(domain_id: int, namespace: str) -> Path:
    root = Path(os.environ.get(LOCK_DIR_ENV) or Path(tempfile.gettempdir()) / "soft-arm-locks")
    safe = re.sub(r"[^A-Za-z0-9_]+", "_", namespace.strip("/")) or "_root"
    return root / f"domain-{int(domain_id)}-{safe}.lock"


class DomainLock:
    """An exclusive claim on (domain_id, namespace) until :meth:`release` or process exit."""

    def __init__(self, domain_id: int, namespace: str) -> None:
        self._fd: int | None = None
        self.path = lock_path(domain_id, namespace)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise DomainBusy(
                f"another soft-arm run (pid {holder}) holds ROS_DOMAIN_ID={int(domain_id)}, "
                f"namespace {namespace}: two runs would steer each other; use another "
                f"--domain-id or --namespace") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the lock
            self._fd = None

    def __del__(self) -> None:
        self.release()

    def __enter__(self) -> "DomainLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()
