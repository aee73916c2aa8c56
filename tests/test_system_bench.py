"""Smoke run of the distributed-system benchmark (soft_arm.system_bench, `soft-arm bench`).

The figures are timing figures: only their presence, their type and the ranges that physics
fixes are asserted (a rate is > 0, a percentage lies in 0..100, a resident set is > 0), never
a speed target. Every run is the full system of separate processes over DDS on this test's
ROS domain; quick settings keep the file short.
"""
from __future__ import annotations

import math
import os

import pytest

pytest.importorskip("rclpy")

from soft_arm import system_bench  # noqa: E402

PROCESSES = {"simulator", "reference", "recorder"} | {f"segment_controller_{k}" for k in range(1, 9)}


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def test_quick_system_benchmark_produces_every_figure(ros_domain_id, capsys):
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain_id)
    figures = system_bench.run_system_benchmarks(quick=True)
    printed = capsys.readouterr().out
    assert set(figures) == {"lockstep_steps_per_s", "lockstep_steps_per_s_no_recorder",
                            "realtime_deadline_miss_percent", "soak_rss_growth_mb"}
    for name, fig in figures.items():
        assert _number(fig["value"]), (name, fig)
        assert f"[system bench] {name}:" in printed
        assert _number(fig["load_average_before"]) and _number(fig["load_average_after"])

    for name in ("lockstep_steps_per_s", "lockstep_steps_per_s_no_recorder"):
        fig = figures[name]
        assert fig["value"] > 0.0
        assert fig["steps"] == system_bench.QUICK["lockstep_steps"] or fig.get("from") == "soak run"
    assert figures["lockstep_steps_per_s"]["recorder"] is True
    assert figures["lockstep_steps_per_s_no_recorder"]["recorder"] is False

    rt = figures["realtime_deadline_miss_percent"]
    assert 0.0 <= rt["value"] <= 100.0
    assert rt["steps"] == round(system_bench.QUICK["realtime_s"] / system_bench.REALTIME_DT_S)
    # paced to the wall clock: the run cannot take much less than its sim time
    assert rt["wall_s"] >= 0.9 * system_bench.QUICK["realtime_s"]

    soak = figures["soak_rss_growth_mb"]
    assert set(soak["growth_mb"]) == PROCESSES
    assert all(v > 0.0 for v in soak["rss_warm_mb"].values())
    assert all(v > 0.0 for v in soak["rss_end_mb"].values())
    assert soak["value"] == max(soak["growth_mb"].values())
    assert soak["warmup_step"] <= soak["end_step"] <= soak["steps"]


def test_vm_rss_of_this_process_and_of_a_missing_one():
    rss = system_bench.vm_rss_mb(os.getpid())
    assert rss is not None and rss > 1.0
    assert system_bench.vm_rss_mb(2**22 + 12345) is None  # above pid_max: no such process
