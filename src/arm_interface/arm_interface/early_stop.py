"""SIGINT/SIGTERM while a node process still starts: a quiet, clean stop.

A node's first seconds go to imports (rclpy, numpy, numba) and building its model. A launcher
that stops the run then (another node failed at start-up) would get Python's KeyboardInterrupt
with a traceback from deep inside an import. A node module calls ``stop_quietly_while_starting``
before its heavy imports; it acts only in the process the node is the entry of (``python -m
<module>`` or its console script), never in a process that merely imports the module (a test);
a package the node's module sits in calls it too when its own imports are heavy.
The node's main() replaces the handlers with arm_interface.ros_lifecycle.StopSignal once it runs.

Imports nothing beyond the standard library.
"""
from __future__ import annotations

import os
import signal
import sys
import threading

#: exit status of a stop during start-up: a requested stop, not a failure
EXIT_STOPPED = 0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def is_entry(module: str, executable: str) -> bool:
    """Whether this process runs ``module`` (``python -m``) or its console script
    ``executable`` (``ros2 run``)."""
    argv = list(getattr(sys, "orig_argv", sys.argv))  # as given: runpy rewrites sys.argv[0]
    if "-m" in argv and argv.index("-m") + 1 < len(argv) and argv[argv.index("-m") + 1] == module:
        return True
    return os.path.basename(sys.argv[0] if sys.argv else "") == executable


def stop_quietly_while_starting(module: str, executable: str) -> bool:
    """Until main() installs its own handlers, SIGINT/SIGTERM print one line and end the
    process with EXIT_STOPPED. Returns whether the handlers were installed."""
    if threading.current_thread() is not threading.main_thread() or not is_entry(
            module, executable):
        return False

    def on_signal(signum, _frame) -> None:
        os.write(2, f"{executable}: stopped by {signal.Signals(signum).name} during start-up\n"
                 .encode())
        os._exit(EXIT_STOPPED)

    for sig in STOP_SIGNALS:
        signal.signal(sig, on_signal)
    # a launcher may start the process with them blocked (block_stop_signals), so that one sent
    # during the interpreter's own start waits for these handlers instead of ending it with a
    # traceback; pending, it is taken now
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    return True


def block_stop_signals() -> None:
    """``preexec_fn`` of a node process the launcher starts: SIGINT and SIGTERM held pending
    (the mask survives exec) until the node's stop_quietly_while_starting takes them. Only for
    nodes that call it: any other program would never see them."""
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
