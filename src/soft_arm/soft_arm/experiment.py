"""In-process closed loop: one rod simulator, eight separate segment controllers, no DDS.

Each controller object is built from its own SegmentDescription and is handed only its own
segment's rows of the state and of the reference, exactly as the distributed system does over
its per-segment topics. Two timings (DESIGN.md section 4):

- implicit: each controller's law, written as a - P x - D x_t, is solved inside the spatial sweep
  of every shooting iteration (the paper's Algorithm 1);
- sampled: the command is computed from the state at t_i (feedforward from the reference at
  t_{i+1}) and held over t_i -> t_{i+1}; this is what a distributed system can do, and the
  distributed lockstep run reproduces it to round-off.
"""
from __future__ import annotations

import json
import sys
import time as wallclock
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from arm_interface.config import load_arm
from arm_interface.description import ArmDescription
from cosserat_sim.simulator import RodSimulator
from reference_gen.scenarios import SCENARIOS, get_scenario
from segment_controller.law import DEFAULT_GAINS, GAIN_PRESETS, ControlGains, SegmentController

from .metrics import nrmse, nrmse_by_segment

TIMINGS: tuple[str, ...] = ("implicit", "sampled")
#: rest: the arm hangs in passive static equilibrium (gravity, zero actuation) at t_0, as hardware
#: starts; reference: the paper's start, held on the t_0 reference (in-process only)
INITIAL_CONDITIONS: tuple[str, ...] = ("rest", "reference")


@dataclass(frozen=True)
class RunSettings:
    """One closed-loop experiment. Times in s."""

    scenario: str = "bending"
    arm: str = "hydrogel"  #: preset name or YAML path
    actuation: str = "active_stress"  #: active_stress | distributed_load
    timing: str = "sampled"  #: implicit | sampled
    n_nodes: int | None = None  #: None: the preset's N
    dt: float | None = None  #: None: the preset's dt
    duration: float | None = None  #: None: the scenario's duration
    fail_segment: int | None = None  #: a segment whose actuator is dead (zero actuation)
    gains: ControlGains = field(default_factory=lambda: GAIN_PRESETS[DEFAULT_GAINS])
    amplitude_scale: float | None = None  #: None: the scenario's own (silicone x10)
    initial: str = "rest"  #: one of INITIAL_CONDITIONS
    settling_time: float | None = None  #: s skipped by the scored metrics; None: the default

    def validate(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; expected one of {SCENARIOS}")
        if self.timing not in TIMINGS:
            raise ValueError(f"unknown timing {self.timing!r}; expected one of {TIMINGS}")
        if self.duration is not None and not self.duration > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration}")
        if self.initial not in INITIAL_CONDITIONS:
            raise ValueError(f"unknown initial condition {self.initial!r}; expected one of "
                             f"{INITIAL_CONDITIONS}")
        if self.settling_time is not None and not self.settling_time >= 0:
            raise ValueError(f"settling_time must be >= 0 s, got {self.settling_time}")


@dataclass
class RunResult:
    """Time series of a closed-loop run. T samples (t_0 = 0 included), N+1 nodes."""

    settings: RunSettings
    arm: ArmDescription
    time: np.ndarray  #: (T,) s
    strain: np.ndarray  #: (T, N+1, 6) [vx vy vz ux uy uz], 1 and 1/m
    reference: np.ndarray  #: (T, N+1, 6) same units
    actuation: np.ndarray  #: (T, N+1, 6) applied actuation at each sample, N and N m
    positions: np.ndarray  #: (T, N+1, 3) m
    iterations: np.ndarray  #: (T,) solver iterations per step (0 at t_0)
    residuals: np.ndarray  #: (T,) final scaled residual per step
    wall_time: float = 0.0  #: s

    def metrics(self) -> dict:
        """metrics.json content: NRMSE per component and node, settings, solver statistics."""
        nodes = np.arange(1, self.arm.n_nodes + 1)
        # t_0 is the initial condition, not a controlled sample
        per = nrmse(self.strain[1:, 1:], self.reference[1:, 1:], nodes)
        seg = nrmse_by_segment(self.strain[1:, 1:], self.reference[1:, 1:], nodes,
                               self.arm.segment_of_node)
        it = self.iterations[1:]
        return {
            "nrmse_percent": {c: v.mean_percent for c, v in per.items()},
            "nrmse_percent_per_node": {c: v.as_dict()["per_node_percent"] for c, v in per.items()},
            "nrmse_percent_per_segment": {str(k): v for k, v in seg.items()},
            "settings": settings_dict(self.settings, self.arm),
            "solver": {
                "steps": int(it.size),
                "mean_iterations": float(it.mean()) if it.size else 0.0,
                "max_iterations": int(it.max()) if it.size else 0,
                "max_residual": float(self.residuals[1:].max()) if it.size else 0.0,
            },
            "wall_time_s": self.wall_time,
            "steps_per_s": float(it.size / self.wall_time) if self.wall_time > 0 else None,
        }

    def save(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out_dir / "timeseries.npz", time=self.time, strain=self.strain,
                            reference=self.reference, actuation=self.actuation,
                            positions=self.positions, iterations=self.iterations,
                            residuals=self.residuals)
        (out_dir / "metrics.json").write_text(json.dumps(self.metrics(), indent=2))


def settings_dict(settings: RunSettings, arm: ArmDescription) -> dict:
    d = asdict(settings)
    d.update(n_nodes=arm.n_nodes, dt=arm.dt, arm_name=arm.name,
             damping_time_s=arm.resolved_damping_time)
    return d


class ClosedLoop:
    """The in-process closed loop, one step at a time (also the reference for the distributed run)."""

    def __init__(self, settings: RunSettings):
        settings.validate()
        overrides = {"actuation_model": settings.actuation}
        base = load_arm(settings.arm, **overrides)
        if settings.n_nodes is not None:
            base = base.replace(n_nodes=settings.n_nodes)
        if settings.dt is not None:
            base = base.replace(dt=settings.dt)
        kwargs = {}
        if settings.amplitude_scale is not None:
            kwargs["amplitude_scale"] = settings.amplitude_scale
        self.scenario = get_scenario(settings.scenario, base, **kwargs)
        self.arm: ArmDescription = self.scenario.arm
        self.settings = settings
        self.duration = settings.duration if settings.duration is not None else self.scenario.duration
        self.n_steps = int(round(self.duration / self.arm.dt))
        self.sim = RodSimulator(self.arm)
        self.controllers = [SegmentController(self.arm.segment(k), settings.gains, settings.timing)
                            for k in range(1, self.arm.n_segments + 1)]
        self.all_nodes = np.arange(0, self.arm.n_nodes + 1)
        n = self.arm.n_nodes
        self.offset = np.zeros((n + 1, 6))
        self.strain_gain = np.zeros((n + 1, 6))
        self.rate_gain = np.zeros((n + 1, 6))
        self.step_index = 0
        if settings.actuation == "distributed_load":
            # paper-literal eq. 10 cancels the environment load (-f_e) inside the sweep; only the
            # implicit law can, since a sampled local controller does not know its orientation
            self.sim.set_environment_compensation(settings.timing == "implicit")
        self._ref_now = [self.scenario.reference(0.0, np.asarray(c.nodes)) for c in self.controllers]
        self._start_on_reference()

    def _start_on_reference(self) -> None:
        """Initial condition: the arm at rest, held by its controllers at the reference of t_0.

        Every controller's BDF reference history starts at rest on that sample, so plant and
        controllers agree that nothing moved before t_0 (a failed segment holds nothing).
        """
        for k, (ctl, ref) in enumerate(zip(self.controllers, self._ref_now), start=1):
            rows = np.asarray(ctl.nodes)
            holder = SegmentController(self.arm.segment(k), self.settings.gains, "implicit")
            holder.reset(ref)
            a, p, d = holder.affine_law(ref)
            if k == self.settings.fail_segment:
                a, p, d = 0.0, 0.0, 0.0
            self.offset[rows], self.strain_gain[rows], self.rate_gain[rows] = a, p, d
            ctl.reset(ref)
        self.sim.set_actuation(self.offset, self.strain_gain, self.rate_gain)
        self.sim.set_area_scale(self.scenario.area_scale(0.0, self.all_nodes))
        self.sim.solve_static()

    def time_of(self, i: int) -> float:
        return i * self.arm.dt

    def step(self):
        """Advance t_i -> t_{i+1}; returns the solver's StepReport."""
        i = self.step_index
        t_next = self.time_of(i + 1)
        strain, rate = self.sim.strains, self.sim.strain_rates
        ref_next = [self.scenario.reference(t_next, np.asarray(c.nodes)) for c in self.controllers]
        implicit = self.settings.timing == "implicit"
        for k, ctl in enumerate(self.controllers, start=1):
            rows = np.asarray(ctl.nodes)
            if k == self.settings.fail_segment:
                self.offset[rows] = 0.0
                self.strain_gain[rows] = 0.0
                self.rate_gain[rows] = 0.0
                continue
            if implicit:
                a, p, d = ctl.affine_law(ref_next[k - 1], strain_now=strain[rows],
                                         reference_now=self._ref_now[k - 1])
                self.offset[rows], self.strain_gain[rows], self.rate_gain[rows] = a, p, d
            else:
                self.offset[rows] = ctl.command(strain[rows], rate[rows], self._ref_now[k - 1],
                                                ref_next[k - 1])
        if implicit:
            self.sim.set_actuation(self.offset, self.strain_gain, self.rate_gain)
        else:
            self.sim.set_actuation(self.offset)
        self.sim.set_area_scale(self.scenario.area_scale(t_next, self.all_nodes))
        report = self.sim.step()
        self._ref_now = ref_next
        self.step_index += 1
        return report

    def applied_actuation(self) -> np.ndarray:
        """(N+1, 6) actuation in effect over the last step (implicit: evaluated at the solution)."""
        if self.settings.timing == "implicit":
            return (self.offset - self.strain_gain * self.sim.strains
                    - self.rate_gain * self.sim.strain_rates)
        return self.offset.copy()

    def whole_reference(self, t: float) -> np.ndarray:
        return self.scenario.reference(t, self.all_nodes).strain


def run(settings: RunSettings, progress: bool = False) -> RunResult:
    """Run one closed-loop experiment in-process."""
    loop = ClosedLoop(settings)
    n, T = loop.arm.n_nodes, loop.n_steps + 1
    time = np.arange(T) * loop.arm.dt
    strain = np.zeros((T, n + 1, 6))
    reference = np.zeros((T, n + 1, 6))
    actuation = np.zeros((T, n + 1, 6))
    positions = np.zeros((T, n + 1, 3))
    iterations = np.zeros(T, dtype=int)
    residuals = np.zeros(T)
    strain[0], reference[0], positions[0] = loop.sim.strains, loop.whole_reference(0.0), loop.sim.positions
    bar = _progress(T - 1, f"{settings.scenario}/{loop.arm.name}/{settings.actuation}/"
                           f"{settings.timing}") if progress else None
    start = wallclock.perf_counter()
    for i in range(1, T):
        report = loop.step()
        strain[i] = loop.sim.strains
        reference[i] = loop.whole_reference(time[i])
        actuation[i] = loop.applied_actuation()
        positions[i] = loop.sim.positions
        iterations[i], residuals[i] = report.iterations, report.residual
        if bar is not None:
            bar.update(1)
    wall = wallclock.perf_counter() - start
    if bar is not None:
        bar.close()
    return RunResult(settings, loop.arm, time, strain, reference, actuation, positions,
                     iterations, residuals, wall)


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)
