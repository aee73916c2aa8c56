"""reference_gen.scenarios: the paper's eqs. 23-28 with our readings (DESIGN.md section 5)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from arm_interface.description import ArmDescription, Environment, Material
from reference_gen.scenarios import (
    SCENARIOS,
    SegmentReference,
    arm_reference,
    default_amplitude_scale,
    get_scenario,
    similar_shape_amplitude_scale,
)


def hydrogel(scale: float = 1.0, n_nodes: int = 80) -> ArmDescription:
    """Table I's hydrogel arm, dimensions times ``scale``."""
    return ArmDescription(name=f"hydrogel_x{scale:g}", length=0.045 * scale,
                          base_radius=0.003 * scale, tip_radius=0.0005 * scale,
                          material=Material(density=1300.0, youngs_modulus=0.6e6),
                          environment=Environment(fluid_density=1000.0), n_nodes=n_nodes,
                          damping_time=1.0)


TIMES = (0.0, 0.37, 13.0, 61.2, 99.9)


def expected_strain(name: str, t: float, k: int, N: int, L: float, a: float = 1.0) -> list[float]:
    """The paper's formula (with our readings) written out per node, independently."""
    s = k * L / N
    if name == "bending":
        f = s / L if k <= N / 2 else (s - L) / L
        w = 2 * math.pi / 120
        return [0, 0, 1, a * 30 * f * math.sin(w * t), a * 40 * f * math.cos(w * t), 0]
    if name == "torsion":
        return [0, 0, 1, 0, 0, a * 60 * (s / L) * math.cos(2 * math.pi / 120 * t)]
    if name == "shear":
        w = 2 * math.pi * (1 / (2 * math.pi)) / L
        v = a * 4 * math.sin(w * (t - 1 + s / L))
        return [v, v, 1, 0, 0, 0]
    if name == "extension":
        return [0, 0, 0.75 + 0.25 * math.cos(2 * math.pi / 120 * t), 0, 0, 0]
    raise AssertionError(name)


@pytest.mark.parametrize("name", SCENARIOS)
def test_reference_matches_paper_equation(name):
    arm = hydrogel()
    scenario = get_scenario(name, arm)
    nodes = np.array([1, 7, 39, 40, 41, 42, 63, 80])
    for t in TIMES:
        ref = scenario.reference(t, nodes)
        assert ref.strain.shape == (len(nodes), 6) and ref.nodes == tuple(nodes) and ref.t == t
        want = np.array([expected_strain(name, t, int(k), 80, 0.045) for k in nodes])
        np.testing.assert_allclose(ref.strain, want, rtol=1e-12, atol=1e-12)


def test_bending_branch_switch_at_half():
    ref = get_scenario("bending", hydrogel()).reference(30.0, [40, 41])
    # omega t = pi/2: ux = 30 f; f = 0.5 at k = 40, (41/80 - 1) at k = 41
    np.testing.assert_allclose(ref.strain[:, 3], [15.0, 30 * (41 / 80 - 1)], rtol=1e-12)


@pytest.mark.parametrize("name", SCENARIOS)
def test_area_rule_is_inverse_norm_of_v(name):
    scenario = get_scenario(name, hydrogel())
    nodes = np.arange(1, 81)
    for t in TIMES:
        ref = scenario.reference(t, nodes)
        v = ref.strain[:, :3]
        np.testing.assert_allclose(ref.area_scale, 1 / np.sqrt((v**2).sum(axis=1)), rtol=1e-14)
        np.testing.assert_allclose(scenario.area_scale(t, nodes), ref.area_scale, rtol=1e-14)
        if name in ("bending", "torsion"):
            np.testing.assert_array_equal(ref.area_scale, 1.0)
        if name == "extension":
            np.testing.assert_allclose(ref.area_scale, 1 / ref.strain[:, 2], rtol=1e-14)
        if name == "shear":
            vx = ref.strain[:, 0]
            np.testing.assert_allclose(ref.area_scale, 1 / np.sqrt(2 * vx**2 + 1), rtol=1e-14)
            assert np.all(np.isfinite(ref.area_scale))  # A0/sqrt(vx^2+vy^2) would blow up


@pytest.mark.parametrize("name", SCENARIOS)
def test_derivatives_match_finite_differences(name):
    scenario = get_scenario(name, hydrogel())
    nodes = np.arange(1, 81)
    h = 1e-3 / scenario.frequency  # a small fraction of a radian of phase
    for t in (0.5, 17.3, 88.0):
        x_m, xt_m, _ = scenario.evaluate(t - h, nodes)
        _, xt, xtt = scenario.evaluate(t, nodes)
        x_p, xt_p, _ = scenario.evaluate(t + h, nodes)
        scale_x = max(np.abs(xt).max(), 1e-300)
        np.testing.assert_allclose((x_p - x_m) / (2 * h), xt, atol=1e-6 * scale_x)
        scale_v = max(np.abs(xtt).max(), 1e-300)
        np.testing.assert_allclose((xt_p - xt_m) / (2 * h), xtt, atol=1e-6 * scale_v)
        assert np.abs(xt).max() > 0  # every scenario moves


def test_evaluate_time_series_matches_pointwise():
    scenario = get_scenario("bending", hydrogel())
    times = np.linspace(0, 120, 7)
    strain, rate, accel = scenario.evaluate(times, [3, 50])
    assert strain.shape == rate.shape == accel.shape == (7, 2, 6)
    for i, t in enumerate(times):
        ref = scenario.reference(t, [3, 50])
        np.testing.assert_array_equal(strain[i], ref.strain)
        np.testing.assert_array_equal(accel[i], ref.strain_accel)


def test_tapers_and_durations():
    arm = hydrogel()
    durations = {"bending": 120.0, "torsion": 120.0, "shear": 12.0, "extension": 120.0}
    for name in SCENARIOS:
        scenario = get_scenario(name, arm)
        assert scenario.name == name and scenario.duration == durations[name]
        if name == "shear":
            assert scenario.arm.tip_radius == scenario.arm.base_radius == arm.base_radius
            assert scenario.frequency == pytest.approx(1 / 0.045)  # 2 pi c / L, c = 1/(2 pi)
        else:
            assert scenario.arm == arm
            assert scenario.frequency == pytest.approx(2 * math.pi / 120)
    assert get_scenario("bending", arm, duration=20.0).duration == 20.0


def test_unknown_name_and_override_raise_clearly():
    with pytest.raises(ValueError) as err:
        get_scenario("twist", hydrogel())
    for name in SCENARIOS:
        assert name in str(err.value)
    assert "twist" in str(err.value)
    with pytest.raises(ValueError, match="amplitude_scale"):
        get_scenario("bending", hydrogel(), amplitude=2.0)
    with pytest.raises(ValueError, match="> 0"):
        get_scenario("shear", hydrogel(), amplitude_scale=-1.0)
    with pytest.raises(ValueError, match="< 2"):
        get_scenario("extension", hydrogel(), amplitude_scale=2.0)


def test_bad_nodes_and_times_raise():
    scenario = get_scenario("torsion", hydrogel())
    with pytest.raises(ValueError, match="0..80"):
        scenario.reference(1.0, [81])
    with pytest.raises(ValueError, match="integers"):
        scenario.reference(1.0, [1.5])
    with pytest.raises(ValueError, match="scalar"):
        scenario.reference(np.array([1.0, 2.0]), [1])
    with pytest.raises(ValueError, match="finite"):
        scenario.evaluate(np.nan, [1])


def bending_angle(scenario, t: float) -> float:
    """Integral of ux over the first half of the arm (rad): the shape, independent of size."""
    arm = scenario.arm
    nodes = np.arange(1, arm.n_nodes // 2 + 1)
    return float(scenario.reference(t, nodes).strain[:, 3].sum() * arm.ds)


def test_silicone_scaling_follows_the_paper_by_default():
    small, big = hydrogel(1.0), hydrogel(10.0)
    for name in ("bending", "torsion", "shear"):
        assert default_amplitude_scale(name, small) == pytest.approx(1.0)
        assert default_amplitude_scale(name, big) == pytest.approx(10.0)
    assert default_amplitude_scale("extension", big) == 1.0
    b_small, b_big = get_scenario("bending", small), get_scenario("bending", big)
    np.testing.assert_allclose(b_big.reference(30.0, [20]).strain[0, 3],
                               10 * b_small.reference(30.0, [20]).strain[0, 3], rtol=1e-12)
    # geometric similarity on request: the same bending angle on both arms
    assert similar_shape_amplitude_scale("bending", big) == pytest.approx(0.1)
    assert similar_shape_amplitude_scale("shear", big) == 1.0
    similar = get_scenario("bending", big,
                           amplitude_scale=similar_shape_amplitude_scale("bending", big))
    assert bending_angle(similar, 30.0) == pytest.approx(bending_angle(b_small, 30.0), rel=1e-12)
    # shear: omega 10x smaller by lambda = L alone; amplitude 4 x 10 = 40 (the paper's x10)
    s_small, s_big = get_scenario("shear", small), get_scenario("shear", big)
    assert s_big.frequency == pytest.approx(s_small.frequency / 10)
    peak = np.abs(s_big.evaluate(np.linspace(0, 12, 2001), [40])[0][:, 0, 0]).max()
    assert peak == pytest.approx(40.0, rel=1e-3)
    # explicit overrides: the paper's literal x10, and a frequency factor
    literal = get_scenario("bending", big, amplitude_scale=10.0)
    np.testing.assert_allclose(literal.reference(30.0, [20]).strain[0, 3],
                               10 * b_small.reference(30.0, [20]).strain[0, 3], rtol=1e-12)
    weak = get_scenario("shear", big, amplitude_scale=0.25, frequency_scale=0.5)
    assert weak.frequency == pytest.approx(s_big.frequency / 2)
    t = 3.3
    want = 0.25 * 4 * math.sin(weak.frequency * (t - 1 + 40 / 80))
    assert weak.reference(t, [40]).strain[0, 0] == pytest.approx(want, rel=1e-12)
    assert weak.reference(t, [40]).strain[0, 2] == 1.0


def test_extension_amplitude_scales_the_deviation_from_undeformed():
    ext = get_scenario("extension", hydrogel(), amplitude_scale=1.5)
    ref = ext.reference(60.0, [5])  # cos = -1: vz = 1 - 0.5 * 1.5
    assert ref.strain[0, 2] == pytest.approx(0.25, rel=1e-12)
    assert ref.area_scale[0] == pytest.approx(4.0, rel=1e-12)
    assert ext.reference(0.0, [5]).strain[0, 2] == 1.0


def test_whole_arm_reference_and_segment_slices():
    arm = hydrogel(n_nodes=40).replace(n_segments=8)
    scenario = get_scenario("bending", arm)
    whole = arm_reference(scenario, 12.5)
    assert whole.nodes == tuple(range(41)) and whole.strain.shape == (41, 6)
    assert whole.area_scale.shape == (41,)
    np.testing.assert_array_equal(whole.strain[0], [0, 0, 1, 0, 0, 0])  # s = 0 branch
    for k in range(1, 9):
        seg = scenario.segment_reference(k, 12.5)
        assert seg.nodes == tuple(arm.segment_nodes(k))
        piece = whole.select(seg.nodes)
        np.testing.assert_array_equal(piece.strain, seg.strain)
        np.testing.assert_array_equal(piece.strain_rate, seg.strain_rate)
        np.testing.assert_array_equal(piece.area_scale, seg.area_scale)
    with pytest.raises(ValueError, match="not in this reference"):
        scenario.segment_reference(1, 0.0).select([6])


def test_segment_reference_validates():
    z = np.zeros((2, 6))
    with pytest.raises(ValueError, match=r"\(2, 6\)"):
        SegmentReference(0.0, (1, 2), np.zeros((3, 6)), z, z, np.ones(2))
    with pytest.raises(ValueError, match="non-finite"):
        SegmentReference(0.0, (1, 2), np.full((2, 6), np.nan), z, z, np.ones(2))
    with pytest.raises(ValueError, match="area_scale"):
        SegmentReference(0.0, (1, 2), z, z, z, np.array([1.0, 0.0]))
    ref = SegmentReference(0.0, (1, 2), z, z, z, np.ones(2))
    with pytest.raises(ValueError):
        ref.strain[0, 0] = 1.0  # read-only: a reference cannot be edited behind a controller
