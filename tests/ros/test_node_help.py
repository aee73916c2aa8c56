"""`--help` on every node executable (issue 22 item 6): what it does and every parameter it
declares, with type, default and whether `ros2 param set` may change it, printed before rclpy
starts; and the catalog it prints equals what the running nodes declare."""
from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

from arm_interface.node_help import load_catalog  # noqa: E402
from ros_support import child_env  # noqa: E402
from synthetic_runs import write_run  # noqa: E402

EXECUTABLES = {  # ros2 run name: (package, module)
    "simulator": ("cosserat_sim", "cosserat_sim.ros.simulator_node"),
    "segment_controller": ("segment_controller", "segment_controller.ros.controller_node"),
    "reference": ("reference_gen", "reference_gen.ros.reference_node"),
    "recorder": ("cosserat_sim", "cosserat_sim.ros.recorder_node"),
    "replay": ("cosserat_sim", "cosserat_sim.ros.replay_node"),
}


@pytest.mark.parametrize("executable", sorted(EXECUTABLES))
def test_help_lists_every_parameter_and_starts_nothing(executable, ros_domain_id):
    package, module = EXECUTABLES[executable]
    proc = subprocess.run([sys.executable, "-m", module, "--help"], env=child_env(ros_domain_id),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr[-2000:]
    out = proc.stdout
    assert out.startswith(f"usage: ros2 run {package} {executable} "), out[:200]
    parameters = load_catalog()[executable]
    assert parameters, executable
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ")}
    for p in parameters:
        assert p["name"] in rows, (p["name"], out)
        assert p["type"] in rows[p["name"]]
        assert ("tunable" if p["tunable"] else "read-only") in rows[p["name"]]
    assert "[INFO]" not in out  # no node was created


def test_segment_controller_help_marks_the_gains_tunable():
    gains = {p["name"]: p for p in load_catalog()["segment_controller"]}
    assert all(gains[g]["tunable"] for g in ("p1", "v1", "p2", "v2", "i1", "i2"))
    assert not gains["segment"]["tunable"] and gains["segment"]["required"]


def test_the_catalog_is_what_the_running_nodes_declare(tmp_path, ros_domain_id):
    write_run(tmp_path / "bag")
    proc = subprocess.run([sys.executable, "-m", "soft_arm.node_catalog", "--bag",
                           str(tmp_path / "bag"), "--domain-id", str(ros_domain_id), "--check"],
                          env=child_env(ros_domain_id), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "node catalog matches every node" in proc.stdout
