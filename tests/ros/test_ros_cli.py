"""ROS command-line behaviour of the nodes (DESIGN.md section 7, issue 10 item 5):

- a controller started as the README's `ros2 run` recipe does (``-p segment:=3``, no remap) is
  named ``segment_controller_3``, so config/nodes.yaml's per-node keys apply; a remap still wins;
- numeric parameters take integers (``-p duration:=10``) on every node;
- SIGINT is a clean stop: exit 0 (no "exit code 130" from ros2 launch).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm")


def _env(domain_id: int) -> dict[str, str]:
    paths = [str(REPO / "src" / p) for p in PACKAGES]
    old = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONPATH=os.pathsep.join(paths + ([old] if old else [])), PYTHONUNBUFFERED="1")


def _node_names(domain_id: int, want: str, timeout: float = 30.0) -> set[str]:
    """Fully qualified node names on the domain, polled until ``want`` shows up (or timeout)."""
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    probe = Node("cli_probe", context=context)
    names: set[str] = set()
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end and want not in names:
            names = {ns.rstrip("/") + "/" + n for n, ns in probe.get_node_names_and_namespaces()}
            time.sleep(0.1)
    finally:
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    return names


def _stop(proc: subprocess.Popen, timeout: float = 20.0) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("the node ignored SIGINT")


@pytest.mark.parametrize("remap,expected", [
    ([], "/arm/segment_controller_3"),
    (["-r", "__node:=my_controller"], "/arm/my_controller"),
])
def test_controller_name_follows_its_segment(remap, expected, ros_domain_id):
    proc = subprocess.Popen(
        [sys.executable, "-m", "segment_controller.ros.controller_node", "--ros-args",
         "-p", "segment:=3", "-p", "p1:=1", "-r", "__ns:=/arm", *remap],
        env=_env(ros_domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        names = _node_names(ros_domain_id, expected)
    finally:
        code = _stop(proc)
    out = proc.stdout.read()
    assert expected in names, (names, out[-2000:])
    assert "/arm/segment_controller" not in names  # not the bare default name
    assert code == 0, out[-2000:]


def test_integers_are_accepted_for_numbers(ros_domain_id):
    """The simulator takes -p duration:=1 and startup_timeout_s:=1 (integers): it runs into the
    start-up timeout (nobody else is there), not into a type error."""
    proc = subprocess.run(
        [sys.executable, "-m", "cosserat_sim.ros.simulator_node", "--ros-args",
         "-p", "duration:=1", "-p", "startup_timeout_s:=1", "-p", "command_timeout_s:=1",
         "-p", "dt:=1", "-p", "n_nodes:=40", "-p", "max_moment:=1"],
        env=_env(ros_domain_id), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "subscribers not matched after 1 s" in proc.stderr, proc.stderr[-2000:]
    assert "expected" not in proc.stderr.splitlines()[-1]


def test_reference_node_takes_integers_and_stops_cleanly(ros_domain_id):
    proc = subprocess.Popen(
        [sys.executable, "-m", "reference_gen.ros.reference_node", "--ros-args",
         "-p", "duration:=10", "-p", "horizon_s:=2", "-p", "ramp_time:=1"],
        env=_env(ros_domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        names = _node_names(ros_domain_id, "/reference")
    finally:
        code = _stop(proc)
    out = proc.stdout.read()
    assert "/reference" in names, out[-2000:]
    assert code == 0, out[-2000:]
    assert "published bending reference t = 0.000" in out
