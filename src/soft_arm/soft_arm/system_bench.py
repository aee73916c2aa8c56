"""Benchmarks of the distributed system (`soft-arm bench --only system`): figures, no pass/fail.

Every run but the floor's is the full system started exactly as `soft-arm launch` starts it
(soft_arm.launcher: recorder, reference node, one controller process per segment, simulator,
each a separate process over DDS), bending on the hydrogel preset (N = 80 by default):

- ``lockstep_steps_per_s``: lockstep throughput with the recorder (and, as
  ``lockstep_steps_per_s_no_recorder``, without it), as the simulator reports it from step 0 to
  the last step (start-up excluded), with the machine's 1-min load average before and after.
- ``realtime_deadline_miss_percent``: real-time mode at dt = 0.01 s for 60 s of sim time: the
  simulator's deadline misses (ticks late by more than half a period or steps slower than dt,
  from its final status line) per tick, in %.
- ``dds_floor_steps_per_s`` (and ``dds_floor_steps_per_s_no_recorder``): the same processes,
  topics, messages, QoS and lockstep handshake with no physics and no law (soft_arm.floor: a
  twin driver, eight twin controllers that echo, a twin recorder that acknowledges and writes
  nothing), as many steps as the lockstep runs, with the load average before and after;
  ``lockstep_floor_ratio`` (and ``lockstep_floor_ratio_no_recorder``): the real system's rate
  over the floor's, from the runs of the same benchmark (each floor run just before its
  counterpart, so both see about the same load).
- ``cpu_ms_per_step`` in each lockstep and floor figure: the CPU time per step of the run's
  driver, recorder, reference node and controllers (each and together), their total and the
  cores it keeps busy (soft_arm.process_cpu: /proc/<pid>/stat sampled while it steps).
- ``soak_rss_growth_mb``: a 20,000-step lockstep run; the resident set (VmRSS of
  /proc/<pid>/status) of every process after warm-up and at the end (the last sample, every
  0.2 s, while every process is still up: within one progress period, 0.5 s, of the last step);
  growth per process and the largest (MB = 2**20 bytes).

``only`` picks the runs among PARTS: "floor", "lockstep", "realtime", "soak" (the default: all
but "floor", which `soft-arm bench` asks for). ``quick=True`` shortens every run (a smoke run:
the figures are rough) and takes the with-recorder lockstep figure from the soak run (three
launches instead of four).
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
import threading
import time
from pathlib import Path

from .launcher import Launch, LaunchResult, LaunchSettings
from .process_cpu import ChildCpuSampler

#: lockstep steps of the throughput runs, real-time sim seconds, soak steps and warm-up step
FULL = {"lockstep_steps": 2000, "realtime_s": 60.0, "soak_steps": 20000, "soak_warmup": 2000}
QUICK = {"lockstep_steps": 150, "realtime_s": 1.5, "soak_steps": 400, "soak_warmup": 100}
HYDROGEL_DT_S = 0.1  #: the preset's dt (lockstep and soak runs use it)
REALTIME_DT_S = 0.01
SOAK_REFERENCE_HORIZON_S = 20.0  #: the soak renews its reference windows (a long-run path too)

_FINISHED = re.compile(r"finished: (\d+) steps in ([0-9.eE+-]+) s \(([0-9.eE+-]+) steps/s\)(.*)$")
_MISSES = re.compile(r"(\d+) deadline misses")


def load_average() -> float:
    """1-minute load average of the machine."""
    return round(os.getloadavg()[0], 2)


def vm_rss_mb(pid: int) -> float | None:
    """VmRSS of a process in MB (2**20 bytes), None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _domain_id() -> int:
    return int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)


def _settings(out: Path, *, steps: int | None = None, duration: float = 0.0,
              **kwargs) -> LaunchSettings:
    dt = float(kwargs.pop("dt", 0.0))
    if steps is not None:
        duration = steps * (dt or HYDROGEL_DT_S)
    return LaunchSettings(scenario="bending", arm="hydrogel", duration=duration, dt=dt, out=out,
                          domain_id=_domain_id(), report=False, figures=False, quiet=True,
                          **kwargs)


def _finished_line(result: LaunchResult) -> tuple[int, float, float, int] | None:
    """(steps, wall s, steps/s, deadline misses) of the simulator's final status line."""
    try:
        lines = (result.logs / "simulator.log").read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        m = _FINISHED.search(line)
        if m:
            misses = _MISSES.search(m.group(4))
            return (int(m.group(1)), float(m.group(2)), float(m.group(3)),
                    int(misses.group(1)) if misses else 0)
    return None


def _check(result: LaunchResult, what: str) -> tuple[int, float, float, int]:
    fin = _finished_line(result)
    if result.simulator_code != 0 or fin is None:
        raise RuntimeError(f"{what}: the run failed (simulator exit {result.simulator_code}; "
                           f"logs in {result.logs})")
    return fin


class _RssSampler:
    """Samples VmRSS of every child of a Launch at a warm-up step and at the last step."""

    def __init__(self, launch: Launch, warmup_step: int, final_step: int):
        self.launch, self.warmup_step, self.final_step = launch, warmup_step, final_step
        self.warm: dict[str, float] = {}
        self.end: dict[str, float] = {}
        self.end_step = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self) -> dict[str, float]:
        out = {}
        for child in list(self.launch.children):
            rss = vm_rss_mb(child.proc.pid)
            if rss is not None and child.proc.poll() is None:
                out[child.name] = rss
        return out

    def _run(self) -> None:
        while not self._stop.is_set():
            done = self.launch.progress[0]
            if not self.warm and done >= self.warmup_step:
                self.warm = self._sample()
            if self.warm and done < self.final_step:
                # the latest sample before the end: the simulator exits right after its last step
                sample = self._sample()
                if len(sample) == len(self.warm):
                    self.end, self.end_step = sample, done
            time.sleep(0.2)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5.0)


def lockstep_figures(steps: int, record: bool, root: Path) -> dict:
    load_before = load_average()
    launch = Launch(_settings(root / ("lockstep" if record else "lockstep_norec"), steps=steps,
                              record=record))
    with ChildCpuSampler() as cpu:
        result = launch.run()
    done, wall, rate, _ = _check(result, "lockstep run")
    return {"value": rate, "steps": done, "wall_s": wall, "recorder": record,
            "cpu_ms_per_step": cpu.per_step(rate, wall, end=launch.stepped_until),
            "load_average_before": load_before, "load_average_after": load_average()}


def floor_figures(steps: int, record: bool, root: Path) -> dict:
    """The DDS floor's lockstep rate (soft_arm.floor), as its twin driver measures it: from
    step 0 to the recorder holding the last sample (start-up excluded), as the simulator."""
    from .floor.run import FloorSettings, run_floor

    load_before = load_average()
    with ChildCpuSampler() as cpu:
        result = run_floor(FloorSettings(steps=steps, record=record, domain_id=_domain_id(),
                                         out=root / ("floor" if record else "floor_norec")))
    driver = result.driver or {}
    bad = {n: c for n, c in result.exit_codes.items() if c != 0}
    if result.driver_code != 0 or driver.get("steps_per_s") is None or bad:
        raise RuntimeError(f"floor run: failed (exit codes {bad or result.exit_codes}; "
                           f"{driver.get('error', 'no result')}; logs in {result.logs})")
    return {"value": driver["steps_per_s"], "steps": driver["steps"], "wall_s": driver["wall_s"],
            "recorder": record, "recorder_stalls": driver["recorder_stalls"],
            "cpu_ms_per_step": cpu.per_step(driver["steps_per_s"], driver["wall_s"],
                                            end=driver.get("stepped_until")),
            "load_average_before": load_before, "load_average_after": load_average()}


def floor_ratios(figures: dict) -> dict:
    """``lockstep_floor_ratio[_no_recorder]``: real lockstep rate over the floor's, where both
    were measured."""
    out = {}
    for suffix in ("", "_no_recorder"):
        real, floor = (figures.get(f"{name}{suffix}") for name in ("lockstep_steps_per_s",
                                                                   "dds_floor_steps_per_s"))
        if real is not None and floor is not None:
            out[f"lockstep_floor_ratio{suffix}"] = {
                "value": real["value"] / floor["value"], "lockstep_steps_per_s": real["value"],
                "dds_floor_steps_per_s": floor["value"]}
    return out


def realtime_figures(sim_seconds: float, root: Path) -> dict:
    load_before = load_average()
    result = Launch(_settings(root / "realtime", duration=sim_seconds, dt=REALTIME_DT_S,
                              mode="realtime")).run()
    done, wall, rate, misses = _check(result, "real-time run")
    return {"value": 100.0 * misses / max(done, 1), "deadline_misses": misses, "steps": done,
            "dt_s": REALTIME_DT_S, "wall_s": wall, "steps_per_s": rate,
            "load_average_before": load_before, "load_average_after": load_average()}


def soak_figures(steps: int, warmup_step: int, root: Path) -> dict:
    load_before = load_average()
    launch = Launch(_settings(root / "soak", steps=steps,
                              reference_horizon_s=SOAK_REFERENCE_HORIZON_S))
    sampler = _RssSampler(launch, warmup_step, steps)
    sampler.start()
    try:
        result = launch.run()
    finally:
        sampler.stop()
    done, wall, rate, _ = _check(result, "soak run")
    if not sampler.warm or not sampler.end:
        raise RuntimeError(f"soak run: no RSS samples (warm-up at step {warmup_step}, "
                           f"{done} steps done)")
    growth = {name: round(sampler.end[name] - sampler.warm[name], 2) for name in sampler.warm}
    return {"value": max(growth.values()), "growth_mb": growth,
            "rss_warm_mb": {k: round(v, 1) for k, v in sampler.warm.items()},
            "rss_end_mb": {k: round(v, 1) for k, v in sampler.end.items()},
            "warmup_step": warmup_step, "end_step": sampler.end_step, "steps": done,
            "steps_per_s": rate, "wall_s": wall,
            "load_average_before": load_before, "load_average_after": load_average()}


PARTS = ("floor", "lockstep", "realtime", "soak")


def run_system_benchmarks(quick: bool = False, only: tuple[str, ...] | None = None) -> dict:
    """The distributed-system figures (see the module docstring) as a dict of
    ``{name: {"value": ..., details}}``; prints each as it is measured. ``only`` picks a subset
    of PARTS (default: "lockstep", "realtime", "soak"). With both "floor" and "lockstep" the
    runs alternate, floor then real, with the recorder and then without, and the ratios
    follow. Raises RuntimeError when a run fails."""
    cfg = QUICK if quick else FULL
    parts = only or ("lockstep", "realtime", "soak")
    figures: dict = {}
    root = Path(tempfile.mkdtemp(prefix="soft_arm_system_bench_"))

    def measure(name: str, run) -> None:
        figures[name] = run()
        _show(name, figures[name])

    try:
        if "soak" in parts:
            measure("soak_rss_growth_mb",
                    lambda: soak_figures(cfg["soak_steps"], cfg["soak_warmup"], root))
        for record, suffix in ((True, ""), (False, "_no_recorder")):
            if "floor" in parts:
                measure(f"dds_floor_steps_per_s{suffix}",
                        lambda: floor_figures(cfg["lockstep_steps"], record, root))
            if "lockstep" not in parts:
                continue
            soak = figures.get("soak_rss_growth_mb")
            if record and quick and soak is not None:
                # a smoke run: the soak is a lockstep run with the recorder; spare a launch
                measure("lockstep_steps_per_s", lambda: {
                    "value": soak["steps_per_s"], "steps": soak["steps"], "wall_s": soak["wall_s"],
                    "recorder": True, "from": "soak run",
                    "load_average_before": soak["load_average_before"],
                    "load_average_after": soak["load_average_after"]})
            else:
                measure(f"lockstep_steps_per_s{suffix}",
                        lambda: lockstep_figures(cfg["lockstep_steps"], record, root))
        for name, fig in floor_ratios(figures).items():
            measure(name, lambda: fig)
        if "realtime" in parts:
            measure("realtime_deadline_miss_percent",
                    lambda: realtime_figures(cfg["realtime_s"], root))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return figures


def _show(name: str, fig: dict) -> None:
    extra = ", ".join(f"{k}={v}" for k, v in fig.items() if k != "value")
    print(f"[system bench] {name}: {fig['value']:.4g} ({extra})", flush=True)


if __name__ == "__main__":
    import argparse
    import json

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--only", nargs="*", choices=PARTS, default=None)
    a = p.parse_args()
    print(json.dumps(run_system_benchmarks(a.quick, tuple(a.only) if a.only else None), indent=2))
