"""The processes of one `soft-arm launch` run: started in sessions of their own (Ctrl-C reaches
the launcher only, which stops them in order), each one's stdout and stderr in its own log file,
and stopped by PID only, never by name (other runs of the same programs share the machine)."""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from arm_interface.early_stop import block_stop_signals

from .launch_settings import CONTROLLER_MODULE, RECORDER_MODULE, REFERENCE_MODULE, SIMULATOR_MODULE

#: a clean stop first, then ever harder, each given ``grace_s`` (SIGKILL: 5 s to be reaped)
CLEAN_STOP = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
#: a stalled driver cannot act on SIGINT; SIGTERM gives a merely slow one its own stop
STALLED_STOP = (signal.SIGTERM, signal.SIGKILL)
#: node modules that take a stop during their start-up themselves (arm_interface.early_stop):
#: started with SIGINT/SIGTERM blocked, so that one sent while the interpreter itself starts
#: waits for their handlers; any other program (an external driver) starts as it is
EARLY_STOP_MODULES = (SIMULATOR_MODULE, RECORDER_MODULE, CONTROLLER_MODULE, REFERENCE_MODULE)


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen
    log: Path
    reported: bool = False  #: its early exit was said already
    escalated: bool = False  #: it was sent more than SIGINT (its signal exit is the launcher's)
    killed_by_drill: bool = False  #: the fault drill's SIGKILL, not a failure


class Children:
    """Starts and stops the run's processes; ``say`` prints one launcher line."""

    def __init__(self, say: Callable[[str], None], realtime: bool, priority: str = "rr"):
        self.say = say
        self.realtime = realtime
        self.priority = priority  #: soft_arm.realtime_priority policy of a real-time run
        self.all: list[Child] = []
        self.priority_said = False  #: said once: what a real-time run's processes got

    def start(self, name: str, argv: list[str], env: dict[str, str], logs: Path) -> Child:
        log = logs / f"{name}.log"
        with open(log, "wb") as fh:
            fh.write(("$ " + shlex.join(argv) + "\n").encode())
        own = len(argv) > 2 and argv[1] == "-m" and argv[2] in EARLY_STOP_MODULES
        with open(log, "ab") as fh:
            proc = subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True,
                                    preexec_fn=block_stop_signals if own else None)
        child = Child(name, argv, proc, log)
        self.all.append(child)
        if self.realtime and (name in ("simulator", "recorder")
                              or name.startswith("segment_controller_")):
            from .realtime_priority import describe, raise_priority

            got, refused = raise_priority(proc.pid, self.priority)
            if not self.priority_said and (refused is not None or got != "none"):
                self.priority_said = True
                self.say(f"real time at {describe(got)}" + (
                    "" if refused is None else f" ({refused}): deadlines may be missed beside "
                    f"busy processes ({describe(self.priority)} needs CAP_SYS_NICE)"))
        return child

    def stop(self, children: Sequence[Child], grace_s: float = 5.0,
             signals: Sequence[signal.Signals] = CLEAN_STOP) -> None:
        """Each signal of ``signals`` in turn to those still alive, by PID, ``grace_s`` apart
        (5 s after SIGKILL)."""
        for sig in signals:
            alive = [c for c in children if c.proc.poll() is None]
            if not alive:
                return
            for c in alive:
                if sig != signal.SIGINT:
                    c.escalated = True
                try:
                    os.kill(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + (5.0 if sig == signal.SIGKILL else grace_s)
            for c in alive:
                try:
                    c.proc.wait(timeout=max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            if sig != signal.SIGINT:
                left = [c.name for c in alive if c.proc.poll() is None]
                self.say(f"sent {signal.Signals(sig).name} to {[c.name for c in alive]}"
                         + (f"; still alive: {left}" if left else ""))

    def kill_for_drill(self, name: str) -> Child | None:
        """Fault drill: SIGKILL the live process ``name``, by PID."""
        for c in self.all:
            if c.name == name and c.proc.poll() is None:
                os.kill(c.proc.pid, signal.SIGKILL)
                c.reported = c.killed_by_drill = True
                return c
        return None


def ends_within(proc: subprocess.Popen, timeout_s: float) -> bool:
    """Whether ``proc`` exits within ``timeout_s`` (s)."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return False
    return True


def exit_text(code: int | None) -> str:
    """``code`` of a process in words, with the signal that ended it if one did."""
    if code is not None and code < 0:
        try:
            return f"exited with code {code} (killed by {signal.Signals(-code).name})"
        except ValueError:
            return f"exited with code {code} (killed by signal {-code})"
    return f"exited with code {code}"


def tail(path: Path, n: int = 15) -> list[str]:
    try:
        return path.read_text(errors="replace").splitlines(keepends=True)[-n:]
    except OSError:
        return []
