"""The unit tier refuses what belongs in tests/ros (tests/unit/conftest.py)."""
from __future__ import annotations

import subprocess

import pytest


def test_a_child_process_is_refused_with_the_reason():
    with pytest.raises(AssertionError, match="tests/unit starts no process"):
        subprocess.run(["true"], check=True)


def test_joining_a_ros_graph_is_refused_with_the_reason():
    rclpy = pytest.importorskip("rclpy")
    with pytest.raises(AssertionError, match="joins no ROS graph"):
        rclpy.init()
