"""SIGINT or SIGTERM at any moment of a node's start-up (mid-import, building its model,
waiting for its peers) ends it with exit 0, within its bound, and at most one line: never a
traceback. The nodes run alone, with the launcher's own command lines."""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

from arm_interface.early_stop import block_stop_signals
from ros_support import child_env as _env

#: s after the start: the interpreter's own start, the imports, rclpy's start, building the
#: model, waiting for peers. The processes start with the stop signals blocked, as soft-arm
#: launch starts its nodes (arm_interface.early_stop.block_stop_signals)
DELAYS_S = (0.02, 0.25, 0.6, 1.5, 3.0)
NODES = ("simulator", "segment_controller_3", "reference", "recorder")
STOP_BOUND_S = 15.0  # the hard exit of the slowest (the recorder's 10 s) and a loaded machine


@pytest.fixture(scope="module")
def commands(tmp_path_factory):
    from soft_arm.launcher import LaunchSettings, node_commands

    tmp = tmp_path_factory.mktemp("clean_stop")
    settings = LaunchSettings(scenario="bending", n_nodes=40, duration=5.0)
    return tmp, dict(node_commands(settings, 8, tmp / "bag"))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("node", NODES)
def test_a_stop_during_start_up_is_clean(commands, node, signum, domain_ids):
    tmp, argv = commands
    env = _env(domain_ids())
    failures = []
    for i, delay in enumerate(DELAYS_S):
        if node == "recorder":  # each recorder makes its own bag
            argv_i = [a.replace(str(tmp / "bag"), str(tmp / f"bag_{signum}_{i}"))
                      for a in argv[node]]
        else:
            argv_i = argv[node]
        proc = subprocess.Popen(argv_i, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                preexec_fn=block_stop_signals)
        time.sleep(delay)
        sent = time.monotonic()
        proc.send_signal(signum)
        try:
            out, _ = proc.communicate(timeout=STOP_BOUND_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            failures.append(f"{delay} s: still running {STOP_BOUND_S} s after the signal")
            continue
        took = time.monotonic() - sent
        if proc.returncode != 0 or "Traceback" in out:
            failures.append(f"{delay} s: exit {proc.returncode} after {took:.2f} s:\n{out[-2500:]}")
    assert not failures, "\n".join(failures)
