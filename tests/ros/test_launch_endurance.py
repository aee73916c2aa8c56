"""`python -m soft_arm.launch_endurance` (issue 22 item 1's count): launches alternately run to
their end and stopped by Ctrl-C, each counted clean only when it exits 0 and no node needed
more than SIGINT. Two launches here; the figure over 30 is a command, not a test."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

from ros_support import child_env  # noqa: E402


def test_a_normal_end_and_a_ctrl_c_are_both_counted_clean(tmp_path, ros_domain_id):
    out = tmp_path / "endurance.json"
    proc = subprocess.run([sys.executable, "-m", "soft_arm.launch_endurance", "--launches", "2",
                           "--scenario", "bending", "--duration", "3", "--stop-step", "10",
                           "--domain-id", str(ros_domain_id), "--json", str(out)],
                          env=child_env(ros_domain_id), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    summary = json.loads(out.read_text())
    assert (summary["launches"], summary["normal"], summary["ctrl_c"]) == (2, 1, 1)
    normal, stopped = summary["ends"]
    assert normal["exit_code"] == 0 and stopped["exit_code"] == 0, summary
    assert stopped["stopped_at_step"] is not None and stopped["stopped_at_step"] < 30
    assert summary["nonzero_exits"] == 0 and summary["harder_stops"] == 0, summary
    assert "2 launches (soft-arm: 1 normal ends, 1 Ctrl-C): 0 non-zero exits" in proc.stdout


def test_ros2_launcher_without_ros2_says_so_in_one_line(tmp_path, ros_domain_id):
    env = child_env(ros_domain_id)
    env["PATH"] = str(tmp_path)  # no ros2 here
    proc = subprocess.run([sys.executable, "-m", "soft_arm.launch_endurance", "--launcher",
                           "ros2", "--launches", "1"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("launch_endurance: error: ros2 not found on PATH")
    assert len(proc.stderr.strip().splitlines()) == 1
