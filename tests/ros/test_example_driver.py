"""examples/minimal_driver.py, the driver a user copies (docs/hardware_driver.md).

- It passes `soft-arm conformance` in lockstep and in real time.
- Three broken drivers, each the example with one defect (small subclasses below; this file run
  as a script starts one: ``python tests/ros/test_example_driver.py <variant> --ros-args ...``),
  fail conformance on the rule they break, said in one line: a heartbeat on the QoS the
  contract once documented (no liveliness lease), no start-up handshake, and a state layout
  one node short per segment (what the default controllers refuse).
- `soft-arm launch bending --driver "python examples/minimal_driver.py"` completes, in lockstep
  and in real time, with the bag complete and a report.
"""
from __future__ import annotations

import importlib.util
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "minimal_driver.py"
PYTHONPATH = os.pathsep.join(str(ROOT / "src" / p) for p in (
    "arm_interface", "cosserat_sim", "segment_controller", "reference_gen", "soft_arm"))
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PYTHON = str(VENV_PYTHON if VENV_PYTHON.exists() else sys.executable)


def _example():
    spec = importlib.util.spec_from_file_location("minimal_driver", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _variants(example) -> dict:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Empty

    from arm_interface import wire

    class WrongHeartbeatQos(example.MinimalDriver):
        """The heartbeat as docs/hardware_driver.md described it before: reliable, depth 1,
        no liveliness lease (every reader demands one)."""

        def __init__(self):
            super().__init__()
            topic = self.alive_pub.topic_name
            self.destroy_publisher(self.alive_pub)
            self.alive_pub = self.create_publisher(
                Empty, topic, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
            assert topic.endswith(wire.DRIVER_ALIVE_SUFFIX)

    class NoHandshake(example.MinimalDriver):
        """Steps from the start, matched or not."""

        def ready_for_step_0(self, now):
            return True

    class WrongLayout(example.MinimalDriver):
        """Senses every node of a segment but its last."""

        def measure(self, k):
            nodes, strain, rate = super().measure(k)
            return nodes[:-1], strain[:-1], rate[:-1]

    return {"wrong_heartbeat_qos": WrongHeartbeatQos, "no_handshake": NoHandshake,
            "wrong_layout": WrongLayout}


if __name__ == "__main__":
    _module = _example()
    sys.exit(_module.main(_variants(_module)[sys.argv.pop(1)]))


# ---- tests ------------------------------------------------------------------------------------
conformance = pytest.importorskip("soft_arm.conformance")
pytest.importorskip("rclpy")

#: variant -> the rule it breaks (the check that must fail, and the CLI's last line names)
BROKEN = {"wrong_heartbeat_qos": "heartbeat", "no_handshake": "waits_for_subscribers",
          "wrong_layout": "controller_layout"}


def _command(variant: str | None = None) -> str:
    if variant is None:
        return f"{shlex.quote(PYTHON)} {shlex.quote(str(EXAMPLE))}"
    return f"{shlex.quote(PYTHON)} {shlex.quote(__file__)} {variant}"


def _run(driver: str, domain_id: int, log_dir, **kw):
    report = conformance.run_conformance(driver, domain_id=domain_id, log_dir=log_dir,
                                         extra_env={"PYTHONPATH": PYTHONPATH}, **kw)
    print(report.table())
    return report


def test_example_is_short():
    assert len(EXAMPLE.read_text().splitlines()) < 200


def test_example_passes_lockstep_and_realtime(ros_domain_id, tmp_path):
    report = _run(_command(), ros_domain_id, tmp_path, steps=12, realtime=True)
    assert report.passed, report.table() + "\n" + report.driver_log
    assert "each tagged with its segment's key" in report.check("states_tagged").reason
    assert report.check("realtime").reason.endswith("segment 3 silent")
    assert "full sensing" in report.check("joint_names").reason


@pytest.mark.parametrize("variant", sorted(BROKEN))
def test_broken_variant_fails_its_rule_in_one_line(variant, ros_domain_id, tmp_path):
    report = _run(_command(variant), ros_domain_id, tmp_path, steps=8)
    rule = BROKEN[variant]
    failed = [c.name for c in report.failed]
    assert rule in failed, report.table()
    line = conformance.first_failure_line(report)
    assert line.startswith(f"soft-arm conformance: FAIL {rule} ("), line
    assert "\n" not in line
    assert failed == [rule], report.table()


def test_broken_layout_names_the_controllers_reason(ros_domain_id, tmp_path):
    """The controllers' own words (segment_controller's log), and how to configure them."""
    report = _run(_command("wrong_layout"), ros_domain_id, tmp_path, steps=8)
    reason = report.check("controller_layout").reason
    assert "state covers nodes (1, 2, 3, 4, 5, 6, 7, 8, 9), this segment owns (1, 2, 3, 4, 5, " \
           "6, 7, 8, 9, 10)" in reason, reason
    assert "estimator:=true" in reason
    sparse = _run(_command("wrong_layout"), ros_domain_id, tmp_path / "estimator", steps=8,
                  estimator=True)
    assert sparse.passed, sparse.table()


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_launch_runs_the_example(mode, ros_domain_id, tmp_path):
    """Needs the launcher that reads the run's start and progress from the wire (issue #26
    parts 3-5): the example prints no progress lines."""
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONPATH=PYTHONPATH)
    proc = subprocess.run(
        [PYTHON, "-m", "soft_arm.launcher", "bending", "--duration", "2.0", "--out", str(out),
         "--mode", mode, "--domain-id", str(ros_domain_id), "--no-figures",
         "--driver", _command()],
        check=False, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is True
    assert metrics["authenticated"] is True
