"""A node process's life: crash stacks, the clean stop on SIGINT/SIGTERM, dying with its
launcher, the heap frozen before the run, and a bounded teardown.

A node's main() starts with ``start_node_process`` (its --help, the crash stacks, dying with
the launcher, the checked time source, rclpy without its signal handlers), installs a
StopSignal, calls ``freeze_heap()`` once its long-lived state is built and ends with
``close_node``. Before main() runs, the signals are handled by arm_interface.early_stop.
Importing this module has no side effects; nothing here imports rclpy at module level.
"""
from __future__ import annotations

import faulthandler
import sys
from typing import Sequence


def start_node_process(executable: str, argv: Sequence[str] | None, *, package: str,
                       summary: str, example: str = "",
                       ros_signal_handlers: bool = False) -> list[str]:
    """The start every node executable shares; returns the arguments (sys.argv by default).

    With -h/--help: prints the help (arm_interface.node_help) and exits 0, before anything
    else. Otherwise, in this order: crash stacks, the parent-death watch, the checked /clock
    callback (a stray /clock must not end the node), then rclpy, with its own SIGINT/SIGTERM
    handlers off (a StopSignal takes them) unless ``ros_signal_handlers``."""
    from arm_interface.node_help import help_requested, help_text

    args = list(sys.argv if argv is None else argv)
    if help_requested(args):
        print(help_text(package, executable, summary, example), flush=True)
        raise SystemExit(0)
    enable_crash_stacks()
    die_with_parent()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from arm_interface.ros_time import harden_time_source

    harden_time_source()  # before any node: a /clock must not end this one
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.ALL
               if ros_signal_handlers else SignalHandlerOptions.NO)
    return args


def enable_crash_stacks() -> None:
    """Make a native crash in this process (rclpy's EventsExecutor has known ones,
    ros2/rclpy#1644) print every thread's Python stack to stderr, the node's log, instead of
    vanishing with signal 11. Call first thing in a node's main(); a no-op where stderr is no
    file (captured by a test runner)."""
    try:
        faulthandler.enable()
    except (OSError, ValueError, AttributeError):
        pass


class StopSignal:
    """SIGINT/SIGTERM as a clean stop. Install before spinning (with rclpy's own handlers off:
    ``rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO)``): the first signal sets
    ``requested`` (the node finishes its work and exits 0); ``hard_exit_s`` after the first,
    a timer ends the process with ``os._exit`` whatever it is doing (a node must never outlive
    its launcher's stop). Later signals are ignored: the parent-death signal (die_with_parent)
    can arrive twice. ``done()`` is spin_until's ``future``-like check."""

    def __init__(self, hard_exit_s: float = 5.0, code: int = 0):
        import signal

        self.requested = False
        self.signal_name = ""
        self.hard_exit_s = hard_exit_s
        self.code = code
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    @staticmethod
    def block() -> None:
        """Ignore SIGINT/SIGTERM from here on (call when the node starts to exit, and again after
        rclpy's shutdown): rclpy's shutdown puts Python's default handlers back, and a
        launcher's SIGINT arriving during the teardown would then kill a node that is already
        ending cleanly (exit -2 instead of its own status).
        (Blocking with pthread_sigmask is not enough: it holds the main thread only, and DDS's
        threads take the signal.)"""
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)

    def _on_signal(self, signum, _frame) -> None:
        import os
        import signal
        import threading

        if self.requested:
            return  # (a kernel parent-death signal can come twice; the timer bounds the stop)
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        timer = threading.Timer(self.hard_exit_s, os._exit, (self.code,))
        timer.daemon = True
        timer.start()


#: set by `soft-arm launch` to its PID: its children ask the kernel for SIGTERM when it dies
PARENT_PID_ENV = "SOFT_ARM_PARENT_PID"


def die_with_parent() -> None:
    """When started by `soft-arm launch` (PARENT_PID_ENV set): SIGTERM this process when the
    launcher dies, even by SIGKILL (Linux prctl PR_SET_PDEATHSIG); a clean stop follows
    (StopSignal). Without the variable, or off Linux, nothing happens."""
    import os
    import signal

    parent = os.environ.get(PARENT_PID_ENV, "")
    if not parent.isdigit():
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != int(parent):  # the launcher died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)
    _watch_parent(int(parent))


#: s a node may take to stop after its launcher died before it is ended outright
ORPHAN_EXIT_S = 10.0


def _watch_parent(parent: int) -> None:
    """A second line behind PR_SET_PDEATHSIG: a thread that polls the parent PID every 0.5 s.
    Once the launcher is gone it sends this process SIGTERM (the clean stop, should the death
    signal have gone missing) and, if the process is still here ORPHAN_EXIT_S later, prints its
    stacks and ends it (exit 1): a node must not outlive its launcher even when its stop never
    starts."""
    import os
    import signal
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(ORPHAN_EXIT_S)
        print(f"the launcher is gone and this process did not stop within {ORPHAN_EXIT_S:g} s: "
              f"exiting (stacks follow)", file=sys.stderr, flush=True)
        try:
            faulthandler.dump_traceback(all_threads=True)
        except (OSError, ValueError, AttributeError):
            pass
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def freeze_heap() -> None:
    """Move every object alive now out of the garbage collector's sight (``gc.freeze``): call
    once a node holds its long-lived state (arm, reference, templates), before the run, so the
    collector's passes on the per-step path do not traverse objects that live for the whole
    run; per-step garbage is still collected."""
    import gc

    gc.collect()
    gc.freeze()


def close_node(node, stop: "StopSignal | None" = None, executor=None, code: int = 0,
               hard_exit_s: float = 5.0) -> None:
    """The end of every node's main(): signals are ignored from here on (StopSignal.block), the
    executor lets go of the node before its entities are destroyed (destroying entities an
    EventsExecutor still holds can crash the process, ros2/rclpy#1644), then the node and the
    context go. ``node`` None (the constructor failed): only the context.

    A teardown that takes longer than ``hard_exit_s`` (a process can get stuck inside rclpy's
    teardown) writes every thread's stack to stderr and ends the process with ``code``: a node
    whose work is done never lingers."""
    import os
    import threading

    import rclpy

    def stuck() -> None:
        print(f"teardown stuck for {hard_exit_s:g} s: exiting with {code} (stacks follow)",
              file=sys.stderr, flush=True)
        try:
            faulthandler.dump_traceback(all_threads=True)
        except (OSError, ValueError, AttributeError):
            pass
        os._exit(code)

    watchdog = threading.Timer(hard_exit_s, stuck)
    watchdog.daemon = True
    watchdog.start()
    if stop is not None:
        stop.block()
    try:
        if node is not None:
            if executor is not None:
                try:
                    executor.remove_node(node)
                except Exception:  # noqa: BLE001 - an executor already shut down
                    pass
            node.destroy_node()
        rclpy.try_shutdown()
    except KeyboardInterrupt:  # a signal in the window before block() took over
        pass
    if stop is not None:
        stop.block()
    watchdog.cancel()
