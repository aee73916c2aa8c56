"""`soft-arm run` refuses bad options before anything is simulated: one line on stderr naming the
option, exit 2 (issue 10 item 4). The loop itself is replaced by a tripwire, so these are fast."""
from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

import soft_arm.run_cli as run_cli


@pytest.fixture
def no_simulation(monkeypatch):
    def tripwire(*args, **kwargs):
        raise AssertionError("run() was called: the options were not checked first")

    monkeypatch.setattr(run_cli, "run", tripwire)


def _refused(argv, capsys, *expected: str) -> str:
    status = run_cli.run_main(["bending", "--no-figures", *argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2, err
    assert len(lines) == 1 and lines[0].startswith("soft-arm run: error: "), err
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("argv,expected", [
    (["--duration", "-5"], ("argument --duration", "> 0", "-5")),
    (["--duration", "0"], ("argument --duration", "> 0")),
    (["--dt", "0"], ("argument --dt", "> 0", "got 0")),
    (["--dt", "nan"], ("argument --dt", "> 0")),
    (["--N", "-3"], ("argument --N", ">= 1", "-3")),
    (["--fail-segment", "99"], ("argument --fail-segment", "1..8", "99")),
    (["--fail-segment", "0"], ("argument --fail-segment", "1..8")),
    (["--amplitude-scale", "-1"], ("argument --amplitude-scale", "> 0")),
    (["--settling-time", "-1"], ("argument --settling-time", ">= 0")),
])
def test_bad_numbers_are_refused(argv, expected, tmp_path, capsys, no_simulation):
    _refused([*argv, "--out", str(tmp_path / "out")], capsys, *expected)
    assert not (tmp_path / "out").exists()


def test_non_empty_out_needs_force(tmp_path, capsys, no_simulation, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    _refused(["--out", str(out)], capsys, "argument --out", "not empty", "--force")
    assert (out / "metrics.json").read_text() == "{}"
    # with --force the checks pass and the run would start (the tripwire fires)
    with pytest.raises(AssertionError, match="run\\(\\) was called"):
        run_cli.run_main(["bending", "--no-figures", "--out", str(out), "--force"])


def test_out_that_is_a_file_is_refused(tmp_path, capsys, no_simulation):
    (tmp_path / "f").write_text("x")
    _refused(["--out", str(tmp_path / "f")], capsys, "argument --out", "not a directory")
    _refused(["--out", str(tmp_path / "f" / "sub")], capsys, "argument --out", "cannot write")


@contextlib.contextmanager
def _read_only_dir(path: Path):
    """A directory nobody can write into: mode 0555, or for root a read-only tmpfs."""
    path.mkdir()
    if os.geteuid() != 0:
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)
        return
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(path)],
                             capture_output=True).returncode == 0
    if not mounted:
        pytest.skip("running as root and cannot mount a read-only tmpfs")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=False)


def test_read_only_out_is_refused(tmp_path, capsys, no_simulation):
    with _read_only_dir(tmp_path / "ro") as ro:
        line = _refused(["--out", str(ro / "run")], capsys, "argument --out", "cannot write")
        assert "Read-only file system" in line or "Permission denied" in line


def test_subprocess_refusal_is_one_line_and_quick(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "soft_arm.cli", "run", "bending", "--duration",
                           "-5", "--out", str(tmp_path / "o")], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("soft-arm run: error: argument --duration: expected a number "
                                   "> 0 (s), got -5.0")
