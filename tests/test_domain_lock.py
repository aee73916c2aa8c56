"""One run per ROS domain and namespace (soft_arm.domain_lock): a second `soft-arm launch` on a
live run's domain is refused before it starts anything, and the first run's bag and report stay
its own (before the lock, the second run's latched scenario and diagnostics reached the first
run's bag and its report was scored against the wrong scenario)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from soft_arm.domain_lock import LOCK_DIR_ENV, DomainBusy, DomainLock


@pytest.fixture
def lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path / "locks"))
    return tmp_path / "locks"


def test_a_second_claim_is_refused_and_a_released_one_is_free(lock_dir):
    first = DomainLock(7, "/arm")
    with pytest.raises(DomainBusy, match=r"ROS_DOMAIN_ID=7, namespace /arm"):
        DomainLock(7, "/arm")
    DomainLock(7, "/other").release()  # another namespace is another run
    DomainLock(8, "/arm").release()  # and so is another domain
    first.release()
    DomainLock(7, "/arm").release()


def test_a_killed_holder_frees_the_domain_at_once(lock_dir):
    code = ("import sys, time; from soft_arm.domain_lock import DomainLock; "
            "l = DomainLock(9, '/arm'); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DomainBusy, match=f"pid {holder.pid}"):
            DomainLock(9, "/arm")
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
    DomainLock(9, "/arm").release()


def test_a_second_launch_on_a_live_domain_starts_nothing_and_the_first_stays_its_own(
        tmp_path, ros_domain_id):
    from test_distributed import _env

    env = _env(ros_domain_id)
    first_out, second_out = tmp_path / "first", tmp_path / "second"
    launch = [sys.executable, "-m", "soft_arm.launcher", "--N", "16", "--domain-id",
              str(ros_domain_id), "--no-figures"]
    first = subprocess.Popen(launch + ["bending", "--duration", "120", "--out", str(first_out)],
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        end = time.monotonic() + 120
        for line in first.stdout:
            lines.append(line)
            if "simulator: started" in line or time.monotonic() > end:
                break
        assert any("simulator: started" in x for x in lines), "".join(lines[-20:])
        start = time.monotonic()
        second = subprocess.run(launch + ["torsion", "--duration", "5", "--out",
                                          str(second_out)],
                                env=env, capture_output=True, text=True, timeout=60)
        refused_in = time.monotonic() - start
        rest, _ = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait(timeout=10)
    last = second.stderr.strip().splitlines()[-1]
    assert second.returncode == 2, second.stdout[-2000:] + second.stderr[-2000:]
    assert last.startswith("soft-arm launch: error: another soft-arm run (pid "), last
    assert f"ROS_DOMAIN_ID={ros_domain_id}, namespace /arm" in last
    assert not second_out.exists()  # nothing made, nothing started
    assert refused_in < 20.0
    assert first.returncode == 0, "".join(lines[-20:]) + rest[-3000:]
    metrics = json.loads((first_out / "metrics.json").read_text())
    assert metrics["settings"]["scenario"] == "bending"
    assert metrics["samples"] == 1200 and metrics["complete"] is True  # 120 s at dt = 0.1 s
    assert metrics.get("stopped_with_error") is None
    assert metrics["nrmse_percent"]["ux"] < 5.0
