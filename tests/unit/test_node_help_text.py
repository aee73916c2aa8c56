"""Help requests are told from ROS arguments (arm_interface.node_help)."""
from __future__ import annotations

from arm_interface.node_help import help_requested, help_text


def test_help_is_asked_before_the_ros_arguments_only():
    assert help_requested(["simulator", "--help"])
    assert help_requested(["simulator", "-h", "--ros-args", "-p", "duration:=1"])
    assert not help_requested(["simulator", "--ros-args", "-p", "frame_id:=--help"])
    assert not help_requested(["simulator"])


def test_help_text_gives_usage_summary_and_parameters():
    text = help_text("segment_controller", "segment_controller", "One segment's controller.",
                     example="--ros-args -p segment:=3")
    lines = text.splitlines()
    assert lines[0].startswith("usage: ros2 run segment_controller segment_controller ")
    assert "One segment's controller." in text
    p1 = next(line for line in lines if line.strip().startswith("p1 "))
    assert "double" in p1 and "tunable" in p1
    segment = next(line for line in lines if line.strip().startswith("segment "))
    assert "required" in segment and "read-only" in segment
    assert lines[-1] == "  ros2 run segment_controller segment_controller --ros-args -p segment:=3"
