"""Static validation of the Cosserat rod core against analytic results (DESIGN.md section 2,
"Validation references"). Run with -s to see the measured errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from arm_interface.description import ArmDescription, Environment, Material, section_properties
from cosserat_sim.simulator import RodSimulator, SolveStatus

NO_GRAVITY = Environment(gravity=(0.0, 0.0, 0.0))
HYDROGEL = Material(density=1300.0, youngs_modulus=0.6e6)


def uniform_arm(length: float, radius: float, n_nodes: int, material: Material = HYDROGEL,
                environment: Environment = NO_GRAVITY, **kw) -> ArmDescription:
    return ArmDescription(name="uniform", length=length, base_radius=radius, tip_radius=radius,
                          material=material, environment=environment, n_nodes=n_nodes,
                          n_segments=1, **kw)


def bending_stiffness(arm: ArmDescription) -> float:
    return arm.material.youngs_modulus * 0.25 * math.pi * arm.base_radius**4


def test_small_tip_load_matches_timoshenko():
    # stubby hydrogel-size arm (L/r = 15): the shear term is 0.75 % of the deflection
    arm = uniform_arm(0.045, 3e-3, 40)
    L, r = arm.length, arm.base_radius
    EI = bending_stiffness(arm)
    aGA = arm.material.shear_coefficient * arm.material.shear_modulus * math.pi * r**2
    P = 1e-3 * EI / L**2  # PL^2/EI = 1e-3: geometric nonlinearity ~1e-7
    sim = RodSimulator(arm)
    sim.set_tip_load([0.0, -P, 0.0], [0.0, 0.0, 0.0])
    rep = sim.solve_static()
    assert rep.status is SolveStatus.CONVERGED
    expected = P * L**3 / (3 * EI) + P * L / aGA
    measured = -sim.positions[-1, 1]
    err = abs(measured - expected) / expected
    bernoulli_only = abs(measured - P * L**3 / (3 * EI)) / expected
    print(f"\n[timoshenko] tip deflection {measured:.6e} m, expected {expected:.6e} m, "
          f"rel. error {err:.2e} (Euler-Bernoulli alone would be off by {bernoulli_only:.2e})")
    assert err < 1e-3
    assert bernoulli_only > 5e-3  # the test does see the shear term


@pytest.mark.parametrize("load, deflection", [(1.0, 0.30172), (2.0, 0.49346), (5.0, 0.71379)])
def test_elastica_tip_load(load, deflection):
    arm = uniform_arm(1.0, 1e-3, 40, material=Material(density=1000.0, youngs_modulus=1e9))
    L = arm.length
    EI = bending_stiffness(arm)
    sim = RodSimulator(arm)
    sim.set_tip_load([0.0, -load * EI / L**2, 0.0], [0.0, 0.0, 0.0])
    rep = sim.solve_static()
    assert rep.status is SolveStatus.CONVERGED
    tip = sim.positions[-1]
    err = abs(-tip[1] / L - deflection) / deflection
    print(f"\n[elastica PL^2/EI={load:g}] vertical tip deflection {-tip[1] / L:.6f} L "
          f"(ref {deflection}), rel. error {err:.2e}; solve: {rep.iterations} it, "
          f"{rep.sweeps} sweeps, {rep.retries} load-stepping retries")
    assert err < 1e-4
    if load == 1.0:
        shortening = 1.0 - tip[2] / L
        tangent = sim.rotations[-1][:, 2]
        angle = math.atan2(-tangent[1], tangent[2])
        err_s = abs(shortening - 0.05643) / 0.05643
        err_a = abs(angle - 0.46135) / 0.46135
        print(f"[elastica PL^2/EI=1] shortening {shortening:.6f} L (ref 0.05643, rel. error "
              f"{err_s:.2e}); tip angle {angle:.6f} rad (ref 0.46135, rel. error {err_a:.2e})")
        assert err_s < 1e-4
        assert err_a < 1e-4


def test_pure_end_moment_gives_circular_arc():
    arm = uniform_arm(0.045, 3e-3, 40)
    L = arm.length
    EI = bending_stiffness(arm)
    kappa = 1.5 / L  # bends the arm through 1.5 rad
    sim = RodSimulator(arm)
    sim.set_tip_load([0.0, 0.0, 0.0], [kappa * EI, 0.0, 0.0])
    sim.solve_static()
    s = arm.arc_length(np.arange(arm.n_nodes + 1))
    arc = np.stack([0 * s, -(1 - np.cos(kappa * s)) / kappa, np.sin(kappa * s) / kappa], axis=1)
    err = np.abs(sim.positions - arc).max() / L
    err_u = np.abs(sim.strains[:, 3] - kappa).max() / kappa
    print(f"\n[pure moment] max position error {err:.2e} L, curvature rel. error {err_u:.2e}")
    assert err < 1e-8
    assert err_u < 1e-9
    assert np.abs(sim.strains[:, [0, 1, 2, 4, 5]] - [0, 0, 1, 0, 0]).max() < 1e-9


def test_space_convergence_order_is_four():
    # tapered arm in gravity, 3D tip force and twisting moment: large deflection
    arm = ArmDescription(name="tapered", length=0.045, base_radius=3e-3, tip_radius=1e-3,
                         material=HYDROGEL, environment=Environment(gravity=(0.0, -9.81, 0.0)),
                         n_segments=1, damping_time=0.0)

    def tip(n_nodes: int) -> np.ndarray:
        sim = RodSimulator(arm.replace(n_nodes=n_nodes))
        sim.set_tip_load([2e-3, -3e-3, 0.0], [0.0, 0.0, 1e-5])
        sim.solve_static()
        return sim.positions[-1]

    reference = tip(512)
    assert -reference[1] > 0.15 * arm.length  # genuinely nonlinear
    ns = np.array([8, 16, 32, 64])
    errors = np.array([np.linalg.norm(tip(n) - reference) / arm.length for n in ns])
    order = -np.polyfit(np.log(ns), np.log(errors), 1)[0]
    print(f"\n[space order] N = {ns.tolist()}: tip errors/L = "
          f"{', '.join(f'{e:.2e}' for e in errors)}; fitted order {order:.3f}")
    assert 3.6 <= order <= 4.6


def test_constant_active_stress_settles_to_target_strain():
    arm = ArmDescription(name="hydrogel", length=0.045, base_radius=3e-3, tip_radius=0.5e-3,
                         material=HYDROGEL, environment=NO_GRAVITY, n_nodes=40, n_segments=8,
                         dt=0.1)
    sim = RodSimulator(arm)
    n = arm.n_nodes
    s = arm.arc_length(np.arange(n + 1))
    props = section_properties(arm.material, arm.radius(s), sim.damping_time)
    u_target = np.array([20.0, -10.0, 5.0])  # 1/m
    v_target = np.array([0.0, 0.0, 1.0])
    sigma = np.zeros((n + 1, 6))
    sigma[:, 3:] = props.bending_torsion_stiffness * u_target
    sim.set_actuation(sigma)
    for _ in range(100):  # 10 s = 45 damping times
        rep = sim.step()
        assert rep.status is SolveStatus.CONVERGED
    # stage points between nodes see other section stiffness; the nodes (1..N) are exact
    err = np.abs(sim.strains[1:, 3:] - u_target).max() / np.abs(u_target).max()
    err_v = np.abs(sim.strains[1:, :3] - v_target).max()
    rate = np.abs(sim.strain_rates[1:]).max()
    print(f"\n[active stress] max |u - u_target|/|u_target| = {err:.2e}, max |v - v*| = "
          f"{err_v:.2e}, max strain rate {rate:.2e} after {sim.time:.1f} s")
    # solver tolerance: base-scaled moment residual tol * EI_base / L, felt at the thin tip
    ei = props.bending_torsion_stiffness[:, 0]
    bound = sim.tolerance * ei[0] / arm.length / ei[-1] / np.abs(u_target).max()
    print(f"[active stress] tolerance-implied bound on the relative strain error {bound:.1e}")
    assert err < bound
    assert err_v < 1e-10
    assert np.abs(sim.internal_force).max() < 1e-9 * props.shear_extension_stiffness.max()
    sim.solve_static()
    err_static = np.abs(sim.strains[1:, 3:] - u_target).max() / np.abs(u_target).max()
    print(f"[active stress] static solve: max |u - u_target|/|u_target| = {err_static:.2e}")
    assert err_static < bound


def test_implicit_affine_actuation_satisfies_law_at_nodes():
    arm = ArmDescription(name="hydrogel", length=0.045, base_radius=3e-3, tip_radius=0.5e-3,
                         material=HYDROGEL,
                         environment=Environment(gravity=(0.0, -9.81, 0.0), fluid_density=1000.0,
                                                 drag_coefficients=(1.2, 1.2, 0.1)),
                         n_nodes=40, n_segments=8, dt=0.05)
    sim = RodSimulator(arm)
    n = arm.n_nodes
    s = arm.arc_length(np.arange(n + 1))
    props = section_properties(arm.material, arm.radius(s), sim.damping_time)
    stiff = np.hstack([props.shear_extension_stiffness, props.bending_torsion_stiffness])
    damp = np.hstack([props.shear_extension_damping, props.bending_torsion_damping])
    xstar = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    target = np.array([0.0, 0.0, 1.0, 15.0, 0.0, 3.0])
    gain_p, gain_d = 1.0 * stiff, 0.5 * damp
    strain_gain, rate_gain = gain_p, gain_d
    offset = stiff * (target - xstar) + gain_p * target
    sim.set_actuation(offset, strain_gain, rate_gain)
    worst = 0.0
    for _ in range(8):
        # the sections in force over the step: the plant's own, from its stretch at t_i
        props = sim.section_properties_at_nodes()
        stiff = np.hstack([props.shear_extension_stiffness, props.bending_torsion_stiffness])
        damp = np.hstack([props.shear_extension_damping, props.bending_torsion_damping])
        sim.step()
        x, xt = sim.strains, sim.strain_rates
        sigma = offset - strain_gain * x - rate_gain * xt
        R = sim.rotations
        local = np.concatenate([np.einsum("nji,nj->ni", R, sim.internal_force),
                                np.einsum("nji,nj->ni", R, sim.internal_moment)], axis=1)
        law = stiff * (x - xstar) + damp * xt - sigma
        err = np.abs(local[1:] - law[1:]) / np.abs(stiff[1:] * 1e-3 + np.abs(law[1:]))
        worst = max(worst, float(err.max()))
    bend_err = abs(sim.strains[1:, 3] - 15.0).max() / 15.0
    print(f"\n[affine law] max relative violation of R^T(n,m) = K(x-x*) + B x_t - sigma(x, x_t) "
          f"at nodes: {worst:.2e}; curvature ux vs target after {sim.time:.2f} s: "
          f"rel. dev. {bend_err:.2e} (gravity/drag pull it away)")
    assert worst < 1e-9
    assert bend_err < 0.5  # the law is active: the arm bends towards the target


def test_distributed_load_actuation_cancels_gravity():
    env = Environment(gravity=(0.0, -9.81, 0.0))
    arm = uniform_arm(0.045, 3e-3, 20, environment=env, actuation_model="distributed_load")
    n = arm.n_nodes
    rho_a = arm.material.density * math.pi * arm.base_radius**2
    sim = RodSimulator(arm)
    sim.solve_static()
    sag = -sim.positions[-1, 1]
    assert sag > 1e-3  # gravity does bend the passive arm
    offset = np.zeros((n + 1, 6))
    offset[:, 1] = rho_a * 9.81  # local +y force per length = global +y on the straight arm
    sim.set_actuation(offset)
    sim.solve_static()
    straight = np.abs(sim.positions[:, :2]).max()
    sim.set_actuation(np.zeros((n + 1, 6)))
    sim.set_environment_compensation(True)
    sim.solve_static()
    compensated = np.abs(sim.positions[:, :2]).max()
    print(f"\n[distributed load] passive sag {sag:.3e} m; with a cancelling distributed force "
          f"max lateral {straight:.1e} m; with environment compensation {compensated:.1e} m")
    assert straight < 1e-12
    assert compensated < 1e-12
