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

import dataclasses
import json
import sys
import time as wallclock
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from arm_interface.config import load_arm
from arm_interface.description import ArmDescription
from cosserat_sim.actuators import ActuatorModel, ActuatorSettings
from cosserat_sim.sensors import SegmentMeasurement, SensorModel, SensorSettings
from cosserat_sim.simulator import RodSimulator
from reference_gen.scenarios import DEFAULT_RAMP_TIME, SCENARIOS, SegmentReference, get_scenario
from reference_gen.sources import KINDS as SOURCE_KINDS
from segment_controller.estimation import EstimatorSettings, SegmentEstimator
from segment_controller.law import (
    DEFAULT_GAINS,
    GAIN_PRESETS,
    LAW_BACKENDS,
    ControlGains,
    LawOptions,
    SegmentController,
)

from .metrics import default_settling_time, scored_metrics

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
    ramp_time: float | None = None  #: s of the reference's ramp-in; None: 2 s from rest, else 0
    # ---- hardware realism (issue 9, DESIGN.md 5b): all off by default ----------------------
    sensors: SensorSettings | None = None  #: sensor model between plant and controllers
    actuators: ActuatorSettings | None = None  #: actuator model between commands and plant
    estimator: EstimatorSettings | None = None  #: each controller's local estimator
    law_options: LawOptions | None = None  #: the controllers' actuator knowledge (lag, limits)
    #: how the controllers compute the bare sampled law (segment_controller.law.LAW_BACKENDS):
    #: the same floats either way; compiled is the faster, and this process has numba loaded
    #: for the plant already
    law_backend: str = "compiled"
    #: the true arm (preset or YAML; None: the controllers' arm) and scale factors on its E, tau
    #: (its damping time, resolved before E and rho are scaled) and rho. The controllers keep
    #: the nominal ``arm``.
    plant_arm: str | None = None
    plant_youngs_scale: float = 1.0
    plant_damping_scale: float = 1.0
    plant_density_scale: float = 1.0

    def validate(self) -> None:
        if self.scenario not in SOURCE_KINDS:
            raise ValueError(f"unknown scenario {self.scenario!r}; expected one of "
                             f"{SOURCE_KINDS}")
        if self.timing not in TIMINGS:
            raise ValueError(f"unknown timing {self.timing!r}; expected one of {TIMINGS}")
        if self.law_backend not in LAW_BACKENDS:
            raise ValueError(f"unknown law_backend {self.law_backend!r}; expected one of "
                             f"{LAW_BACKENDS}")
        if self.duration is not None and not self.duration > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration}")
        if self.initial not in INITIAL_CONDITIONS:
            raise ValueError(f"unknown initial condition {self.initial!r}; expected one of "
                             f"{INITIAL_CONDITIONS}")
        if self.settling_time is not None and not self.settling_time >= 0:
            raise ValueError(f"settling_time must be >= 0 s, got {self.settling_time}")
        if self.ramp_time is not None and not self.ramp_time >= 0:
            raise ValueError(f"ramp_time must be >= 0 s, got {self.ramp_time}")
        for name in ("plant_youngs_scale", "plant_damping_scale", "plant_density_scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        realism = (self.sensors, self.actuators, self.estimator, self.law_options)
        if self.timing == "implicit" and any(x is not None for x in realism):
            raise ValueError("sensors, actuators, estimator and law_options need sampled timing")
        needs_estimator = self.sensors is not None and (
            not self.sensors.publish_rates or self.sensors.sensed_nodes_per_segment is not None)
        if needs_estimator and self.estimator is None:
            raise ValueError("sensors without rates or with sparse sensing need an estimator")

    @property
    def mismatched(self) -> bool:
        """True when the plant's arm differs from the controllers'."""
        return (self.plant_arm is not None or self.plant_youngs_scale != 1.0
                or self.plant_damping_scale != 1.0 or self.plant_density_scale != 1.0)

    @property
    def resolved_ramp_time(self) -> float:
        """s of the ramp-in the reference node publishes (DEFAULT_RAMP_TIME from rest)."""
        if self.ramp_time is not None:
            return float(self.ramp_time)
        return DEFAULT_RAMP_TIME if self.initial == "rest" else 0.0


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
    quaternions: np.ndarray | None = None  #: (T, N+1, 4) (w, x, y, z), local -> global
    mass: np.ndarray | None = None  #: (T,) total mass of the plant, kg
    scenario: object = None  #: the reference_gen Scenario (for the reference backbone)

    @property
    def settling_time(self) -> float:
        """s skipped by the scored metrics (settings.settling_time or the default)."""
        if self.settings.settling_time is not None:
            return float(self.settings.settling_time)
        return default_settling_time(float(self.time[-1]), self.settings.initial)

    def metrics(self) -> dict:
        """metrics.json content (DESIGN.md section 5): the paper's NRMSE per component and node
        after the settling time, and over the whole run; the shape errors; the off-axis RMS; the
        mass drift; settings; solver statistics."""
        return run_metrics(self)

    def save(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        extra = {} if self.quaternions is None else {"quaternions": self.quaternions}
        if self.mass is not None:
            extra["mass"] = self.mass
        np.savez_compressed(out_dir / "timeseries.npz", time=self.time, strain=self.strain,
                            reference=self.reference, actuation=self.actuation,
                            positions=self.positions, iterations=self.iterations,
                            residuals=self.residuals, **extra)
        (out_dir / "metrics.json").write_text(json.dumps(self.metrics(), indent=2))


def run_metrics(result: "RunResult") -> dict:
    """metrics.json of an in-process run (RunResult.metrics)."""
    m = scored_metrics(result.time, result.strain, result.reference, result.positions,
                       result.quaternions, result.mass, result.arm, result.scenario,
                       result.settling_time)
    it = result.iterations[1:]
    settings = settings_dict(result.settings, result.arm)
    settings["settling_time_s"] = result.settling_time
    m.update({
            "settings": settings,
            "solver": {
                "steps": int(it.size),
                "mean_iterations": float(it.mean()) if it.size else 0.0,
                "max_iterations": int(it.max()) if it.size else 0,
                "max_residual": float(result.residuals[1:].max()) if it.size else 0.0,
            },
            "wall_time_s": result.wall_time,
            "steps_per_s": float(it.size / result.wall_time) if result.wall_time > 0 else None,
    })
    return m


def settings_dict(settings: RunSettings, arm: ArmDescription) -> dict:
    d = asdict(settings)
    d.update(n_nodes=arm.n_nodes, dt=arm.dt, arm_name=arm.name,
             damping_time_s=arm.resolved_damping_time, ramp_time_s=settings.resolved_ramp_time)
    return d


def nominal_arm(settings: RunSettings) -> ArmDescription:
    """The controllers' arm of a run (preset or YAML, with its N, dt and actuation model): the
    arm a reference source for ClosedLoop is built on."""
    base = load_arm(settings.arm, actuation_model=settings.actuation)
    if settings.n_nodes is not None:
        base = base.replace(n_nodes=settings.n_nodes)
    if settings.dt is not None:
        base = base.replace(dt=settings.dt)
    return base


class ClosedLoop:
    """The in-process closed loop, one step at a time (also the reference for the distributed run).

    reference: a reference_gen.sources.ReferenceSource built on nominal_arm(settings) (a
    trajectory, goals); None: the paper scenario ``settings.scenario``.
    """

    def __init__(self, settings: RunSettings, reference=None):
        settings.validate()
        overrides = {"actuation_model": settings.actuation}
        base = nominal_arm(settings)
        if reference is not None:
            if (reference.arm.n_nodes, reference.arm.dt) != (base.n_nodes, base.dt):
                raise ValueError(f"the reference is on N = {reference.arm.n_nodes}, dt = "
                                 f"{reference.arm.dt} s; the run on N = {base.n_nodes}, dt = "
                                 f"{base.dt} s")
            #: what the controllers track and what the run is scored against
            self.scenario = reference
        elif settings.scenario not in SCENARIOS:
            raise ValueError(f"a {settings.scenario!r} run needs its reference source")
        else:
            kwargs = {"ramp_time": settings.resolved_ramp_time}
            if settings.amplitude_scale is not None:
                kwargs["amplitude_scale"] = settings.amplitude_scale
            # what the controllers track (ramped in) and what the run is scored against
            self.scenario = get_scenario(settings.scenario, base, **kwargs)
        self.scored_scenario = self.scenario.without_ramp()
        self.arm: ArmDescription = self.scenario.arm
        self.settings = settings
        self.duration = (settings.duration if settings.duration is not None
                         else self.scenario.duration)
        self.n_steps = int(round(self.duration / self.arm.dt))
        self.plant_arm: ArmDescription = self._plant_arm(settings, overrides) \
            if settings.mismatched else self.arm
        self.sim = RodSimulator(self.plant_arm)
        self.controllers = [SegmentController(self.arm.segment(k), settings.gains, settings.timing,
                                              options=settings.law_options,
                                              law_backend=settings.law_backend)
                            for k in range(1, self.arm.n_segments + 1)]
        self.sensors = None if settings.sensors is None else SensorModel(
            settings.sensors, [c.nodes for c in self.controllers])
        self.actuators = None if settings.actuators is None else ActuatorModel(
            settings.actuators, self.arm.dt, self.arm.n_nodes + 1)
        self.estimators = None if settings.estimator is None else [
            SegmentEstimator(self.arm.segment(k), settings.estimator)
            for k in range(1, self.arm.n_segments + 1)]
        self._last_measurement: list = [None] * self.arm.n_segments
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
        # the reference is a known trajectory (the reference node publishes it ahead, too):
        # tabulated once at every sample time t_i = i dt, i = 0..n_steps + 1, nodes 0..N
        times = np.arange(self.n_steps + 2) * self.arm.dt
        self._nodes_tuple = tuple(range(self.arm.n_nodes + 1))
        self._table = self.scenario.evaluate(times, self.all_nodes)
        self._table_area = 1.0 / np.linalg.norm(self._table[0][..., :3], axis=-1)
        self._scored_table = self.scored_scenario.evaluate(times, self.all_nodes)[0]
        for a in (*self._table, self._table_area, self._scored_table):
            a.setflags(write=False)
        self._slices = [(c.nodes, slice(c.nodes[0], c.nodes[-1] + 1)) for c in self.controllers]
        for estimator, (_, rows) in zip(self.estimators or (), self._slices):
            # the whole reference is known ahead (the reference node publishes it at start-up)
            estimator.widen_reference_range(self._table[0][:, rows])
        self._ref_now = self._segment_references(0)
        for ctl, ref in zip(self.controllers, self._ref_now):
            # the reference history starts at rest on t_0 (the controllers know nothing earlier)
            ctl.reset(ref)
        if settings.initial == "reference":
            self._start_on_reference()
            if self.actuators is not None:
                # the actuators already hold the arm on the reference
                held = self.offset - self.strain_gain * self.sim.strains
                self.actuators.output[:] = held
                for ctl in self.controllers:
                    ctl.set_actuator_estimate(held[np.asarray(ctl.nodes)])
        else:
            self._start_at_rest()

    def _plant_arm(self, settings: RunSettings, overrides: dict) -> ArmDescription:
        """The true arm: plant_arm (or the nominal), shaped by the scenario as the nominal is
        (shear: uniform), with the same discretization, and E, tau, rho scaled."""
        base = load_arm(settings.plant_arm or settings.arm, **overrides)
        base = base.replace(n_nodes=self.arm.n_nodes, dt=self.arm.dt)
        shaped = get_scenario(settings.scenario, base).arm if settings.scenario in SCENARIOS \
            else base
        material = dataclasses.replace(
            shaped.material, youngs_modulus=shaped.material.youngs_modulus
            * settings.plant_youngs_scale, density=shaped.material.density
            * settings.plant_density_scale)
        return shaped.replace(material=material, damping_time=shaped.resolved_damping_time
                              * settings.plant_damping_scale)

    def _start_at_rest(self) -> None:
        """Initial condition as hardware starts: zero actuation, the arm at rest in its passive
        static equilibrium (its own weight, buoyancy)."""
        self.sim.set_actuation(self.offset, self.strain_gain, self.rate_gain)
        self.sim.solve_static()

    def _start_on_reference(self, max_rounds: int = 50) -> None:
        """The paper's initial condition (in-process only): the arm at rest, held on the reference
        of t_0 by an implicit hold law of every controller's gains (a failed segment holds
        nothing). The plant's sections follow its own stretch, so hold and sections are iterated
        to a fixed point (the sections from the equilibrium's stretch, the hold from those)."""
        for _ in range(max_rounds):
            before = self.sim.area_scale
            strain = self.sim.strains
            for k, (ctl, ref) in enumerate(zip(self.controllers, self._ref_now), start=1):
                rows = np.asarray(ctl.nodes)
                if k == self.settings.fail_segment:
                    self.offset[rows], self.strain_gain[rows], self.rate_gain[rows] = 0.0, 0.0, 0.0
                    continue
                held = SegmentReference(ref.t, ref.nodes, ref.strain, ref.strain_rate,
                                        ref.strain_accel,
                                        SegmentController.measured_area_scale(strain[rows]))
                holder = SegmentController(self.arm.segment(k), self.settings.gains, "implicit")
                holder.reset(held)
                a, p, d = holder.affine_law(held)
                self.offset[rows], self.strain_gain[rows], self.rate_gain[rows] = a, p, d
            self.sim.set_actuation(self.offset, self.strain_gain, self.rate_gain)
            self.sim.solve_static()
            if np.max(np.abs(self.sim.area_scale - before)) < 1e-13:
                break

    def time_of(self, i: int) -> float:
        return i * self.arm.dt

    def _segment_references(self, i: int) -> list:
        """Each controller's own slice of the reference at t_i (tabulated rows, no copies)."""
        strain, rate, accel = (a[i] for a in self._table)
        area, t = self._table_area[i], self.time_of(i)
        return [SegmentReference._trusted(t, nodes, strain[rows], rate[rows], accel[rows],
                                          area[rows]) for nodes, rows in self._slices]

    def step(self):
        """Advance t_i -> t_{i+1}; returns the solver's StepReport."""
        i = self.step_index
        strain, rate = self.sim.strains, self.sim.strain_rates
        ref_next = self._segment_references(i + 1)
        if self.sensors is not None or self.estimators is not None:
            return self._step_realistic(strain, rate, ref_next)
        implicit = self.settings.timing == "implicit"
        for k, (ctl, (_, rows)) in enumerate(zip(self.controllers, self._slices), start=1):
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
            self._set_sampled_actuation()
        return self._advance(ref_next)

    def _set_sampled_actuation(self) -> None:
        if self.actuators is None:
            self.sim.set_actuation(self.offset)
        else:
            self.sim.set_actuation(self.actuators.step(self.offset))

    def _advance(self, ref_next):
        report = self.sim.step()
        self._ref_now = ref_next
        self.step_index += 1
        return report

    def _step_realistic(self, strain, rate, ref_next):
        """Sampled step through the sensor model and each controller's estimator: controller k
        sees only its own segment's measurement (or a gap), never the plant's state."""
        t_now = self.time_of(self.step_index)
        measured = (self.sensors.measure(t_now, strain, rate) if self.sensors is not None else
                    [_ideal_measurement(t_now, k, c.nodes, strain, rate)
                     for k, c in enumerate(self.controllers, start=1)])
        for k, ctl in enumerate(self.controllers, start=1):
            rows = np.asarray(ctl.nodes)
            if k == self.settings.fail_segment:
                self.offset[rows] = 0.0
                continue
            m, ref = measured[k - 1], self._ref_now[k - 1]
            if self.estimators is not None:
                x, xt = self.estimators[k - 1].update(m, ref.strain, ctl.law_rate(ref))
                ctl.set_feedback_scale(self.estimators[k - 1].feedback_scale)
            else:
                # no estimator (full sensing with rates): a gap holds the last sample
                m = m if m is not None else self._last_measurement[k - 1]
                if m is None:
                    continue
                self._last_measurement[k - 1] = m
                x, xt = m.strain, m.rate
            self.offset[rows] = ctl.command(
                x, xt, ref, ref_next[k - 1], integrate=measured[k - 1] is not None,
                adaptation_error=None if self.estimators is None
                else self.estimators[k - 1].adaptation_error)
        self._set_sampled_actuation()
        return self._advance(ref_next)

    def applied_actuation(self) -> np.ndarray:
        """(N+1, 6) actuation in effect over the last step (implicit: evaluated at the solution)."""
        if self.settings.timing == "implicit":
            return (self.offset - self.strain_gain * self.sim.strains
                    - self.rate_gain * self.sim.strain_rates)
        if self.actuators is not None:
            return self.actuators.output.copy()
        return self.offset.copy()

    def whole_reference(self, t: float) -> np.ndarray:
        """(N+1, 6) the paper's reference at t (s), nodes 0..N: what the run is scored against."""
        i = int(round(t / self.arm.dt))
        if 0 <= i < len(self._scored_table) and abs(t - self.time_of(i)) <= 1e-9 * self.arm.dt:
            return self._scored_table[i]
        return self.scored_scenario.reference(t, self.all_nodes).strain


def _ideal_measurement(t: float, segment: int, nodes, strain, rate) -> SegmentMeasurement:
    rows = list(nodes)
    return SegmentMeasurement(t, segment, tuple((j, j) for j in rows), strain[rows], rate[rows])


def run(settings: RunSettings, progress: bool = False, reference=None) -> RunResult:
    """Run one closed-loop experiment in-process (reference: as ClosedLoop's)."""
    loop = ClosedLoop(settings, reference)
    n, T = loop.arm.n_nodes, loop.n_steps + 1
    time = np.arange(T) * loop.arm.dt
    strain = np.zeros((T, n + 1, 6))
    reference = np.zeros((T, n + 1, 6))
    actuation = np.zeros((T, n + 1, 6))
    positions = np.zeros((T, n + 1, 3))
    quaternions = np.zeros((T, n + 1, 4))
    mass = np.zeros(T)
    iterations = np.zeros(T, dtype=int)
    residuals = np.zeros(T)
    strain[0], reference[0], positions[0] = (loop.sim.strains, loop.whole_reference(0.0),
                                             loop.sim.positions)
    quaternions[0], mass[0] = loop.sim.quaternions, loop.sim.total_mass
    bar = _progress(T - 1, f"{settings.scenario}/{loop.arm.name}/{settings.actuation}/"
                           f"{settings.timing}") if progress else None
    start = wallclock.perf_counter()
    for i in range(1, T):
        report = loop.step()
        strain[i] = loop.sim.strains
        reference[i] = loop.whole_reference(time[i])
        actuation[i] = loop.applied_actuation()
        positions[i] = loop.sim.positions
        quaternions[i], mass[i] = loop.sim.quaternions, loop.sim.total_mass
        iterations[i], residuals[i] = report.iterations, report.residual
        if bar is not None:
            bar.update(1)
    wall = wallclock.perf_counter() - start
    if bar is not None:
        bar.close()
    return RunResult(settings, loop.arm, time, strain, reference, actuation, positions,
                     iterations, residuals, wall, quaternions, mass, loop.scored_scenario)


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)
