"""The unit tier holds to its name: a test here that starts a process or a ROS context fails
with the reason (it belongs in tests/ros)."""
from __future__ import annotations

import subprocess

import pytest


class _NotInThisTier(subprocess.Popen):
    def __init__(self, args, *rest, **kwargs):
        raise AssertionError(f"tests/unit starts no process ({args!r}): move the test to "
                             f"tests/ros")


@pytest.fixture(autouse=True)
def _no_processes_no_dds(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(subprocess, "Popen", _NotInThisTier)
    try:
        import rclpy
    except ImportError:
        return

    def refuse(*args, **kwargs):
        raise AssertionError("tests/unit joins no ROS graph (rclpy.init): move the test to "
                             "tests/ros")

    monkeypatch.setattr(rclpy, "init", refuse)
