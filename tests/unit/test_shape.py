"""soft_arm.shape and Scenario.strain_field: the reference backbone against closed forms, the
shape errors against known offsets and rotations (DESIGN.md section 5, metrics 2 and 3)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen.scenarios import SCENARIOS, get_scenario
from soft_arm.shape import (
    off_axis_rms,
    reference_backbone,
    rotation_angle,
    rotations_from_quaternions,
    shape_errors,
    shape_metrics,
)

L = 0.045
N = 80


class Field:
    """A synthetic reference: ``fn(s) -> (M, 6)``, the same at every time."""

    def __init__(self, fn, length=L, n_nodes=N):
        self.arm = SimpleNamespace(length=length, n_nodes=n_nodes)
        self.fn = fn

    def strain_field(self, t, s):
        t = np.atleast_1d(t)
        return np.broadcast_to(self.fn(np.asarray(s, dtype=float)), (t.size, len(s), 6))


def constant(strain):
    return lambda s: np.tile(np.asarray(strain, dtype=float), (s.size, 1))


def rot_axis(axis, angle):
    """Rodrigues: rotation by ``angle`` (rad) about the unit ``axis``."""
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def node_s(length=L, n=N):
    return np.arange(n + 1) * length / n


# ---- Scenario.strain_field --------------------------------------------------------------------

@pytest.mark.parametrize("name", SCENARIOS)
def test_strain_field_equals_node_references_exactly(name):
    scenario = get_scenario(name, load_arm("hydrogel"))
    arm = scenario.arm
    nodes = np.arange(arm.n_nodes + 1)
    times = np.array([0.0, 0.37, 5.5, 61.2, 99.9])
    field = scenario.strain_field(times, nodes * arm.ds)
    strain, _, _ = scenario.evaluate(times, nodes)
    assert field.shape == (times.size, nodes.size, 6)
    np.testing.assert_array_equal(field, strain)
    single = scenario.strain_field(5.5, nodes * arm.ds)
    assert single.shape == (nodes.size, 6)
    np.testing.assert_array_equal(single, strain[2])


def test_bending_field_jumps_at_half_length_between_the_branches():
    scenario = get_scenario("bending", load_arm("hydrogel"))
    half, t = scenario.arm.length / 2, 30.0  # sin = 1, cos = 0: ux = 30 * shape
    eps = 1e-9 * scenario.arm.length
    ux = scenario.strain_field(t, np.array([half - eps, half, half + eps]))[:, 3]
    np.testing.assert_allclose(ux, [15.0, 15.0, -15.0], rtol=1e-6)
    assert ux[1] == scenario.evaluate(t, [scenario.arm.n_nodes // 2])[0][0, 3]


def test_strain_field_between_nodes_follows_the_formula():
    scenario = get_scenario("shear", load_arm("hydrogel"))
    s = np.array([0.1234, 0.5, 0.98765]) * scenario.arm.length
    t = 3.3
    want = 4.0 * np.sin(scenario.frequency * (t - 1.0 + s / scenario.arm.length))
    field = scenario.strain_field(t, s)
    np.testing.assert_allclose(field[:, 0], want, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(field[:, 1], want, rtol=1e-13, atol=1e-13)
    assert np.all(field[:, 2] == 1.0) and np.all(field[:, 3:] == 0.0)


def test_strain_field_rejects_arc_lengths_off_the_arm():
    scenario = get_scenario("torsion", load_arm("hydrogel"))
    with pytest.raises(ValueError, match="s must be in"):
        scenario.strain_field(0.0, np.array([0.0, 1.1 * scenario.arm.length]))


# ---- reference_backbone: closed forms ---------------------------------------------------------

def test_constant_curvature_is_a_circular_arc():
    kx = 20.0  # 1/m: the tip turns 0.9 rad
    p, r = reference_backbone(Field(constant([0, 0, 1, kx, 0, 0])), [0.0, 1.0])
    s = node_s()
    arc = np.stack([0 * s, -(1 - np.cos(kx * s)) / kx, np.sin(kx * s) / kx], -1)
    assert p.shape == (2, N + 1, 3) and r.shape == (2, N + 1, 3, 3)
    np.testing.assert_allclose(p[1], arc, rtol=0, atol=1e-9 * L)
    for j in (0, 17, N):
        np.testing.assert_allclose(r[1, j], rot_axis([1, 0, 0], kx * s[j]), atol=1e-9)
    np.testing.assert_array_equal(p[0], p[1])


def test_linear_twist_is_straight_and_turns_the_tip_by_its_integral():
    a, b = 3.0, 900.0  # uz = a + b s, 1/m
    p, r = reference_backbone(
        Field(lambda s: np.stack([0 * s, 0 * s, 1 + 0 * s, 0 * s, 0 * s, a + b * s], -1)), 0.0)
    s = node_s()
    np.testing.assert_allclose(p[0], np.stack([0 * s, 0 * s, s], -1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(r[0, -1], rot_axis([0, 0, 1], a * L + b * L**2 / 2), atol=1e-12)


def test_extension_is_straight_with_the_tip_at_vz_L():
    p, r = reference_backbone(Field(constant([0, 0, 0.8, 0, 0, 0])), 0.0)
    np.testing.assert_allclose(p[0], np.stack([0 * node_s(), 0 * node_s(), 0.8 * node_s()], -1),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(r[0], np.broadcast_to(np.eye(3), (N + 1, 3, 3)), atol=1e-15)
    scenario = get_scenario("extension", load_arm("hydrogel"))
    times = np.array([0.0, 30.0, 60.0])
    p, _ = reference_backbone(scenario, times)
    vz = 0.75 + 0.25 * np.cos(2 * math.pi / 120 * times)
    np.testing.assert_allclose(p[:, -1, 2], vz * scenario.arm.length, rtol=1e-13)
    np.testing.assert_allclose(p[:, -1, :2], 0.0, atol=1e-15)


def test_uniform_shear_is_a_straight_line_along_v():
    a = 0.7
    p, r = reference_backbone(Field(constant([a, a, 1, 0, 0, 0])), 0.0)
    np.testing.assert_allclose(p[0], node_s()[:, None] * np.array([a, a, 1.0]), atol=1e-15)
    np.testing.assert_allclose(r[0, -1], np.eye(3), atol=1e-15)


def test_shear_scenario_backbone_is_the_integral_of_its_wave():
    scenario = get_scenario("shear", load_arm("hydrogel"))
    length, w = scenario.arm.length, scenario.frequency
    times = np.array([0.0, 1.0, 4.2, 11.5])
    p, r = reference_backbone(scenario, times)
    s = node_s(length, scenario.arm.n_nodes)
    phase0 = w * (times[:, None] - 1.0)
    lateral = -4.0 * length / w * (np.cos(phase0 + w * s / length) - np.cos(phase0))
    np.testing.assert_allclose(p[..., 0], lateral, rtol=0, atol=1e-9 * length)
    np.testing.assert_allclose(p[..., 1], lateral, rtol=0, atol=1e-9 * length)
    np.testing.assert_allclose(p[..., 2], np.broadcast_to(s, lateral.shape), atol=1e-15)
    np.testing.assert_allclose(r, np.broadcast_to(np.eye(3), r.shape), atol=1e-15)


def test_torsion_scenario_tip_turns_by_30_L_cos_wt():
    scenario = get_scenario("torsion", load_arm("hydrogel"))
    times = np.array([0.0, 20.0, 60.0, 100.0])
    p, r = reference_backbone(scenario, times)
    for i, t in enumerate(times):
        twist = 30.0 * scenario.arm.length * math.cos(2 * math.pi / 120 * t)
        np.testing.assert_allclose(r[i, -1], rot_axis([0, 0, 1], twist), atol=1e-13)
    np.testing.assert_allclose(p[..., :2], 0.0, atol=1e-15)


def test_bending_scenario_turns_back_to_the_base_orientation_at_the_tip():
    # u keeps its direction in each half and integrates to +L/8 and then -L/8 times (30 sin,
    # 40 cos, 0): the mid node is turned by that, the tip not at all.
    scenario = get_scenario("bending", load_arm("hydrogel"))
    times = np.array([10.0, 47.0])
    p, r = reference_backbone(scenario, times)
    for i, t in enumerate(times):
        w = 2 * math.pi / 120 * t
        axis = np.array([30.0 * math.sin(w), 40.0 * math.cos(w), 0.0])
        mid = rot_axis(axis, np.linalg.norm(axis) * scenario.arm.length / 8)
        np.testing.assert_allclose(r[i, N // 2], mid, atol=1e-13)
        np.testing.assert_allclose(r[i, -1], np.eye(3), atol=1e-13)
    assert np.linalg.norm(p[:, -1, :2], axis=-1).min() > 1e-3 * scenario.arm.length
    gram = np.swapaxes(r, -1, -2) @ r
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-13)


def test_bending_backbone_converges_at_fourth_order_and_matches_an_independent_solver():
    scenario = get_scenario("bending", load_arm("hydrogel"), amplitude_scale=3.0)
    times = np.array([7.0, 33.0])
    fine, _ = reference_backbone(scenario, times, substeps=64)
    errors = [np.abs(reference_backbone(scenario, times, substeps=k)[0] - fine).max()
              for k in (1, 2, 4)]
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 13.0) & (ratios < 19.0)), (errors, ratios)

    from scipy.integrate import solve_ivp

    def rhs(s, y, t):
        rot = y[3:].reshape(3, 3)
        x = scenario.strain_field(t, np.array([min(s, scenario.arm.length)]))[0]
        u = x[3:]
        hat = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        return np.concatenate([rot @ x[:3], (rot @ hat).ravel()])

    half = scenario.arm.length / 2
    for i, t in enumerate(times):
        y = np.concatenate([np.zeros(3), np.eye(3).ravel()])
        # the field jumps at L/2: integrate each half on its own (the right half from just past it)
        for a, b in ((0.0, half), (half * (1 + 1e-15), scenario.arm.length)):
            y = solve_ivp(rhs, (a, b), y, args=(t,), rtol=1e-12, atol=1e-15,
                          method="DOP853").y[:, -1]
        np.testing.assert_allclose(fine[i, -1], y[:3], rtol=0, atol=1e-9 * scenario.arm.length)


def test_reference_backbone_rejects_bad_arguments():
    with pytest.raises(ValueError, match="substeps"):
        reference_backbone(Field(constant([0, 0, 1, 0, 0, 0])), 0.0, substeps=0)
    with pytest.raises(ValueError, match="shape"):
        reference_backbone(Field(lambda s: np.zeros((s.size, 5))), 0.0)


# ---- shape_errors ------------------------------------------------------------------------------

def _straight(t_count):
    p = np.broadcast_to(np.stack([0 * node_s(), 0 * node_s(), node_s()], -1),
                        (t_count, N + 1, 3)).copy()
    r = np.broadcast_to(np.eye(3), (t_count, 3, 3)).copy()
    return p, r


KEYS = {"backbone_max_error_percent_L", "backbone_rms_error_percent_L",
        "tip_position_error_max_mm", "tip_orientation_error_max_deg"}


def test_shape_errors_of_identical_inputs_are_zero():
    p, r = _straight(5)
    errors = shape_errors(p, r, p.copy(), r.copy(), L)
    assert set(errors) == KEYS
    assert all(value == 0.0 for value in errors.values())


def test_shape_errors_of_a_known_offset_and_rotation():
    ref_p, ref_r = _straight(4)
    p, r = ref_p.copy(), ref_r.copy()
    p[2, -1] += [0.0, 0.003, 0.004]  # 5 mm at the tip of one sample
    p[1, 10] += [0.001, 0.0, 0.0]  # 1 mm mid-arm
    r[3] = ref_r[3] @ rot_axis([1, 2, 3], math.radians(0.5))
    r[0] = ref_r[0] @ rot_axis([0, 1, 0], math.radians(0.2))
    errors = shape_errors(p, r, ref_p, ref_r, L)
    assert errors["backbone_max_error_percent_L"] == pytest.approx(100 * 0.005 / L, rel=1e-12)
    rms = math.sqrt((0.005**2 + 0.001**2) / (4 * (N + 1)))
    assert errors["backbone_rms_error_percent_L"] == pytest.approx(100 * rms / L, rel=1e-12)
    assert errors["tip_position_error_max_mm"] == pytest.approx(5.0, rel=1e-12)
    assert abs(errors["tip_orientation_error_max_deg"] - 0.5) < 1e-9


@pytest.mark.parametrize("degrees", [1e-7, 0.5, 90.0, 179.9, 180.0 - 1e-7])
def test_rotation_angle_is_accurate_at_every_angle(degrees):
    rot = rot_axis([0.3, -0.4, 0.87], math.radians(degrees))
    assert abs(math.degrees(float(rotation_angle(rot))) - degrees) < 1e-9
    base = rot_axis([1, 1, 0], 1.0)
    p, _ = _straight(1)
    errors = shape_errors(p, base[None], p, (base @ rot)[None], L)
    assert abs(errors["tip_orientation_error_max_deg"] - degrees) < 1e-9


def test_quaternions_give_the_same_rotations_and_errors():
    angle, axis = 0.7, np.array([2.0, -1.0, 2.0]) / 3.0
    q = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
    np.testing.assert_allclose(rotations_from_quaternions(q), rot_axis(axis, angle), atol=1e-15)
    np.testing.assert_allclose(rotations_from_quaternions(3.0 * q[None, None])[0, 0],
                               rot_axis(axis, angle), atol=1e-15)  # normalized
    p, r = _straight(1)
    errors = shape_errors(p, q[None], p, r, L)
    assert abs(errors["tip_orientation_error_max_deg"] - math.degrees(angle)) < 1e-9
    with pytest.raises(ValueError):
        shape_errors(p, np.zeros((1, 5)), p, r, L)


# ---- off_axis_rms ------------------------------------------------------------------------------

def test_off_axis_rms_scores_only_the_components_the_reference_holds_constant():
    scenario = get_scenario("torsion", load_arm("hydrogel"))
    times = np.linspace(0.0, 120.0, 13)
    reference, _, _ = scenario.evaluate(times, np.arange(1, N + 1))
    strain = reference.copy()
    strain[..., 3] += 0.1  # a gravity sag in ux, 1/m
    strain[..., 2] += np.where(np.arange(N) % 2 == 0, 0.02, -0.02)  # +-0.02 in vz
    strain[..., 5] += 5.0  # uz varies in the reference: not off-axis
    rms = off_axis_rms(strain, reference)
    assert set(rms) == {"vx", "vy", "vz", "ux", "uy"}
    assert rms["ux"] == pytest.approx(0.1, rel=1e-12)
    assert rms["vz"] == pytest.approx(0.02, rel=1e-12)
    assert rms["vx"] == rms["vy"] == rms["uy"] == 0.0
    bending, _, _ = get_scenario("bending", load_arm("hydrogel")).evaluate(
        times, np.arange(1, N + 1))
    assert set(off_axis_rms(bending, bending)) == {"vx", "vy", "vz", "uz"}


# ---- shape_metrics -----------------------------------------------------------------------------

def test_shape_metrics_scores_a_run_after_the_settling_time():
    scenario = get_scenario("torsion", load_arm("hydrogel"))
    times = np.linspace(0.0, 120.0, 25)
    s = node_s(scenario.arm.length, scenario.arm.n_nodes)
    positions = np.broadcast_to(np.stack([0 * s, 0 * s, s], -1), (times.size, N + 1, 3)).copy()
    twist = 30.0 * scenario.arm.length * np.cos(2 * math.pi / 120 * times)
    tip_q = np.stack([np.cos(twist / 2), 0 * twist, 0 * twist, np.sin(twist / 2)], -1)
    exact = shape_metrics(scenario, times, positions, tip_q)
    assert set(exact) == KEYS and max(exact.values()) < 1e-9
    positions[:3, -1, 0] += 0.002  # the first three samples are off by 2 mm at the tip
    tip_q[:3] = [1.0, 0.0, 0.0, 0.0]
    assert shape_metrics(scenario, times, positions, tip_q)["tip_position_error_max_mm"] == \
        pytest.approx(2.0, rel=1e-9)
    settled = shape_metrics(scenario, times, positions, tip_q, skip_before=times[3])
    assert max(settled.values()) < 1e-9
    whole_arm_q = np.repeat(tip_q[:, None], N + 1, axis=1)
    assert shape_metrics(scenario, times, positions, whole_arm_q, skip_before=times[3]) == settled
    with pytest.raises(ValueError, match="skip_before"):
        shape_metrics(scenario, times, positions, tip_q, skip_before=121.0)
