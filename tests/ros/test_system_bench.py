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

PROCESSES = ({"simulator", "reference", "recorder"}
             | {f"segment_controller_{k}" for k in range(1, 9)})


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
    cpu = figures["lockstep_steps_per_s_no_recorder"]["cpu_ms_per_step"]
    if figures["lockstep_steps_per_s_no_recorder"]["wall_s"] >= 1.0:  # else too short to sample
        assert cpu is not None
    if cpu is not None:
        assert cpu["controller_count"] == 8 and "recorder" not in cpu
        assert cpu["driver"] > 0.0 and cpu["controller_each"] > 0.0 and cpu["total"] > cpu["driver"]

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


# ---- CPU per step (soft_arm.process_cpu) ------------------------------------------------------
def _sample(wall, **cpu_by_pid):
    from soft_arm.process_cpu import CpuSample

    return CpuSample(wall, {int(pid[1:]): v for pid, v in cpu_by_pid.items()})


def test_cpu_per_step_by_role_from_two_samples_inside_the_stepping():
    from soft_arm.process_cpu import cpu_per_step

    samples = [
        _sample(0.0, p1=("driver", 1.0), p2=("controller", 1.0), p3=("controller", 1.0)),
        # stepping: 10.0 .. 20.0 s at 100 steps/s; samples at 10.5 and 19.5 are used
        _sample(10.5, p1=("driver", 2.0), p2=("controller", 1.5), p3=("controller", 1.2),
                p4=("recorder", 0.5)),
        _sample(19.5, p1=("driver", 11.0), p2=("controller", 3.3), p3=("controller", 3.0),
                p4=("recorder", 3.2)),
        _sample(20.0, p1=("driver", 11.5), p2=("controller", 3.4), p3=("controller", 3.1),
                p4=("recorder", 3.4)),
        _sample(20.3, p2=("controller", 9.0)),  # the driver has exited: not the run any more
    ]
    cpu = cpu_per_step(samples, steps_per_s=100.0, stepping_s=10.0, margin_s=0.4)
    # 900 steps between the samples: driver 9 s, controllers 1.8 s each, recorder 2.7 s
    assert cpu["driver"] == pytest.approx(10.0)
    assert cpu["controller_each"] == pytest.approx(2.0)
    assert cpu["controllers"] == pytest.approx(4.0) and cpu["controller_count"] == 2
    assert cpu["recorder"] == pytest.approx(3.0)
    assert cpu["total"] == pytest.approx(17.0)
    assert cpu["cores_busy"] == pytest.approx(1.7)
    assert cpu["span_s"] == pytest.approx(9.0)
    # a stepping interval too short for two samples inside it
    assert cpu_per_step(samples, steps_per_s=100.0, stepping_s=0.5) is None


def test_cpu_per_step_from_the_stepping_end_not_the_driver_exit():
    """A short run whose driver lingers idle 1.6 s after its last step (its exit under load):
    measured from the last sample holding the driver, the whole interval is idle and every
    role reads 0 (seen in a loaded clean-clone suite); from the stepping's end, the steps'."""
    from soft_arm.process_cpu import cpu_per_step

    samples = [_sample(10.0 + 0.2 * i, p1=("driver", 1.0 + 0.3 * min(i, 5)),
                       p2=("controller", 1.0 + 0.05 * min(i, 5))) for i in range(14)]
    # stepping 10.0 .. 11.0 s at 100 steps/s; samples every 0.2 s until 12.6 s
    stale = cpu_per_step(samples, steps_per_s=100.0, stepping_s=1.0)
    assert stale["driver"] == 0.0 and stale["controller_each"] == 0.0
    cpu = cpu_per_step(samples, steps_per_s=100.0, stepping_s=1.0, end=11.0)
    assert cpu["driver"] == pytest.approx(15.0) and cpu["controller_each"] == pytest.approx(2.5)
    assert cpu["span_s"] == pytest.approx(0.6)


def test_children_cpu_counts_a_busy_node_child(tmp_path):
    """A child started as ``python -m recorder_node`` that burns 0.4 s of CPU is seen as the
    recorder, with at least that CPU time; a child of another name is not a node."""
    import subprocess
    import sys
    import time

    from soft_arm.process_cpu import children_cpu_s

    (tmp_path / "recorder_node.py").write_text(
        "import time\nend = time.process_time() + 0.4\nwhile time.process_time() < end: pass\n"
        "time.sleep(30)\n")
    (tmp_path / "other.py").write_text("import time\ntime.sleep(30)\n")
    procs = [subprocess.Popen([sys.executable, "-m", name], cwd=tmp_path)
             for name in ("recorder_node", "other")]
    try:
        deadline = time.monotonic() + 20.0
        seen = {}
        while time.monotonic() < deadline:
            seen = children_cpu_s()
            if seen.get(procs[0].pid, ("", 0.0))[1] >= 0.4:
                break
            time.sleep(0.1)
        assert seen.get(procs[0].pid, (None, 0.0))[0] == "recorder"
        assert seen[procs[0].pid][1] >= 0.4
        assert procs[1].pid not in seen
    finally:
        for p in procs:
            p.kill()
            p.wait()
