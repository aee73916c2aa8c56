"""One run per ROS domain and namespace (soft_arm.domain_lock): a second `soft-arm launch` on a
live run's domain is refused before it starts anything, and the first run's bag and report stay
its own (before the lock, the second run's latched scenario and diagnostics reached the first
run's bag and its report was scored against the wrong scenario).

The lock lives in a directory only this user can write, and is never written through a link or
into a file of someone else's: a planted symbolic link, a directory of another owner's or one
writable by others is refused with one line (and `soft-arm launch` says that line and exits 2).
"""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from soft_arm import domain_lock
from soft_arm.domain_lock import (
    LOCK_DIR_ENV,
    RUNTIME_DIR_ENV,
    DomainBusy,
    DomainLock,
    LockRefused,
    UnsafeLock,
)

NOBODY = 65534  #: another user's uid (nobody)


@pytest.fixture
def lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path / "locks"))
    return tmp_path / "locks"


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text and text.strip() == text and text, repr(text)
    return text


def test_the_default_lock_dir_is_the_users_own_and_0700(tmp_path, monkeypatch):
    monkeypatch.delenv(LOCK_DIR_ENV, raising=False)
    monkeypatch.delenv(RUNTIME_DIR_ENV, raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with DomainLock(7, "/arm") as lock:
        assert lock.path.parent == tmp_path / f"soft-arm-{os.geteuid()}"
        st = os.lstat(lock.path.parent)
        assert stat.S_ISDIR(st.st_mode) and st.st_uid == os.geteuid()
        assert stat.S_IMODE(st.st_mode) & 0o077 == 0
        assert stat.S_IMODE(os.lstat(lock.path).st_mode) & 0o077 == 0
        assert lock.path.read_text() == str(os.getpid())


def test_a_safe_runtime_dir_is_preferred_and_an_unsafe_one_is_passed_over(tmp_path, monkeypatch):
    monkeypatch.delenv(LOCK_DIR_ENV, raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    runtime = tmp_path / "run"
    runtime.mkdir(mode=0o700)
    os.chmod(runtime, 0o700)
    monkeypatch.setenv(RUNTIME_DIR_ENV, str(runtime))
    with DomainLock(7, "/arm") as lock:
        assert lock.path.parent == runtime / "soft-arm"
    os.chmod(runtime, 0o777)  # a runtime dir others can write is not the user's alone
    with DomainLock(7, "/arm") as lock:
        assert lock.path.parent == tmp_path / "tmp" / f"soft-arm-{os.geteuid()}"


def test_a_planted_symlink_is_refused_and_its_target_stays_untouched(lock_dir, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious data\n")
    lock_dir.mkdir(mode=0o700)
    os.chmod(lock_dir, 0o700)
    link = domain_lock.lock_path(7, "/arm")
    assert link.parent == lock_dir
    link.symlink_to(victim)
    with pytest.raises(UnsafeLock, match="symbolic link") as exc:
        DomainLock(7, "/arm")
    assert str(link) in _one_line(exc)
    assert victim.read_text() == "precious data\n"
    assert link.is_symlink()  # refused, not "repaired": the user decides


def test_a_hard_link_to_another_file_is_not_written(lock_dir, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious data\n")
    lock_dir.mkdir(mode=0o700)
    os.link(victim, domain_lock.lock_path(7, "/arm"))
    with pytest.raises(UnsafeLock, match="2 hard links") as exc:
        DomainLock(7, "/arm")
    _one_line(exc)
    assert victim.read_text() == "precious data\n"


def test_a_lock_dir_that_is_a_symlink_is_refused(lock_dir, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o700)
    lock_dir.symlink_to(elsewhere)
    with pytest.raises(UnsafeLock, match="is a symbolic link") as exc:
        DomainLock(7, "/arm")
    _one_line(exc)
    assert list(elsewhere.iterdir()) == []


@pytest.mark.parametrize("mode", [0o770, 0o707, 0o1777])
def test_a_lock_dir_writable_by_others_is_refused(lock_dir, mode):
    lock_dir.mkdir()
    os.chmod(lock_dir, mode)
    with pytest.raises(UnsafeLock, match="writable by its group or others") as exc:
        DomainLock(7, "/arm")
    _one_line(exc)
    assert list(lock_dir.iterdir()) == []


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another uid needs root")
def test_a_lock_dir_or_file_owned_by_another_user_is_refused(lock_dir):
    lock_dir.mkdir(mode=0o700)
    os.chown(lock_dir, NOBODY, NOBODY)
    with pytest.raises(UnsafeLock, match=f"owned by uid {NOBODY}") as exc:
        DomainLock(7, "/arm")
    _one_line(exc)
    os.chown(lock_dir, os.geteuid(), os.getegid())
    foreign = domain_lock.lock_path(7, "/arm")  # another user's lock file in our directory
    foreign.write_text("1\n")
    os.chown(foreign, NOBODY, NOBODY)
    with pytest.raises(UnsafeLock, match=f"owned by uid {NOBODY}") as exc:
        DomainLock(7, "/arm")
    _one_line(exc)
    assert foreign.read_text() == "1\n"


def test_every_refusal_is_a_lock_refused():
    assert issubclass(DomainBusy, LockRefused) and issubclass(UnsafeLock, LockRefused)


def test_launch_on_an_unsafe_lock_dir_says_one_line_and_starts_nothing(tmp_path, ros_env):
    unsafe = tmp_path / "shared"
    unsafe.mkdir()
    os.chmod(unsafe, 0o777)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "soft_arm.launcher", "--N", "16", "--no-figures",
                           "bending", "--duration", "1", "--out", str(out)],
                          env=dict(ros_env, **{LOCK_DIR_ENV: str(unsafe)}),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"soft-arm launch: error: lock directory {unsafe} is writable"), \
        lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists() and list(Path(unsafe).iterdir()) == []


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
    from ros_support import child_env as _env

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
    # scored as the bending it ran, as well as bending tracks (docs/results.md: ux 0.016 %,
    # uy 0.00017 %): a report mixed with the second run's scenario, or a loop that left the
    # sag (2.5 % without the integral), is far above
    nrmse = metrics["nrmse_percent"]
    print(f"\n[first run's bending] nrmse {nrmse}")
    assert nrmse["ux"] < 0.02 and nrmse["uy"] < 0.001, nrmse
