"""How a twin process starts, spins and ends: as the real nodes do (arm_interface.ros_lifecycle:
crash stacks, die with the launcher, a clean stop on SIGINT/SIGTERM, teardown with
``close_node``; arm_interface.ros_params: configuration errors in one line;
arm_interface.ros_executor: the node's executor from ``make_executor``), and what it tells its
runner: one line ``floor-result {json}`` on stdout when it ends (soft_arm.floor.run reads it);
on SIGUSR1 every thread's stack, on stderr (faulthandler), for a process that does not end; a
teardown that hangs is cut short after TEARDOWN_S (the stacks printed, the exit status kept).
"""
from __future__ import annotations

import faulthandler
import json
import signal
import sys
from typing import Callable

RESULT_PREFIX = "floor-result "
#: s the teardown may take before the process ends itself with its exit status (a teardown can
#: hang in the RMW; the result line is already out, so nothing is lost by ending it)
TEARDOWN_S = 5.0


def say_result(result: dict) -> None:
    """The process's result line (its counts), on stdout."""
    print(RESULT_PREFIX + json.dumps(result, sort_keys=True), flush=True)


def parse_result(text: str) -> dict | None:
    """The last result line in a process's output, or None."""
    for line in reversed(text.splitlines()):
        if line.startswith(RESULT_PREFIX):
            return json.loads(line[len(RESULT_PREFIX):])
    return None


def run_node(prog: str, build: Callable, spin: Callable) -> int:
    """``build()`` the node (a configuration error: one line, exit 2), give it its executor,
    ``spin(executor, node, stop)`` -> exit status; then tear down. Any other failure: exit 1."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from arm_interface.ros_executor import make_executor
    from arm_interface.ros_lifecycle import (
        StopSignal,
        close_node,
        die_with_parent,
        enable_crash_stacks,
    )
    from arm_interface.ros_params import exit_on_config_error
    from arm_interface.ros_time import harden_time_source

    enable_crash_stacks()
    die_with_parent()
    harden_time_source()  # before any node: a /clock must not end this one
    try:  # SIGUSR1 prints every thread's stack to the log (the runner asks before it escalates)
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    except (OSError, ValueError, AttributeError, RuntimeError):
        pass
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignal()
    node = executor = None
    code = 0
    try:
        node = exit_on_config_error(prog, build)
        executor = exit_on_config_error(prog, lambda: make_executor(node))
        code = int(spin(executor, node, stop))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - one line, a non-zero exit
        print(f"{prog}: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        code = 1
    finally:
        close_node(node, stop, executor, code, hard_exit_s=TEARDOWN_S)
    return code

