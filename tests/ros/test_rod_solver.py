"""The rod solver's behaviour as a solver: typed failures, retries, load stepping, warm start and
Jacobian reuse, exact snapshots, input validation, the on-disk compile cache."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from arm_interface.description import ArmDescription, Environment, Material
from cosserat_sim.errors import InputError, SolverError, SolveStatus
from cosserat_sim.simulator import RodSimulator

HYDROGEL = Material(density=1300.0, youngs_modulus=0.6e6)
WATER = Environment(gravity=(0.0, -9.81, 0.0), fluid_density=1000.0,
                    drag_coefficients=(1.2, 1.2, 0.1))


def hydrogel_arm(**kw) -> ArmDescription:
    kw.setdefault("n_nodes", 40)
    return ArmDescription(name="hydrogel", length=0.045, base_radius=3e-3, tip_radius=0.5e-3,
                          material=HYDROGEL, environment=WATER, n_segments=8, dt=0.1, **kw)


def base_bending_stiffness(arm: ArmDescription) -> float:
    return arm.material.youngs_modulus * 0.25 * math.pi * arm.base_radius**4


def test_nan_load_raises_typed_error_naming_step_and_residual():
    sim = RodSimulator(hydrogel_arm())
    sim.step()
    sim.set_tip_load([float("nan"), 0.0, 0.0], [0.0, 0.0, 0.0])
    before = sim.positions
    with pytest.raises(SolverError) as info:
        sim.step()
    err = info.value
    print(f"\n[typed failure, NaN] {err}")
    assert err.step == 2 and err.time == pytest.approx(0.2)
    assert math.isnan(err.residual)
    assert err.status is SolveStatus.NOT_FINITE
    assert "tip load" in err.reason
    for word in ("step 2", "residual", "iterations"):
        assert word in str(err)
    # the state is untouched: nothing NaN was committed
    assert sim.step_index == 1
    np.testing.assert_array_equal(sim.positions, before)
    assert np.all(np.isfinite(sim.strains))


def test_impossible_load_exhausts_retries_and_raises():
    arm = hydrogel_arm()
    sim = RodSimulator(arm)
    EI = base_bending_stiffness(arm)
    sim.set_tip_load([0.0, -1e6 * EI / arm.length**2, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(SolverError) as info:
        sim.step()
    err = info.value
    print(f"\n[typed failure, huge load] {err}")
    assert err.step == 1
    # fresh-Jacobian LM from a linear and from the last warm start, then sub-steps dt/2, dt/4, dt/8
    assert err.retries >= 5
    assert err.residual > 1.0 and err.iterations > 0
    assert f"iterations = {err.iterations}" in str(err)
    assert sim.step_index == 0 and sim.time == 0.0


def test_nan_load_in_static_solve_raises():
    sim = RodSimulator(hydrogel_arm())
    n = sim.n_nodes
    force = np.zeros((n + 1, 3))
    force[5, 0] = np.inf
    sim.set_external_load(force, np.zeros((n + 1, 3)))
    with pytest.raises(SolverError, match="external load") as info:
        sim.solve_static()
    assert info.value.step == -1


def test_step_retry_recovers_when_iterations_run_out():
    arm = hydrogel_arm()
    EI = base_bending_stiffness(arm)
    reference = RodSimulator(arm)
    starved = RodSimulator(arm, max_iterations=2)
    for sim in (reference, starved):
        sim.set_tip_load([0.0, -0.5 * EI / arm.length**2, 0.0], [0.0, 0.0, 0.0])
    rep_ref = reference.step()
    rep = starved.step()
    print(f"\n[retry] default: {rep_ref}\n[retry] max_iterations=2: {rep}")
    assert rep_ref.retries == 0
    assert rep.status is SolveStatus.CONVERGED and rep.retries >= 1
    assert rep.residual <= starved.tolerance
    # a same-dt retry (the first two: the same scheme) reaches the same solution
    assert rep.retries <= 2
    dev = np.abs(starved.positions - reference.positions).max() / arm.length
    assert dev < 1e-8


def inextensible_elastica_tip(load: float) -> tuple[float, float]:
    """Independent reference: tip (deflection, axial position) / L of the inextensible elastica
    under a tip load perpendicular to the undeformed axis: theta'' = -load cos(theta),
    theta(0) = 0, theta'(1) = 0 (load = PL^2/EI, theta from the undeformed axis), followed by
    continuation in the load from the unloaded rod (the natural branch)."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import newton

    def end(k0: float, lam: float):
        return solve_ivp(lambda s, y: [y[1], -lam * math.cos(y[0]), math.sin(y[0]),
                                       math.cos(y[0])],
                         (0.0, 1.0), [0.0, k0, 0.0, 0.0], rtol=1e-12, atol=1e-13).y[:, -1]

    k0 = 0.0
    for lam in np.linspace(0.0, load, 41)[1:]:
        k0 = newton(lambda k: end(k, lam)[1], k0 if k0 > 0 else lam, tol=1e-13)
    e = end(k0, load)
    return float(e[2]), float(e[3])


def test_static_load_stepping_recovers_a_large_load():
    arm = ArmDescription(name="slender", length=1.0, base_radius=1e-3, tip_radius=1e-3,
                         material=Material(density=1000.0, youngs_modulus=1e9),
                         environment=Environment(gravity=(0.0, 0.0, 0.0)), n_nodes=40,
                         n_segments=8)
    EI = base_bending_stiffness(arm)
    sim = RodSimulator(arm, max_iterations=6)
    sim.set_tip_load([0.0, -20 * EI / arm.length**2, 0.0], [0.0, 0.0, 0.0])
    rep = sim.solve_static()
    tip = sim.positions[-1] / arm.length
    deflection, axial = inextensible_elastica_tip(20.0)
    print(f"\n[load stepping] PL^2/EI = 20: {rep}; tip/L = {tip.round(6)}; elastica reference "
          f"deflection {deflection:.6f}, axial {axial:.6f}")
    assert rep.status is SolveStatus.CONVERGED and rep.retries >= 1
    assert -tip[1] == pytest.approx(deflection, rel=1e-4)
    assert tip[2] == pytest.approx(axial, rel=1e-3)
    check, _ = inextensible_elastica_tip(1.0)
    assert check == pytest.approx(0.30172, abs=1e-5)  # the reference reproduces the table


def _rotating_load_run(fresh_jacobian: bool):
    arm = hydrogel_arm(n_nodes=40).replace(dt=0.01)
    sim = RodSimulator(arm)
    EI = base_bending_stiffness(arm)
    reports = []
    for i in range(200):  # a slowly rotating tip load: the solution changes every step
        phase = 2 * math.pi * i / 200
        load = 0.3 * EI / arm.length**2
        sim.set_tip_load([load * math.cos(phase), load * math.sin(phase), 0.0], [0.0, 0.0, 0.0])
        if fresh_jacobian:
            sim._jstate[0] = 0  # white-box: forget the Jacobian, as a plain Newton solver would
        reports.append(sim.step())
    assert all(r.residual <= sim.tolerance for r in reports)
    return sim, reports


def test_warm_start_and_jacobian_reuse_save_sweeps():
    runs = {}
    for fresh in (False, True):
        sim, reports = _rotating_load_run(fresh)
        runs[fresh] = (np.mean([r.sweeps for r in reports[5:]]),
                       np.mean([r.iterations for r in reports[5:]]), sim.positions)
    (s_reuse, i_reuse, p_reuse), (s_fresh, i_fresh, p_fresh) = runs[False], runs[True]
    print(f"\n[jacobian reuse] reused/Broyden: {s_reuse:.2f} sweeps, {i_reuse:.2f} iterations per "
          f"step; fresh FD Jacobian every step: {s_fresh:.2f} sweeps, {i_fresh:.2f} iterations")
    assert s_reuse < 0.7 * s_fresh
    # both are converged solutions of the same problem
    assert np.abs(p_reuse - p_fresh).max() < 1e-9


def test_snapshot_restore_is_exact():
    arm = hydrogel_arm()
    sim = RodSimulator(arm)
    offset = np.zeros((arm.n_nodes + 1, 6))
    offset[:, 3] = 1e-6
    sim.set_actuation(offset)
    for _ in range(3):
        sim.step()
    snap = sim.snapshot()
    first = []
    for _ in range(4):
        sim.step()
        first.append((sim.positions, sim.strains, sim.strain_rates, sim.velocities))
    sim.restore(snap)
    assert sim.step_index == 3 and sim.time == pytest.approx(0.3)
    for ref in first:
        sim.step()
        again = (sim.positions, sim.strains, sim.strain_rates, sim.velocities)
        for a, b in zip(ref, again):
            np.testing.assert_array_equal(a, b)


def test_bad_shapes_are_rejected_clearly():
    sim = RodSimulator(hydrogel_arm(n_nodes=10))
    with pytest.raises(InputError, match=r"\(11, 6\)"):
        sim.set_actuation(np.zeros((10, 6)))
    with pytest.raises(InputError, match="strain gain"):
        sim.set_actuation(np.zeros((11, 6)), np.zeros((11, 3)))
    with pytest.raises(InputError):
        sim.set_tip_load(np.zeros(2), np.zeros(3))
    with pytest.raises(InputError, match="actuation_profile"):
        RodSimulator(hydrogel_arm(), actuation_profile="smeared")
    with pytest.raises(InputError):
        RodSimulator(hydrogel_arm(), tolerance=0.0)


def test_cross_section_follows_the_plants_own_stretch():
    """A uniform bar under a tip tension P, no gravity: incompressible, A = A0/vz, so the static
    stretch solves E A0 (vz - 1)/vz = P, i.e. vz = 1/(1 - P/(E A0)) (the section thins as it
    stretches, which a constant A0 would miss: vz = 1 + P/(E A0))."""
    arm = ArmDescription(name="bar", length=0.045, base_radius=3e-3, tip_radius=3e-3,
                         material=HYDROGEL, environment=Environment(gravity=(0.0, 0.0, 0.0)),
                         n_nodes=16, n_segments=8)
    ea0 = arm.material.youngs_modulus * math.pi * arm.base_radius**2
    for strain in (0.05, 0.3):
        sim = RodSimulator(arm)
        load = ea0 * strain / (1.0 + strain)
        sim.set_tip_load((0.0, 0.0, load), (0.0, 0.0, 0.0))
        sim.solve_static()
        exact = 1.0 + strain
        np.testing.assert_allclose(sim.strains[1:, 2], exact, rtol=1e-9)
        np.testing.assert_allclose(sim.area_scale[1:], 1.0 / exact, rtol=1e-9)
        np.testing.assert_allclose(sim.positions[-1, 2], exact * arm.length, rtol=1e-9)
        assert abs(sim.strains[1, 2] - (1.0 + load / ea0)) > 0.2 * strain * strain / 2


def _mass_from_deformed_volume(sim: RodSimulator) -> float:
    """rho times the deformed volume A |v| ds (trapezoid over the nodes), independent of the
    kernel's mass bookkeeping: constant if and only if A/A0 = 1/|v| (incompressible)."""
    arm = sim.arm
    s = arm.arc_length(np.arange(arm.n_nodes + 1))
    stretch = np.linalg.norm(sim.strains[:, :3], axis=1)
    area = math.pi * arm.radius(s) ** 2 * sim.area_scale
    area[0], stretch[0] = math.pi * arm.base_radius**2, 1.0
    return float(arm.material.density * np.trapezoid(area * stretch, s))


@pytest.mark.parametrize("scenario", ["extension", "shear"])
def test_total_mass_is_conserved_through_a_whole_run(scenario):
    """The whole extension (vz 1 -> 0.5, 120 s) and shear (|v| up to 5.7, 12 s) runs: the
    plant's mass (rho A0 per reference length) and the mass of its deformed volume stay at m(0)
    to 1e-12 relative, while the sections change by up to 2x (extension) and 5.7x (shear)."""
    from soft_arm.experiment import ClosedLoop, RunSettings

    loop = ClosedLoop(RunSettings(scenario=scenario))
    m0 = loop.sim.total_mass
    v0 = _mass_from_deformed_volume(loop.sim)
    ds = loop.arm.ds
    rho = loop.arm.material.density
    exact = rho * math.pi * ds * sum(
        (lambda a, b: (a * a + a * b + b * b) / 3.0)(loop.arm.radius((j - 1) * ds),
                                                     loop.arm.radius(j * ds))
        for j in range(1, loop.arm.n_nodes + 1))
    assert m0 == pytest.approx(exact, rel=1e-13)
    drift, volume_drift, scales = 0.0, 0.0, []
    for _ in range(loop.n_steps):
        loop.step()
        drift = max(drift, abs(loop.sim.total_mass - m0) / m0)
        volume_drift = max(volume_drift, abs(_mass_from_deformed_volume(loop.sim) - v0) / v0)
        scales.append(loop.sim.area_scale[1:])
    scales = np.array(scales)
    print(f"\n[mass] {scenario}: A/A0 in {scales.min():.3f}..{scales.max():.3f}; mass drift "
          f"{drift:.1e}, deformed-volume mass drift {volume_drift:.1e}")
    assert scales.max() / scales.min() > 1.9
    assert drift <= 1e-12
    assert volume_drift <= 1e-12


_CACHE_PROBE = """
import numpy as np
from arm_interface.description import ArmDescription, Material
from cosserat_sim import kernel
from cosserat_sim.simulator import RodSimulator
arm = ArmDescription(name="probe", length=0.045, base_radius=3e-3, tip_radius=1e-3,
                     material=Material(1300.0, 0.6e6), n_nodes=8, n_segments=8)
RodSimulator(arm).step()
print(len(kernel.advance.stats.cache_hits), len(kernel.advance.stats.cache_misses))
"""


def test_kernel_is_cached_on_disk_across_processes():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _CACHE_PROBE], env=env, capture_output=True,
                             text=True, timeout=300, check=True)
        runs.append(tuple(int(x) for x in out.stdout.split()[-2:]))
    hits, misses = runs[1]
    print(f"\n[cache] second process: {hits} cache hits, {misses} misses")
    assert hits >= 1 and misses == 0
