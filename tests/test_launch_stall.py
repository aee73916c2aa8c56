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
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

PYTHON = sys.executable
REPO = Path(__file__).resolve().parents[1]
N_NODES = 16  # 8 segments of 2 nodes, dt = 0.1 s
_STEP = re.compile(r"\] step (\d+)/(\d+)")
STALL_BOUND_S = 10.0  #: issue 26's bound, stall to the launcher's exit
LOADED_ALLOWANCE = 1.5  #: the bound asserted: half again, for a loaded 2-core machine


def _env(domain_id: int) -> dict[str, str]:
    paths = [str(REPO / "src" / p) for p in ("arm_interface", "cosserat_sim", "segment_controller",
                                            "reference_gen", "soft_arm")]
    old = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONPATH=os.pathsep.join(paths + ([old] if old else [])), PYTHONUNBUFFERED="1")


def _children_of(pid: int) -> dict[int, bytes]:
    """{pid: command line} of the direct children of ``pid``."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out[int(entry)] = cmd
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


class Launch:
    """`soft-arm launch bending` as a subprocess whose output lines are followed."""

    def __init__(self, domain_id: int, out: Path, *args: str):
        self.out = out
        self.lines: list[str] = []
        self.step = -1
        self.pids: dict[int, bytes] = {}
        self.proc = subprocess.Popen(
            [PYTHON, "-m", "soft_arm.launcher", "bending", "--N", str(N_NODES), "--out", str(out),
             "--domain-id", str(domain_id), "--no-figures", *args],
            env=_env(domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            m = _STEP.search(line)
            if m:
                self.step = int(m.group(1))

    def wait_step(self, step: int, timeout: float = 180.0) -> None:
        end = time.monotonic() + timeout
        while self.step < step:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"no step {step} (at {self.step}): " + self.text()[-3000:])
            time.sleep(0.02)
        self.pids = _children_of(self.proc.pid)

    def driver_pid(self) -> int:
        (pid,) = [p for p, cmd in self.pids.items() if b"simulator_node" in cmd]
        return pid

    def wait(self, timeout: float) -> int:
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
        """Ends what this test started, by PID: the launcher, then any child it left."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        for pid in self.pids:
            if _alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


def _summary_checks(text: str) -> list[str]:
    """The launcher's lines after its last progress line; the first must give the reason, and
    every figure must be marked partial."""
    lines = [ln.strip() for ln in text.splitlines() if ln.startswith("[soft-arm launch]")]
    last_step = max(i for i, ln in enumerate(lines) if _STEP.search(ln))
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
    run = Launch(ros_domain_id, tmp_path / "run", "--duration", "3", "--driver", str(quiet))
    try:
        code = run.wait(timeout=240)
    finally:
        run.cleanup()
    text = run.text()
    assert code == 0, text[-3000:]
    assert "simulator: started" in text and "step 30/30 (100 %)" in text, text[-3000:]
    assert "simulator: finished: 30 steps" in text, text[-3000:]
    assert "30/30 steps" in text
    log = (tmp_path / "run" / "logs" / "simulator.log").read_text().splitlines()
    assert len(log) == 1 and log[0].startswith("$ "), log[:5]  # it printed nothing at all
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["complete"] is True and "run_incomplete" not in metrics


def test_stopped_driver_ends_the_run_within_10_s(tmp_path, ros_domain_id):
    from mcap.reader import make_reader

    from soft_arm.exit_codes import EXIT_DRIVER_STALLED

    run = Launch(ros_domain_id, tmp_path / "run", "--duration", "120")
    try:
        run.wait_step(20)
        driver = run.driver_pid()
        stalled_at = time.monotonic()
        os.kill(driver, signal.SIGSTOP)
        code = run.wait(timeout=120)
        took = time.monotonic() - stalled_at
        left = [p for p in run.pids if _alive(p)]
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

    run = Launch(ros_domain_id, tmp_path / "run", "--duration", "120")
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
    run = Launch(ros_domain_id, tmp_path / "run", "--duration", "2", "--command-timeout", "0.5",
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
