"""`soft-arm report` as its own process on a cut bag: one line on stderr, exit 1, nothing
written (the in-process cases are tests/unit/test_cli_report_broken.py)."""
from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

from synthetic_runs import write_run  # noqa: E402


def test_report_subprocess_on_a_cut_bag_prints_one_line(tmp_path):
    write_run(tmp_path / "bag")
    mcap = tmp_path / "bag" / "bag_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    proc = subprocess.run([sys.executable, "-m", "soft_arm.cli", "report", str(tmp_path / "bag"),
                           "--out", str(tmp_path / "r")], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not (tmp_path / "r").exists()
