"""The recorder says READY only once the run's documents are in the bag (issue 19 item 5), over
real DDS with a real recorder process: a lockstep simulator waits for READY before step 0, so
a short run can no longer end (and its reference node exit) before the latched
``<ns>/scenario`` reached the bag, which `soft-arm report` then refuses to score without.

Also what the recorder says it holds of /clock and the commands (``<ns>/recorder/held``,
cosserat_sim.ros.record_coverage): READY there too, with nothing held.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rosbags")

REPO = Path(__file__).resolve().parents[2]


def _spin_until(node, condition, timeout: float) -> bool:
    import rclpy

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        if condition():
            return True
    return False


def test_ready_waits_for_the_scenario_and_the_description(tmp_path, ros_domain_id):
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Int64, Int64MultiArray, String

    from arm_interface.ros_liveness import leased_qos
    from arm_interface.ros_wire import qos_profile
    from ros_support import child_env as _env

    bag = tmp_path / "bag"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "cosserat_sim.ros.recorder_node", "--ros-args", "-p",
         f"output:={bag}", "-p", "arm.n_segments:=1"], env=_env(ros_domain_id),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=str(REPO))
    rclpy.init()
    node = rclpy.create_node("fake_run")
    try:
        acks: list[int] = []
        held: list[list[int]] = []
        node.create_subscription(Int64, "/arm/recorder/ack", lambda m: acks.append(m.data),
                                 leased_qos())
        node.create_subscription(Int64MultiArray, "/arm/recorder/held",
                                 lambda m: held.append(list(m.data)), leased_qos())
        command = node.create_publisher(JointState, "/arm/segment_1/command",
                                        qos_profile("command"))
        assert _spin_until(node, lambda: command.get_subscription_count() >= 1, 60.0), \
            "the recorder never subscribed to the command"
        # every command publisher is matched, but no document is in: not READY (the recorder
        # repeats READY every 0.25 s once it would say it)
        _spin_until(node, lambda: bool(acks), 2.0)
        assert acks == [] and held == []

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        scenario = {"scenario": "bending", "amplitude_scale": 1.0, "duration": 3.0}
        node.create_publisher(String, "/arm/description", latched).publish(
            String(data=json.dumps({"arm": "hydrogel", "n_steps": 30, "dt": 0.1})))
        _spin_until(node, lambda: bool(acks), 1.0)
        assert acks == [], "READY before the scenario is in"
        node.create_publisher(String, "/arm/scenario", latched).publish(
            String(data=json.dumps(scenario)))
        assert _spin_until(node, lambda: -1 in acks and held, 20.0), "no READY"
        assert set(acks) == {-1} and held[-1] == [-1, -1, -1]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        if recorder.poll() is None:
            recorder.send_signal(signal.SIGINT)
        try:
            recorder.wait(timeout=30)
        except subprocess.TimeoutExpired:
            recorder.kill()
            recorder.wait()
    assert recorder.returncode == 0, recorder.stderr.read()[-2000:]
    with AnyReader([bag]) as reader:
        documents = {conn.topic: json.loads(reader.deserialize(raw, conn.msgtype).data)
                     for conn, _t, raw in reader.messages()
                     if conn.topic in ("/arm/scenario", "/arm/description")}
    assert documents["/arm/scenario"] == scenario and documents["/arm/description"]["n_steps"] == 30
