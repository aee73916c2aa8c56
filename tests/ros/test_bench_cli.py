"""`soft-arm bench --json FILE` to the end, through the console script `make venv` installs.

Every group of figures is measured (the rod core, the in-process closed loop and rod_step_us,
one run of the distributed system: the real-time one, so the test stays under a minute) and the
file is read back. The figures are timing figures of a shared machine: only their presence and
type are asserted, and the ranges physics fixes (a time or rate is > 0, a percentage lies in
0..100), never a speed.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

SOFT_ARM = Path(sys.executable).parent / "soft-arm"  # the console script `make venv` installs
CORE = ("till_cantilever", "hydrogel_passive", "hydrogel_active", "hydrogel_bending_command")
CORE_FIELDS = ("us_per_step", "cpu_us_per_step", "mean_iterations", "mean_sweeps",
               "us_per_sweep", "steps", "n_nodes", "retries")
SCALING_NODES = ("40", "80", "160", "320", "640")


def _number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@pytest.mark.skipif(not SOFT_ARM.exists(), reason=f"{SOFT_ARM} not installed (make venv)")
def test_bench_quick_json_runs_to_the_end_and_writes_every_group(tmp_path, ros_env):
    out = tmp_path / "deep" / "bench.json"  # a directory the bench must make
    proc = subprocess.run([str(SOFT_ARM), "bench", "--quick", "--system-parts", "realtime",
                           "--json", str(out)], env=ros_env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert f"wrote {out}" in proc.stdout
    figures = json.loads(out.read_text())

    machine = figures["machine"]
    assert isinstance(machine, dict), machine
    assert isinstance(machine["python"], str) and machine["python"].count(".") == 2
    assert isinstance(machine["cpu"], str) and machine["cpu"]
    assert isinstance(machine["date"], str)
    for key in ("load_average_before", "load_average_after"):
        assert _number(machine[key]) and machine[key] >= 0.0, machine
    assert _number(machine["wall_s"]) and machine["wall_s"] > 0.0

    for name in CORE:  # the rod core (cosserat_sim.bench)
        fig = figures[name]
        assert all(_number(fig[k]) for k in CORE_FIELDS), (name, fig)
        assert fig["us_per_step"] > 0.0 and fig["steps"] > 0
        assert figures[f"{name}_us_per_step"] == fig["us_per_step"]
    assert set(figures["scaling_us_per_step"]) == set(SCALING_NODES)
    assert all(_number(v) and v > 0.0 for v in figures["scaling_us_per_step"].values())
    assert _number(figures["scaling_fitted_exponent"])
    assert _number(figures["sweep_fitted_exponent"])

    for timing in ("implicit", "sampled"):  # the in-process closed loop
        fig = figures[f"in_process_{timing}_steps_per_s"]
        assert _number(fig["value"]) and fig["value"] > 0.0, fig
        assert _number(fig["mean_iterations"]) and fig["steps"] > 0
    rod = figures["rod_step_us"]
    assert _number(rod["value"]) and rod["value"] > 0.0, rod
    assert rod["replay_exact"] is True  # the same physics was timed

    rt = figures["realtime_deadline_miss_percent"]  # the distributed system, real time
    assert _number(rt["value"]) and 0.0 <= rt["value"] <= 100.0, rt
    assert isinstance(rt["deadline_misses"], int) and rt["steps"] > 0
    assert _number(rt["dt_s"]) and _number(rt["wall_s"]) and _number(rt["steps_per_s"])
    assert _number(rt["load_average_before"]) and _number(rt["load_average_after"])
    assert "lockstep_steps_per_s" not in figures  # only the asked-for system run

    lines = proc.stdout.splitlines()  # the figures are printed too, as written
    start, end = lines.index("{"), lines.index("}")  # nested braces are indented
    assert json.loads("\n".join(lines[start:end + 1])) == figures
