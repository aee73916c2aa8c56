"""Dynamic validation of the Cosserat rod core: free-vibration frequency, time convergence order,
rest from an equilibrium, tip mass. Run with -s to see the measured errors."""
from __future__ import annotations

import math

import numpy as np

from arm_interface.description import CANTILEVER_BETA1_L, ArmDescription, Environment, Material
from cosserat_sim.simulator import RodSimulator, SolveStatus

NO_GRAVITY = Environment(gravity=(0.0, 0.0, 0.0))


def uniform_arm(length: float, radius: float, material: Material, n_nodes: int = 40,
                **kw) -> ArmDescription:
    kw.setdefault("environment", NO_GRAVITY)
    return ArmDescription(name="uniform", length=length, base_radius=radius, tip_radius=radius,
                          material=material, n_nodes=n_nodes, n_segments=1, **kw)


def euler_bernoulli_omega(arm: ArmDescription) -> float:
    r = arm.base_radius
    EI = arm.material.youngs_modulus * 0.25 * math.pi * r**4
    rho_a = arm.material.density * math.pi * r**2
    return CANTILEVER_BETA1_L**2 * math.sqrt(EI / (rho_a * arm.length**4))


def first_mode_shape(x: np.ndarray) -> np.ndarray:
    """Euler-Bernoulli first cantilever mode phi1(x / L) (tip value 2)."""
    b = CANTILEVER_BETA1_L * x
    sigma = ((math.cosh(CANTILEVER_BETA1_L) + math.cos(CANTILEVER_BETA1_L))
             / (math.sinh(CANTILEVER_BETA1_L) + math.sin(CANTILEVER_BETA1_L)))
    return np.cosh(b) - np.cos(b) - sigma * (np.sinh(b) - np.sin(b))


def measured_omega(arm: ArmDescription, steps_per_period: int = 200, periods: int = 4) -> float:
    """Undamped free vibration from a small static deflection; period from the downward zero
    crossings of the tip's lateral position (linear interpolation).

    The deflection is made by the distributed load rho A w1^2 phi1(s), whose static response is
    the first mode itself (Euler-Bernoulli): a tip load would put ~2.5 % of the 6.27x faster
    second mode into the start, shifting single crossings by up to ~1 % of a period."""
    omega_eb = euler_bernoulli_omega(arm)
    period = 2 * math.pi / omega_eb
    # steps_per_period ~ 100-200: beyond that single shooting on an undamped rod gets
    # ill-conditioned (the spatial growth rate of the bending mode grows like sqrt(c0))
    arm = arm.replace(dt=period / steps_per_period, damping_time=0.0, bdf_alpha=0.0)
    n = arm.n_nodes
    rho_a = arm.material.density * math.pi * arm.base_radius**2
    mid = (np.arange(n + 1) - 0.5) / n  # interval j's midpoint / L
    force = np.zeros((n + 1, 3))
    force[:, 1] = 1e-4 * arm.length * rho_a * omega_eb**2 * first_mode_shape(mid)
    sim = RodSimulator(arm)
    sim.set_external_load(force, np.zeros((n + 1, 3)))
    sim.solve_static()
    sim.set_external_load(np.zeros((n + 1, 3)), np.zeros((n + 1, 3)))
    t = [0.0]
    y = [sim.positions[-1, 1]]
    for _ in range(int(steps_per_period * (periods + 0.6))):
        rep = sim.step()
        assert rep.status is SolveStatus.CONVERGED
        t.append(sim.time)
        y.append(sim.positions[-1, 1])
    t, y = np.array(t), np.array(y)
    i = np.nonzero((y[:-1] > 0) & (y[1:] <= 0))[0]
    crossings = t[i] + (t[i + 1] - t[i]) * y[i] / (y[i] - y[i + 1])
    assert len(crossings) >= periods
    return 2 * math.pi / float(np.mean(np.diff(crossings)))


def test_first_bending_frequency_hydrogel_arm():
    arm = uniform_arm(0.045, 3e-3, Material(density=1300.0, youngs_modulus=0.6e6))
    omega = measured_omega(arm)
    ref = euler_bernoulli_omega(arm)
    err = omega / ref - 1
    print(f"\n[frequency hydrogel L/r=15] omega1 = {omega:.4f} rad/s, Euler-Bernoulli "
          f"{ref:.4f} rad/s, rel. deviation {err:+.3%} (shear + rotary inertia lower it)")
    assert abs(err) < 0.015
    assert err < 0  # Timoshenko effects can only lower it


def test_first_bending_frequency_slender_rod():
    arm = uniform_arm(1.0, 5e-3, Material(density=1000.0, youngs_modulus=1e7))
    omega = measured_omega(arm)
    ref = euler_bernoulli_omega(arm)
    err = omega / ref - 1
    print(f"\n[frequency slender L/r=200] omega1 = {omega:.5f} rad/s, Euler-Bernoulli "
          f"{ref:.5f} rad/s, rel. deviation {err:+.3%}")
    assert abs(err) < 0.003


def _tip_under_smooth_load(arm: ArmDescription, dt: float, t_end: float, period: float):
    """Tip position at t_end under a smoothly ramped tip force P (1 - cos 2 pi t / period): a
    solution smooth in time, so the rest history at t <= 0 is exact and BDF2 shows its order."""
    arm = arm.replace(dt=dt)
    EI = arm.material.youngs_modulus * 0.25 * math.pi * arm.base_radius**4
    P = 0.5 * EI / arm.length**2
    sim = RodSimulator(arm)
    for i in range(int(round(t_end / dt))):
        ramp = 1 - math.cos(2 * math.pi * (i + 1) * dt / period)
        sim.set_tip_load([0.3 * P * ramp, -P * ramp, 0.0], [0.0, 0.0, 0.0])
        sim.step()
    return sim.positions[-1]


def test_time_convergence_order_is_two():
    base = uniform_arm(0.045, 3e-3, Material(density=1300.0, youngs_modulus=0.6e6), n_nodes=20)
    period = 2 * math.pi / euler_bernoulli_omega(base)
    fits = {}
    for alpha in (0.0, -0.2):
        arm = base.replace(damping_time=0.1 * period, bdf_alpha=alpha)
        reference = _tip_under_smooth_load(arm, period / 2048, period, period)
        dts = period / np.array([32.0, 64.0, 128.0, 256.0])
        errors = np.array([np.linalg.norm(_tip_under_smooth_load(arm, d, period, period)
                                          - reference) / arm.length for d in dts])
        order = np.polyfit(np.log(dts), np.log(errors), 1)[0]
        fits[alpha] = order
        print(f"\n[time order alpha={alpha}] dt = T/{(period / dts).round().astype(int).tolist()}:"
              f" tip errors/L = {', '.join(f'{e:.2e}' for e in errors)}; fitted order "
              f"{order:.3f}")
    for order in fits.values():
        assert 1.8 <= order <= 2.3


def test_step_after_static_solve_starts_at_rest():
    arm = ArmDescription(name="hydrogel", length=0.045, base_radius=3e-3, tip_radius=0.5e-3,
                         material=Material(density=1300.0, youngs_modulus=0.6e6),
                         environment=Environment(gravity=(0.0, -9.81, 0.0), fluid_density=1000.0,
                                                 drag_coefficients=(1.2, 1.2, 0.1)),
                         n_nodes=40, n_segments=8, dt=0.1)
    sim = RodSimulator(arm)
    sim.solve_static()
    p0 = sim.positions
    for _ in range(3):
        sim.step()
    drift = np.abs(sim.positions - p0).max() / arm.length
    speed = np.abs(sim.velocities).max()
    rates = np.abs(sim.strain_rates).max()
    print(f"\n[rest] drift after 3 steps from the equilibrium {drift:.1e} L, max speed "
          f"{speed:.1e} m/s, max strain rate {rates:.1e}")
    assert drift < 1e-10
    assert speed < 1e-10
    assert rates < 1e-8


def test_tip_mass_static_sag_and_dynamic_settling():
    # Till's cantilever: steel rod with a 20 g tip mass released from straight under gravity
    arm = ArmDescription(name="till", length=0.5, base_radius=1e-3, tip_radius=1e-3,
                         material=Material(density=8000.0, youngs_modulus=200e9,
                                           poisson_ratio=0.3),
                         environment=Environment(gravity=(0.0, -9.81, 0.0)), n_nodes=40,
                         n_segments=8, dt=0.002, bdf_alpha=-0.2, damping_time=0.01,
                         tip_mass=0.02)
    static = RodSimulator(arm)
    static.solve_static()
    sim = RodSimulator(arm)
    lowest = 0.0
    for _ in range(1500):  # 3 s
        rep = sim.step()
        assert rep.status is SolveStatus.CONVERGED
        lowest = min(lowest, sim.positions[-1, 1])
    sag = -static.positions[-1, 1]
    settle = np.abs(sim.positions - static.positions).max() / arm.length
    overshoot = -lowest / sag - 1
    print(f"\n[tip mass] static sag {sag:.5f} m; released from straight: overshoot "
          f"{overshoot:.1%}, distance from equilibrium after 3 s {settle:.1e} L")
    # Kelvin-Voigt tau = 0.01 s on the ~13 rad/s first mode: damping ratio ~0.06, so the
    # release overshoots by ~80 % (undamped: 100 %) and decays by e^-2.5 in 3 s
    assert 0.6 < overshoot < 0.95
    assert settle * arm.length < 0.2 * sag
