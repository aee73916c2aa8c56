"""segment_controller.law: the per-segment inverse-dynamics law (DESIGN.md section 4)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from arm_interface.description import (
    ArmDescription,
    Environment,
    Material,
    bdf_coefficients,
)
from reference_gen.scenarios import SegmentReference, get_scenario
from segment_controller.law import ControlGains, SegmentController

X_STAR = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def hydrogel(**changes) -> ArmDescription:
    arm = ArmDescription(name="hydrogel", length=0.045, base_radius=0.003, tip_radius=0.0005,
                         material=Material(density=1300.0, youngs_modulus=0.6e6),
                         environment=Environment(fluid_density=1000.0,
                                                 drag_coefficients=(1.2, 1.2, 0.1)),
                         damping_time=0.8)
    return arm.replace(**changes)


def by_hand_matrices(radius: np.ndarray, area_scale: np.ndarray, material: Material, tau: float):
    """Kse, Kbt, Bse, Bbt (n, 6 stacked) from the textbook formulas, independently of the code,
    and M per unit *reference* length: an incompressible section keeps its mass rho A0 and carries
    it at the squared radius of gyration of the thinned section (I / A, which scales with A)."""
    A = math.pi * radius**2 * area_scale
    I = math.pi * radius**4 / 4 * area_scale**2
    E, nu, a = material.youngs_modulus, material.poisson_ratio, material.shear_coefficient
    G = E / (2 * (1 + nu))
    K = np.stack([a * G * A, a * G * A, E * A, E * I, E * I, G * 2 * I], axis=1)
    A0 = math.pi * radius**2
    M = material.density * np.stack([A0, A0, A0, I * A0 / A, I * A0 / A, 2 * I * A0 / A], axis=1)
    return K, tau * K, M


def reference_at(nodes, t, strain, rate=None, accel=None, area=None) -> SegmentReference:
    n = len(nodes)
    z = np.zeros((n, 6))
    return SegmentReference(t, tuple(nodes), strain, z if rate is None else rate,
                            z if accel is None else accel, np.ones(n) if area is None else area)


def random_state(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return X_STAR + 0.1 * rng.standard_normal((n, 6)), rng.standard_normal((n, 6))


def test_gains_follow_the_segments_own_sections():
    arm = hydrogel()
    seg = arm.segment(3)
    scenario = get_scenario("bending", arm)
    ref = scenario.segment_reference(3, 40.0)
    ctl = SegmentController(seg, ControlGains(p1=0.7, v1=0.3, p2=1.1, v2=0.9, km1=2.0, km2=3.0),
                            timing="implicit", reference_rate="analytic")
    mats = ctl.matrices(ref.area_scale)
    K, B, M = by_hand_matrices(np.asarray(seg.radius), ref.area_scale, arm.material, 0.8)
    np.testing.assert_allclose(mats.stiffness, K, rtol=1e-13)
    np.testing.assert_allclose(mats.damping, B, rtol=1e-13)
    np.testing.assert_allclose(mats.inertia, M, rtol=1e-13)
    p = np.array([0.7] * 3 + [1.1] * 3)
    v = np.array([0.3] * 3 + [0.9] * 3)
    offset, strain_gain, rate_gain = ctl.affine_law(ref)
    np.testing.assert_allclose(strain_gain, p * K, rtol=1e-13)
    np.testing.assert_allclose(rate_gain, v * B, rtol=1e-13)
    want = (K * (ref.strain - X_STAR) + B * ref.strain_rate + np.repeat([2.0, 3.0], 3) * M
            * ref.strain_accel + p * K * ref.strain + v * B * ref.strain_rate)
    np.testing.assert_allclose(offset, want, rtol=1e-12)


def test_controller_ignores_everything_outside_its_segment():
    """Segment 4's sampled command equals eq. 11 evaluated by hand from segment 4's own sections
    only (radii of the linear taper at s_j = j L / N, the material, tau, the measured stretch's
    area A0 / |v|): for the hydrogel arm,
    for an arm that differs only outside the segment (tip mass, gravity sideways), and for an arm
    with another taper (other radii, another command)."""
    gains = ControlGains(p1=0.7, v1=0.3, p2=1.1, v2=0.9)
    p, v = gains.proportional, gains.derivative
    scenario = get_scenario("bending", hydrogel())
    x, xt = random_state(10, 1)
    out = []
    for arm in (hydrogel(), hydrogel(tip_mass=0.01, environment=Environment(gravity=(9.81, 0, 0))),
                hydrogel(tip_radius=0.001)):
        per = arm.n_nodes // arm.n_segments
        j = np.arange(3 * per + 1, 4 * per + 1)
        radius = arm.base_radius + (arm.tip_radius - arm.base_radius) * j / arm.n_nodes
        ctl = SegmentController(arm.segment(4), gains, "sampled", "analytic")
        cmds = []
        for i in range(5):
            now, nxt = (scenario.segment_reference(4, i * 0.1),
                        scenario.segment_reference(4, (i + 1) * 0.1))
            # the sections of the measured stretch: incompressible, A / A0 = 1 / |v|
            K, B, _ = by_hand_matrices(radius, 1.0 / np.sqrt((x[:, :3] ** 2).sum(axis=1)),
                                       arm.material, 0.8)
            want = (K * (nxt.strain - X_STAR) + B * nxt.strain_rate
                    + p * K * (now.strain - x) + v * B * (now.strain_rate - xt))
            cmd = ctl.command(x, xt, now, nxt)
            # per component: the moments are small differences of large terms
            assert np.all(np.abs(cmd - want) <= 1e-12 * np.abs(want).max(axis=0)), i
            cmds.append(cmd)
        out.append(np.array(cmds))
    assert np.abs(out[0] - out[2]).max() > 1e-3 * np.abs(out[0]).max()


def test_each_node_uses_only_its_own_section():
    """Change the radius of every node of the segment except node j: row j is unchanged."""
    arm = hydrogel()
    seg = arm.segment(2)
    j = 4
    radius = np.array(seg.radius)
    other = radius * 1.3
    other[j] = radius[j]
    seg_other = dataclasses.replace(seg, radius=tuple(other))
    ref = get_scenario("torsion", arm).segment_reference(2, 17.0)
    a = SegmentController(seg, ControlGains(km2=1.0), "implicit").affine_law(ref)
    b = SegmentController(seg_other, ControlGains(km2=1.0), "implicit").affine_law(ref)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[j], y[j])
        rows = np.arange(10) != j
        assert np.all(np.abs(x[rows] - y[rows]).max(axis=1) > 0)


def test_gains_scale_with_area_and_area_squared():
    seg = hydrogel().segment(5)
    ctl = SegmentController(seg, ControlGains(p1=0.5, v1=0.5, p2=0.5, v2=0.5),
                            "implicit", reference_rate="analytic")
    nodes = seg.nodes
    rng = np.random.default_rng(3)
    strain, rate, accel = (X_STAR + rng.standard_normal((10, 6)), rng.standard_normal((10, 6)),
                           rng.standard_normal((10, 6)))
    ref = reference_at(nodes, 0.0, strain, rate, accel, np.ones(10))
    # the sections come from the *measured* stretch: |v| = 1, then |v| = 1/scale
    measured = np.tile(X_STAR, (10, 1))
    base = ctl.affine_law(ref, strain_now=measured, reference_now=ref)
    scale = np.linspace(0.5, 2.0, 10)
    stretched = measured.copy()
    stretched[:, 2] = 1.0 / scale
    ctl = SegmentController(seg, ctl.gains, "implicit", reference_rate="analytic")
    scaled = ctl.affine_law(ref, strain_now=stretched, reference_now=ref)
    factor = np.hstack([np.repeat(scale[:, None], 3, 1), np.repeat(scale[:, None] ** 2, 3, 1)])
    for b, s in zip(base, scaled):
        np.testing.assert_allclose(s, factor * b, rtol=1e-12)
    # the mass is conserved (rho A0), the rotary inertia scales with A (not A^2)
    inertia, inertia0 = ctl.matrices(scale).inertia, ctl.matrices(1.0).inertia
    np.testing.assert_allclose(inertia[:, :3], inertia0[:, :3], rtol=1e-14)
    np.testing.assert_allclose(inertia[:, 3:], scale[:, None] * inertia0[:, 3:], rtol=1e-14)


def test_affine_law_and_command_agree():
    arm = hydrogel()
    seg = arm.segment(6)
    scenario = get_scenario("shear", arm)
    gains = ControlGains(p1=0.8, v1=0.4, p2=0.6, v2=0.2, km1=0.5)
    x, xt = random_state(10, 7)
    # same reference for now and next: command = offset - P x - D x_t
    for rate_mode in ("bdf", "analytic"):
        ref = scenario.segment_reference(6, 2.0)
        offset, P, D = SegmentController(seg, gains, "implicit", rate_mode).affine_law(
            ref, strain_now=x, reference_now=ref)
        cmd = SegmentController(seg, gains, "sampled", rate_mode).command(x, xt, ref, ref)
        np.testing.assert_allclose(cmd, offset - P * x - D * xt, rtol=1e-12, atol=1e-15)
    # now != next: feedforward from next, PD on the error at now (analytic rates: by hand)
    ref_now, ref_next = scenario.segment_reference(6, 2.0), scenario.segment_reference(6, 2.1)
    ctl = SegmentController(seg, gains, "sampled", "analytic")
    cmd = ctl.command(x, xt, ref_now, ref_next)
    m = ctl.matrices(1.0 / np.linalg.norm(x[:, :3], axis=1))  # the measured stretch's sections
    want = (m.stiffness * (ref_next.strain - X_STAR) + m.damping * ref_next.strain_rate
            + m.acceleration * ref_next.strain_accel
            + m.proportional * (ref_now.strain - x) + m.derivative * (ref_now.strain_rate - xt))
    np.testing.assert_allclose(cmd, want, rtol=1e-12)


def test_segment_controller_has_exactly_its_nodes():
    arm = hydrogel()
    scenario = get_scenario("bending", arm)
    for k in (1, 8):
        ctl = SegmentController(arm.segment(k), ControlGains(), "implicit")
        assert ctl.nodes == tuple(range(10 * (k - 1) + 1, 10 * k + 1))
        for a in ctl.affine_law(scenario.segment_reference(k, 1.0)):
            assert a.shape == (10, 6)
    ctl = SegmentController(arm.segment(3), ControlGains(), "sampled")
    with pytest.raises(ValueError, match="owns nodes"):
        ctl.affine_law(scenario.segment_reference(4, 1.0))
    with pytest.raises(ValueError, match="owns nodes"):
        ctl.affine_law(scenario.arm_reference(1.0))
    x, xt = random_state(10, 0)
    with pytest.raises(ValueError, match=r"\(10, 6\)"):
        ctl.command(np.zeros((80, 6)), np.zeros((80, 6)), scenario.segment_reference(3, 0.0),
                    scenario.segment_reference(3, 0.1))


@pytest.mark.parametrize("model", ["active_stress", "distributed_load"])
def test_feedforward_only(model):
    arm = hydrogel(actuation_model=model)
    seg = arm.segment(7)
    scenario = get_scenario("extension", arm)
    ctl = SegmentController(seg, ControlGains(p1=0, v1=0, p2=0, v2=0), "implicit", "analytic")
    ref = scenario.segment_reference(7, 33.0)
    offset, P, D = ctl.affine_law(ref)
    np.testing.assert_array_equal(P, 0.0)
    np.testing.assert_array_equal(D, 0.0)
    K, B, _ = by_hand_matrices(np.asarray(seg.radius), ref.area_scale, arm.material, 0.8)
    if model == "active_stress":
        np.testing.assert_allclose(offset, K * (ref.strain - X_STAR) + B * ref.strain_rate,
                                   rtol=1e-13)
        # feedback vanishes on the reference: with p = v = 1 the command at x = xbar is the
        # feedforward alone, which holds the reference (zero internal stress)
        pd = SegmentController(seg, ControlGains(), "sampled", "analytic")
        np.testing.assert_allclose(pd.command(ref.strain, ref.strain_rate, ref, ref), offset,
                                   rtol=1e-12, atol=1e-14 * np.abs(offset).max())
        dx = np.zeros_like(ref.strain)
        dx[:, 3:] = 0.01  # curvature only: the measured stretch, hence the sections, unchanged
        off = pd.command(ref.strain + dx, ref.strain_rate, ref, ref) - offset
        np.testing.assert_allclose(off[:, 3:], -K[:, 3:] * dx[:, 3:], rtol=1e-9)  # Kp = K
        assert np.abs(off[:, :3]).max() <= 1e-14 * np.abs(offset).max()
        assert np.abs(offset[:, 2]).max() > 0
    else:
        np.testing.assert_array_equal(offset, 0.0)  # eq. 10 has no feedforward with km = 0
    sampled = SegmentController(seg, ControlGains(p1=0, v1=0, p2=0, v2=0), "sampled", "analytic")
    x, xt = random_state(10, 5)
    nxt = scenario.segment_reference(7, 33.1)
    bent = x.copy()
    bent[:, 3:] *= 2.0  # another state with the same measured stretch (same sections)
    np.testing.assert_allclose(sampled.command(x, xt, ref, nxt),
                               sampled.command(bent, -xt, ref, nxt), rtol=0, atol=0)


def test_distributed_load_is_the_paper_literal_law():
    arm = hydrogel(actuation_model="distributed_load")
    seg = arm.segment(1)
    ctl = SegmentController(seg, ControlGains(km1=1.5, km2=0.5), "implicit", "analytic")
    ref = get_scenario("bending", arm).segment_reference(1, 10.0)
    offset, P, D = ctl.affine_law(ref)
    K, B, M = by_hand_matrices(np.asarray(seg.radius), ref.area_scale, arm.material, 0.8)
    want = (np.repeat([1.5, 0.5], 3) * M * ref.strain_accel + B * ref.strain_rate + K * ref.strain)
    np.testing.assert_allclose(offset, want, rtol=1e-12)
    np.testing.assert_allclose(P, K, rtol=1e-13)
    np.testing.assert_allclose(D, B, rtol=1e-13)


@pytest.mark.parametrize("alpha", [0.0, -0.2])
def test_bdf_rate_equals_analytic_for_a_linear_reference(alpha):
    arm = hydrogel(bdf_alpha=alpha)
    seg = arm.segment(2)
    ctl = SegmentController(seg, ControlGains(), "implicit")
    rng = np.random.default_rng(11)
    a, b = rng.standard_normal((10, 6)), rng.standard_normal((10, 6))
    errors = []
    for i in range(40):
        t = 5.0 + i * arm.dt
        rate = ctl.law_rate(reference_at(seg.nodes, t, a + b * t, b))
        errors.append(np.abs(rate - b).max())
    assert errors[0] == pytest.approx(np.abs(b).max())  # at rest on the first sample
    if alpha == 0.0:
        assert max(errors[2:]) < 1e-10  # BDF2 is exact for linear data after two steps
        assert errors[1] > 0.1
    else:
        assert errors[-1] < 1e-9 and errors[1] > 0.1  # the d1 transient decays as d1^i


def test_bdf_rate_is_the_recursion_on_consecutive_samples():
    arm = hydrogel(bdf_alpha=-0.3)
    seg = arm.segment(4)
    scenario = get_scenario("shear", arm)
    c = bdf_coefficients(arm.dt, -0.3)
    ctl = SegmentController(seg, ControlGains(), "sampled")
    x, xt = random_state(10, 2)
    prev2 = prev = scenario.segment_reference(4, 0.0).strain
    rate = np.zeros((10, 6))
    for i in range(1, 12):
        now = scenario.segment_reference(4, (i - 1) * arm.dt)
        nxt = scenario.segment_reference(4, i * arm.dt)
        cmd = ctl.command(x, xt, now, nxt)
        rate_now = rate
        rate = c.c0 * nxt.strain + c.c1 * prev + c.c2 * prev2 + c.d1 * rate
        prev2, prev = prev, nxt.strain
        m = ctl.matrices(1.0 / np.linalg.norm(x[:, :3], axis=1))  # the measured stretch's
        want = (m.stiffness * (nxt.strain - X_STAR) + m.damping * rate
                + m.proportional * (now.strain - x) + m.derivative * (rate_now - xt))
        np.testing.assert_allclose(cmd, want, rtol=1e-11)
    # shear at omega dt = 2.2: the BDF and analytic rates differ by order one
    assert np.abs(rate - nxt.strain_rate).max() > 0.3 * np.abs(nxt.strain_rate).max()


def test_history_rules():
    arm = hydrogel()
    seg = arm.segment(1)
    scenario = get_scenario("torsion", arm)
    ctl = SegmentController(seg, ControlGains(), "implicit")
    r0, r1 = scenario.segment_reference(1, 0.0), scenario.segment_reference(1, 0.1)
    ctl.reset(r0)
    first = ctl.affine_law(r1)
    again = ctl.affine_law(r1)  # a repeated time (a solver retry) reuses its entry
    for x, y in zip(first, again):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="one dt"):
        ctl.affine_law(scenario.segment_reference(1, 0.3))
    with pytest.raises(ValueError, match="one dt"):
        ctl.affine_law(scenario.segment_reference(1, 0.05))
    ctl.reset()
    np.testing.assert_array_equal(ctl.law_rate(scenario.segment_reference(1, 0.3)), 0.0)


def test_sampled_command_restarts_history_after_a_missed_sample():
    arm = hydrogel()
    seg = arm.segment(2)
    scenario = get_scenario("shear", arm)
    ref = [scenario.segment_reference(2, i * arm.dt) for i in range(8)]
    x, xt = random_state(10, 9)
    ctl = SegmentController(seg, ControlGains(), "sampled")
    for i in range(3):
        ctl.command(x, xt, ref[i], ref[i + 1])
    assert ctl.history_restarts == 0
    after_gap = ctl.command(x, xt, ref[5], ref[6])  # samples 4 and 5 were missed
    assert ctl.history_restarts == 1
    fresh = SegmentController(seg, ControlGains(), "sampled")
    np.testing.assert_array_equal(after_gap, fresh.command(x, xt, ref[5], ref[6]))
    np.testing.assert_array_equal(ctl.command(x, xt, ref[6], ref[7]),
                                  fresh.command(x, xt, ref[6], ref[7]))
    assert ctl.history_restarts == 1


def test_bad_inputs_raise():
    seg = hydrogel().segment(1)
    for bad in (dict(p1=-1.0), dict(v2=math.nan), dict(km1=math.inf), dict(p2="1")):
        with pytest.raises(ValueError, match="ControlGains"):
            ControlGains(**bad)
    with pytest.raises(ValueError, match="unknown control gain"):
        ControlGains.from_mapping({"p1": 1.0, "kp": 2.0})
    assert ControlGains.from_mapping({"p1": 0.5}).p1 == 0.5
    with pytest.raises(ValueError, match="timing"):
        SegmentController(seg, ControlGains(), "continuous")
    with pytest.raises(ValueError, match="reference_rate"):
        SegmentController(seg, ControlGains(), "sampled", "exact")
    with pytest.raises(TypeError, match="SegmentDescription"):
        SegmentController(hydrogel(), ControlGains())
    with pytest.raises(ValueError, match="actuation_model"):
        SegmentController(dataclasses.replace(seg, actuation_model="tendon"), ControlGains())
    with pytest.raises(ValueError, match="radii"):
        SegmentController(dataclasses.replace(seg, radius=(0.001,) * 9 + (0.0,)), ControlGains())
    scenario = get_scenario("bending", hydrogel())
    r0, r1 = scenario.segment_reference(1, 0.0), scenario.segment_reference(1, 0.1)
    ctl = SegmentController(seg, ControlGains(), "sampled")
    x, xt = random_state(10, 4)
    x[3, 2] = np.nan
    with pytest.raises(ValueError, match="strain has non-finite"):
        ctl.command(x, xt, r0, r1)
    with pytest.raises(ValueError, match="before reference_now"):
        ctl.command(random_state(10, 4)[0], xt, r1, r0)
    with pytest.raises(TypeError, match="SegmentReference"):
        ctl.command(random_state(10, 4)[0], xt, r0, {"t": 0.1})
    with pytest.raises(RuntimeError, match="implicit"):
        SegmentController(seg, ControlGains(), "implicit").command(x, xt, r0, r1)


# ---- issue 9: anti-windup and lag-aware feedforward (LawOptions) -------------------------------
def _scenario_commands(options, steps=30, strain_of=None, integrate=lambda i: True):
    from segment_controller.law import LawOptions  # noqa: F401 (the options' module)

    arm = hydrogel()
    scenario = get_scenario("bending", arm)
    seg = arm.segment(5)
    ctl = SegmentController(seg, ControlGains(i1=1.0, i2=1.0), "sampled", options=options)
    nodes = np.asarray(seg.nodes)
    out = []
    for i in range(steps):
        now, nxt = scenario.reference(i * arm.dt, nodes), scenario.reference((i + 1) * arm.dt,
                                                                             nodes)
        x = now.strain - 0.05 if strain_of is None else strain_of(i, now)
        out.append(ctl.command(x, np.zeros_like(x), now, nxt, integrate=integrate(i)))
    return ctl, np.array(out)


def _lagged(commands, lag, dt, substeps=200):
    """The actuator tau_a a' = u - a, written here from its ODE (not the plant's model): each
    command held over dt, integrated by classical RK4 in ``substeps`` substeps from a = 0 (its
    local error, (h/tau_a)^5 / 120 per substep, is far below the bounds below)."""
    h = dt / substeps
    a, out = np.zeros_like(commands[0]), []
    for u in commands:
        for _ in range(substeps):
            k1 = (u - a) / lag
            k2 = (u - (a + 0.5 * h * k1)) / lag
            k3 = (u - (a + 0.5 * h * k2)) / lag
            k4 = (u - (a + h * k3)) / lag
            a = a + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out.append(a.copy())
    return np.array(out)


def test_lag_inversion_makes_the_lagged_actuator_deliver_the_law():
    """Through a first-order lag the full inversion delivers the law's own actuation at every
    t_{i+1} (to the RK4 error); the uninverted command reaches only 1 - exp(-dt/tau_a) of each
    change (tau_a = 1.5 s, dt = 0.1 s: 6.4 %), so it misses by most of the law."""
    from segment_controller.law import LawOptions

    lag, dt = 1.5, hydrogel().dt
    _, plain = _scenario_commands(LawOptions())
    _, inverted = _scenario_commands(LawOptions(actuator_lag=lag))
    scale = np.max(np.abs(plain), axis=0)  # per component: forces and moments differ by 1e4
    miss = float(np.max(np.abs(_lagged(inverted, lag, dt) - plain) / scale))
    assert miss < 1e-9, miss
    # what the lag alone makes of the law: its first sample reaches 1 - exp(-dt/tau_a) of it
    undone = _lagged(plain, lag, dt)
    np.testing.assert_allclose(undone[0], (1.0 - math.exp(-dt / lag)) * plain[0], rtol=1e-9)
    assert np.max(np.abs(undone - plain) / scale) > 0.5


def test_feedforward_only_lag_inversion_inverts_the_feedforward():
    """``feedforward``: the lagged actuator delivers the feedforward at t_{i+1} exactly and the
    feedback lagged. With the feedforward f (the command of the same controller without
    feedback gains) and the feedback b = law - f: a_{i+1} - f_{i+1} follows the lag driven by b
    from a_0 - f_0 = -f_0 (the actuators start at zero, the model as if they held f_0)."""
    from segment_controller.law import LawOptions

    lag, dt = 1.0, hydrogel().dt
    options = LawOptions(actuator_lag=lag, lag_inversion="feedforward")
    _, plain = _scenario_commands(LawOptions())
    _, sent = _scenario_commands(options)
    arm = hydrogel()
    scenario = get_scenario("bending", arm)
    seg = arm.segment(5)
    nodes = np.asarray(seg.nodes)
    bare = SegmentController(seg, ControlGains(p1=0, v1=0, p2=0, v2=0, i1=0, i2=0), "sampled")
    ff = []
    for i in range(len(plain)):
        now, nxt = scenario.reference(i * dt, nodes), scenario.reference((i + 1) * dt, nodes)
        x = now.strain - 0.05
        ff.append(bare.command(x, np.zeros_like(x), now, nxt))
    ff = np.array(ff)
    feedback = plain - ff
    # b_{i+1} = phi b_i + (1 - phi) b_law_i: the lag on the feedback alone, with the shift of
    # the start (-f_0) decaying as phi^(i+1)
    phi = math.exp(-dt / lag)
    expected = ff + _lagged(feedback, lag, dt) - np.array(
        [phi ** (i + 1) for i in range(len(ff))])[:, None, None] * ff[0]
    scale = np.max(np.abs(plain), axis=0)
    miss = float(np.max(np.abs(_lagged(sent, lag, dt) - expected) / scale))
    assert miss < 1e-9, miss
    assert np.max(np.abs(feedback) / scale) > 0.1  # the feedback is not negligible here


def test_saturated_commands_are_clamped_and_do_not_wind_the_integral_up():
    from segment_controller.law import LawOptions

    free, cmd_free = _scenario_commands(LawOptions())
    limited, cmd = _scenario_commands(LawOptions(max_force=1e-4, max_moment=1e-9))
    assert np.all(np.abs(cmd[..., :3]) <= 1e-4) and np.all(np.abs(cmd[..., 3:]) <= 1e-9)
    assert np.any(np.abs(cmd_free[..., 3:]) > 1e-9)
    # the error (0.05) pushes every command up: where it stays at +limit, nothing integrates
    pinned = np.all(cmd >= np.repeat([1e-4, 1e-9], 3) * (1 - 1e-12), axis=0)
    assert np.any(pinned) and np.all(free.error_integral[pinned] > 0)
    np.testing.assert_array_equal(limited.error_integral[pinned], 0.0)
    never = np.all(np.abs(cmd) < np.repeat([1e-4, 1e-9], 3) * (1 - 1e-12), axis=0)
    np.testing.assert_array_equal(limited.error_integral[never], free.error_integral[never])


def test_integrate_false_freezes_the_integral():
    from segment_controller.law import LawOptions

    ctl, _ = _scenario_commands(LawOptions(), steps=10, integrate=lambda i: i < 4)
    ref, _ = _scenario_commands(LawOptions(), steps=4)
    np.testing.assert_array_equal(ctl.error_integral, ref.error_integral)


def test_the_feedback_scale_softens_p_v_and_the_integrals_increments_without_a_bump():
    from segment_controller.law import LawOptions

    arm = hydrogel()
    seg = arm.segment(5)
    scenario = get_scenario("bending", arm)
    nodes = np.asarray(seg.nodes)
    now, nxt = scenario.reference(0.0, nodes), scenario.reference(arm.dt, nodes)
    x, xt = now.strain - 0.05, np.full((len(nodes), 6), 0.2)
    g = np.array([1.0, 1.0, 1.0, 0.25, 0.5, 0.5])

    def first_command(scale):
        ctl = SegmentController(seg, ControlGains(i1=1.0, i2=1.0), "sampled",
                                options=LawOptions(max_force=1e9))  # the general path
        zero = SegmentController(seg, ControlGains(p1=0, v1=0, p2=0, v2=0), "sampled",
                                 options=LawOptions(max_force=1e9))
        ctl.set_feedback_scale(scale)
        return (ctl.command(x, xt, now, nxt, integrate=False)
                - zero.command(x, xt, now, nxt, integrate=False)), ctl

    full, _ = first_command(np.ones(6))
    soft, ctl = first_command(g)
    np.testing.assert_allclose(soft, full * g, rtol=1e-12, atol=1e-18)  # feedback only
    plain = SegmentController(seg, ControlGains(i1=1.0, i2=1.0), "sampled")
    plain.set_feedback_scale(g)
    np.testing.assert_allclose(plain.command(x, xt, now, nxt, integrate=False),
                               ctl.command(x, xt, now, nxt, integrate=False), rtol=1e-12)
    # the integral's increments carry g; what it holds does not jump when g changes
    ctl.command(x, xt, now, nxt)
    np.testing.assert_allclose(ctl.error_integral, arm.dt * g * (now.strain - x), rtol=1e-12)
    held = ctl.error_integral
    ctl.set_feedback_scale(np.ones(6))
    np.testing.assert_array_equal(ctl.error_integral, held)
    for bad in (np.zeros(6), np.full(6, 1.5), np.ones(5), [np.nan] * 6):
        with pytest.raises(ValueError, match="feedback scale"):
            ctl.set_feedback_scale(bad)
