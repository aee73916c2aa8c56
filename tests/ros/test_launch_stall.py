"""`soft-arm launch` follows the run on the wire and ends it when the driver goes (issue 26,
parts 3-5), through real processes over DDS:

- a driver that prints nothing (the simulator with its stdout and stderr thrown away, started
  with ``--driver``) launches, is shown progressing, finishes, exit 0;
- the driver stopped (SIGSTOP) mid-run: the launcher stops it (SIGTERM, then SIGKILL) and the
  other nodes, the recorder closes the bag (read here with the independent `mcap` reader), the
  summary says the run is incomplete, exit 7, within 10 s of the stall (the figure is printed;
  the bound asserted is 15 s: half again for this loaded 2-core machine);
- the driver killed (SIGKILL) mid-run: the summary leads with that, the figures are marked
  partial, metrics.json says why the run is incomplete;
- a layout the controllers refuse (the driver given one node fewer per segment): the
  controllers' own line ("state covers nodes ...") is the reason shown, exit 4, no figure
  unmarked.
"""
from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ros_support import PYTHON, STEP_LINE, Launch, alive  # noqa: E402

N_NODES = 16  # 8 segments of 2 nodes, dt = 0.1 s
STALL_BOUND_S = 10.0  #: issue 26's bound, stall to the launcher's exit
LOADED_ALLOWANCE = 1.5  #: the bound asserted: half again, for a loaded 2-core machine


class _Launch(Launch):
    def __init__(self, domain_id: int, out: Path, *args: str):
        super().__init__(domain_id, out, *args, n_nodes=N_NODES)

    def driver_pid(self) -> int:
        (pid,) = [p for p, cmd in self.pids.items() if b"simulator_node" in cmd]
        return pid


def _summary_checks(text: str) -> list[str]:
    """The launcher's lines after its last progress line; the first must give the reason, and
    every figure must be marked partial."""
    lines = [ln.strip() for ln in text.splitlines() if ln.startswith("[soft-arm launch]")]
    last_step = max(i for i, ln in enumerate(lines) if STEP_LINE.search(ln))
    # the stop of a stalled driver and the driver's own last status come first, then the summary
    after = [ln for ln in lines[last_step + 1:] if not ln.startswith(tuple(
        f"[soft-arm launch] {head}" for head in ("sent SIG", "the driver stalled", "simulator: ")))]
    assert after and after[0].startswith("[soft-arm launch] run incomplete: "), "\n".join(after)
    for ln in lines:
        if "NRMSE" in ln:
            assert "partial figures (run incomplete" in ln, ln
    return after


def test_driver_that_prints_nothing_launches_progresses_and_finishes(tmp_path, ros_domain_id):
    quiet = tmp_path / "quiet_driver.sh"
    quiet.write_text(f'#!/bin/sh\nexec "{PYTHON}" -m cosserat_sim.ros.simulator_node "$@" '
                     f'>/dev/null 2>&1\n')
    quiet.chmod(0o755)
    # in real time, so that the run lasts 3 s of wall time: a lockstep run of 30 steps takes
    # about 0.2 s, which may begin and end between two of the launcher's looks at the wire
    run = _Launch(ros_domain_id, tmp_path / "run", "--mode", "realtime", "--duration", "3",
                  "--driver", str(quiet))
    try:
        code = run.wait(timeout=240)
    finally:
        run.cleanup()
    text = run.text()
    assert code == 0, text[-3000:]
    assert "simulator: started" in text and re.search(r"\] step \d+/30 ", text), text[-3000:]
    # its final status, or, when the driver exited before the launcher took it in, the bag
    assert "simulator: finished: 30 steps" in text or \
        "the driver's final status was not heard here" in text, text[-3000:]
    assert "30/30 steps" in text
    log = (tmp_path / "run" / "logs" / "simulator.log").read_text().splitlines()
    assert len(log) == 1 and log[0].startswith("$ "), log[:5]  # it printed nothing at all
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["complete"] is True and "run_incomplete" not in metrics


def test_stopped_driver_ends_the_run_within_10_s(tmp_path, ros_domain_id):
    from mcap.reader import make_reader

    from soft_arm.exit_codes import EXIT_DRIVER_STALLED

    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", "120")
    try:
        run.wait_step(20)
        driver = run.driver_pid()
        stalled_at = time.monotonic()
        os.kill(driver, signal.SIGSTOP)
        code = run.wait(timeout=120)
        took = time.monotonic() - stalled_at
        left = [p for p in run.pids if alive(p)]
    finally:
        run.cleanup()
    text = run.text()
    print(f"driver stopped (SIGSTOP) at step >= 20: the launcher exited {took:.2f} s later, "
          f"exit {code}")
    assert code == EXIT_DRIVER_STALLED, text[-3000:]
    assert took <= STALL_BOUND_S * LOADED_ALLOWANCE, f"{took:.1f} s: " + text[-3000:]
    assert not left, f"processes of the run still alive: {left}"
    after = _summary_checks(text)
    assert after[0].startswith("[soft-arm launch] run incomplete: the driver stalled: no "
                               "heartbeat, state or status for "), after[0]
    bag = tmp_path / "run" / "bag"
    assert (bag / "metadata.yaml").exists()
    counts: dict[str, int] = {}
    for mcap_file in bag.glob("*.mcap"):
        with open(mcap_file, "rb") as f:
            for _, channel, _ in make_reader(f).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert 20 <= counts.get("/arm/segment_1/state", 0) < 1201, counts


def test_killed_driver_leads_with_the_reason_and_marks_figures_partial(tmp_path, ros_domain_id):
    from soft_arm.exit_codes import EXIT_DRIVER_FAILED

    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", "120")
    try:
        run.wait_step(70)  # past the scenario's settling time (5 s): there is something to score
        os.kill(run.driver_pid(), signal.SIGKILL)
        code = run.wait(timeout=120)
    finally:
        run.cleanup()
    text = run.text()
    assert code == EXIT_DRIVER_FAILED, text[-3000:]
    after = _summary_checks(text)
    assert re.match(r"\[soft-arm launch\] run incomplete: simulator exited with code -9 "
                    r"\(killed by SIGKILL\) after step \d+ of 1200$", after[0]), after[0]
    assert any("partial figures" in ln for ln in after), "\n".join(after)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["complete"] is False
    assert metrics["run_incomplete"].startswith("simulator exited with code -9 (killed by")


def test_refused_layout_shows_the_controllers_reason(tmp_path, ros_domain_id):
    from soft_arm.exit_codes import EXIT_INCOMPLETE

    # the driver's arm has one node fewer per segment than the controllers'
    run = _Launch(ros_domain_id, tmp_path / "run", "--duration", "2", "--command-timeout", "0.5",
                 "--sim-param", f"n_nodes:={N_NODES - 8}")
    try:
        code = run.wait(timeout=240)
    finally:
        run.cleanup()
    text = run.text()
    assert code == EXIT_INCOMPLETE, text[-3000:]
    after = _summary_checks(text)
    assert re.match(r"\[soft-arm launch\] run incomplete: segment_controller_\d: rejected state "
                    r"at t = 0\.000000 s: state covers nodes \(\d+,\), this segment owns "
                    r"\(\d+, \d+\)", after[0]), after[0]
    last = [ln for ln in text.splitlines() if ln.strip()][-1]
    assert last.startswith("soft-arm launch: error: run incomplete: segment_controller_"), last
    assert "state covers nodes" in last
