"""Benchmark figures of the rod core (`soft-arm bench`): wall time per RodSimulator.step(), with
the mean shooting iterations and RK4 sweeps per step beside each figure. No pass/fail.

Goals (DESIGN.md section 2): Till's cantilever <= 60 us/step (his C++ code: ~59 us on this
machine kind), the hydrogel arm (N = 80) <= 150 us/step, cost linear in N.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from typing import Callable, Sequence

import numpy as np

from arm_interface.description import ArmDescription, Environment, Material, section_properties

from .kernel_sweep import sweep
from .simulator import RodSimulator

#: Kelvin-Voigt damping time of the Till cantilever benchmark (s): B = tau K. Till's example
#: damps with fixed Bse/Bbt matrices; a small tau (damping ratio ~0.06 on the first mode) keeps
#: the released rod ringing for seconds, the hard case for a warm-started solver.
TILL_DAMPING_TIME = 0.01


def till_cantilever(n_nodes: int = 40) -> ArmDescription:
    """Steel rod of Till, Aloi & Rucker's example: released straight under gravity with a 20 g
    tip mass (gravity perpendicular to the rod)."""
    return ArmDescription(name="till_cantilever", length=0.5, base_radius=1e-3, tip_radius=1e-3,
                          material=Material(density=8000.0, youngs_modulus=200e9,
                                            poisson_ratio=0.3),
                          environment=Environment(gravity=(0.0, -9.81, 0.0)), n_nodes=n_nodes,
                          n_segments=8, dt=0.002, bdf_alpha=-0.2,
                          damping_time=TILL_DAMPING_TIME, tip_mass=0.02)


def hydrogel(n_nodes: int = 80) -> ArmDescription:
    """The paper's hydrogel arm (Table I), underwater, gravity perpendicular."""
    return ArmDescription(name="hydrogel", length=0.045, base_radius=3e-3, tip_radius=0.5e-3,
                          material=Material(density=1300.0, youngs_modulus=0.6e6),
                          environment=Environment(gravity=(0.0, -9.81, 0.0), fluid_density=1000.0,
                                                  drag_coefficients=(1.2, 1.2, 0.1)),
                          n_nodes=n_nodes, n_segments=8, dt=0.1)


def _bending_stiffness_at_nodes(sim: RodSimulator) -> np.ndarray:
    arm = sim.arm
    s = arm.arc_length(np.arange(arm.n_nodes + 1))
    return section_properties(arm.material, arm.radius(s),
                              sim.damping_time).bending_torsion_stiffness


def _timed(sim: RodSimulator, n_steps: int,
           before_step: Callable[[RodSimulator, int], None] | None = None,
           repeats: int = 3) -> dict:
    """Run n_steps from the simulator's current state, ``repeats`` times (restoring the state in
    between); the best wall and CPU times are reported (the machine is shared)."""
    start = sim.snapshot()
    best_wall = best_cpu = math.inf
    for _ in range(repeats):
        sim.restore(start)
        iterations = sweeps = retries = 0
        c0 = time.process_time()
        t0 = time.perf_counter()
        for i in range(n_steps):
            if before_step is not None:
                before_step(sim, i)
            rep = sim.step()
            iterations += rep.iterations
            sweeps += rep.sweeps
            retries += rep.retries
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return {"us_per_step": 1e6 * best_wall / n_steps, "cpu_us_per_step": 1e6 * best_cpu / n_steps,
            "mean_iterations": iterations / n_steps, "mean_sweeps": sweeps / n_steps,
            "retries": retries, "steps": n_steps, "n_nodes": sim.n_nodes,
            "us_per_sweep": _sweep_us(sim)}


def _warm_up() -> None:
    """Load (or compile) the kernels so no figure includes compilation."""
    sim = RodSimulator(hydrogel(8))
    sim.step()
    sim.solve_static()


def _sweep_us(sim: RodSimulator, n_calls: int = 300) -> float:
    """Best-of-5 wall time of one RK4 sweep (4 N stage evaluations) at the current state."""
    res = np.zeros(6)
    z = sim._z.copy()
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n_calls):
            sweep(z, sim._sd, sim._prm, sim._n, True, sim._xs, sim._ys, sim._work, res)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / n_calls


def machine_info() -> dict:
    """The machine a figure was measured on: processor (or architecture) and Python version.
    Kept out of the figures themselves, so a caller merging them into a larger set of figures
    (`soft-arm bench`) keeps its own ``machine`` entry."""
    return {"cpu": platform.processor() or platform.machine(), "python": sys.version.split()[0]}


def run_core_benchmarks(json_path: str | None = None, *, quick: bool = False,
                        till_steps: int | None = None, hydrogel_steps: int | None = None,
                        scaling_steps: int | None = None,
                        scaling_nodes: Sequence[int] = (40, 80, 160, 320, 640)) -> dict:
    """Run the rod-core benchmarks; returns (and optionally writes as JSON) the figures.

    Defaults: Till's cantilever 12,500 steps, the hydrogel runs 1200 steps (120 s), 300 steps
    per scaling point; quick: 1000 / 200 / 50 (a smoke run, figures less settled). The returned
    dict holds figures only; the file at ``json_path`` adds ``machine`` (:func:`machine_info`)."""
    till_steps = till_steps or (1000 if quick else 12500)
    hydrogel_steps = hydrogel_steps or (200 if quick else 1200)
    scaling_steps = scaling_steps or (50 if quick else 300)
    _warm_up()
    out: dict = {}

    sim = RodSimulator(till_cantilever())
    r = _timed(sim, till_steps)
    r["damping_time_s"] = TILL_DAMPING_TIME
    r["tip_final_m"] = sim.positions[-1].tolist()
    out["till_cantilever"] = r
    out["till_cantilever_us_per_step"] = r["us_per_step"]

    sim = RodSimulator(hydrogel())
    r = _timed(sim, hydrogel_steps)
    out["hydrogel_passive"] = r
    out["hydrogel_passive_us_per_step"] = r["us_per_step"]

    sim = RodSimulator(hydrogel())
    kbt = _bending_stiffness_at_nodes(sim)
    u_target = np.array([20.0, -10.0, 0.0])  # 1/m, held from t = 0
    offset = np.zeros((sim.n_nodes + 1, 6))
    offset[:, 3:] = kbt * u_target
    sim.set_actuation(offset)
    r = _timed(sim, hydrogel_steps)
    out["hydrogel_active"] = r
    out["hydrogel_active_us_per_step"] = r["us_per_step"]

    # time-varying active stress as in the paper's bending scenario (a command every step)
    sim = RodSimulator(hydrogel())
    kbt = _bending_stiffness_at_nodes(sim)
    arm = sim.arm
    s = arm.arc_length(np.arange(arm.n_nodes + 1)) / arm.length
    first_half = np.arange(arm.n_nodes + 1) <= arm.n_nodes // 2
    lever = np.where(first_half, s, s - 1.0)
    omega = 2 * math.pi / 120.0

    def bending(sim_: RodSimulator, i: int) -> None:
        t = (i + 1) * arm.dt
        u = np.zeros((arm.n_nodes + 1, 3))
        u[:, 0] = 30.0 * lever * math.sin(omega * t)
        u[:, 1] = 40.0 * lever * math.cos(omega * t)
        off = np.zeros((arm.n_nodes + 1, 6))
        off[:, 3:] = kbt * u
        sim_.set_actuation(off)

    r = _timed(sim, hydrogel_steps, bending)
    out["hydrogel_bending_command"] = r
    out["hydrogel_bending_command_us_per_step"] = r["us_per_step"]

    scaling = {}
    details = {}
    for n in scaling_nodes:
        sim = RodSimulator(hydrogel(n))
        r = _timed(sim, scaling_steps)
        scaling[str(n)] = r["us_per_step"]
        details[str(n)] = r
    out["scaling_us_per_step"] = scaling
    out["scaling"] = details
    ns = np.array([int(k) for k in scaling])
    us = np.array(list(scaling.values()))
    out["scaling_fitted_exponent"] = float(np.polyfit(np.log(ns), np.log(us), 1)[0])
    sw = np.array([details[k]["us_per_sweep"] for k in scaling])
    out["sweep_fitted_exponent"] = float(np.polyfit(np.log(ns), np.log(sw), 1)[0])
    if json_path:
        with open(json_path, "w", encoding="utf-8") as f:
            json.dump({"machine": machine_info(), **out}, f, indent=2)
    return out


def _print(out: dict) -> None:
    def line(name: str, r: dict) -> None:
        print(f"  {name:<26s} {r['us_per_step']:8.1f} us/step (cpu {r['cpu_us_per_step']:7.1f})"
              f"  N = {r['n_nodes']:<4d} "
              f"iterations {r['mean_iterations']:.2f}  sweeps {r['mean_sweeps']:.2f}  "
              f"retries {r['retries']}  sweep {r['us_per_sweep']:.1f} us  ({r['steps']} steps)")

    print("rod core benchmarks: best-of-3 wall time per RodSimulator.step(), process CPU time "
          "beside it\n(goals: Till <= 60 us/step, hydrogel <= 150 us/step, linear in N)")
    line("till_cantilever", out["till_cantilever"])
    line("hydrogel_passive", out["hydrogel_passive"])
    line("hydrogel_active", out["hydrogel_active"])
    line("hydrogel_bending_command", out["hydrogel_bending_command"])
    print("  scaling (hydrogel, passive):")
    for n, r in out["scaling"].items():
        line(f"  N = {n}", r)
    print(f"  fitted exponents: us/step ~ N^{out['scaling_fitted_exponent']:.2f}, "
          f"us/sweep ~ N^{out['sweep_fitted_exponent']:.2f}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=None, help="write the figures to this JSON file")
    parser.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    args = parser.parse_args(argv)
    out = run_core_benchmarks(args.json, quick=args.quick)
    _print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
