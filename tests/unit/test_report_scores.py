"""Scores that hide nothing (soft_arm.complete_scores, in soft_arm.report's metrics.json): an NRMSE
for every strain component, the zero-range ones included, and the shape inside the settling
window. Every expected value is worked out by hand from the series built here."""
from __future__ import annotations

import math

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen.scenarios import get_scenario
from soft_arm.complete_scores import nrmse_all_components, settling_rows, shape_settling
from soft_arm.metrics import nrmse
from soft_arm.shape import reference_backbone

T = 20


def _series(ranges: dict[tuple[int, int], float], errors: dict[tuple[int, int], float],
            nodes: int = 2):
    """(strain, reference) (T, nodes, 6): the reference alternates between 0 and ``ranges``
    [(node, component)] (its range), vz = 1 everywhere; the strain is the reference plus the
    constant ``errors`` [(node, component)] (its RMSE)."""
    reference = np.zeros((T, nodes, 6))
    reference[:, :, 2] = 1.0
    for (j, c), span in ranges.items():
        reference[1::2, j, c] += span
    strain = reference.copy()
    for (j, c), e in errors.items():
        strain[:, j, c] += e
    return strain, reference


def test_a_zero_range_component_is_divided_by_the_largest_range_of_its_kind():
    """ux varies by 2 at node 0 only, nothing else varies. u: ux at node 0 its own range (0.1 / 2
    = 5 %), ux at node 1 and uy, uz by the largest u range, 2 (0.3 / 2 = 15 %, mean 10 %; uy
    0.2 / 2 = 10 %). v has no range anywhere: the u range x L = 2 x 0.5 = 1 (vx 0.05 / 1 = 5 %).
    The paper's NRMSE of the same series stays ux at node 0 alone: 5 %."""
    strain, reference = _series({(0, 3): 2.0}, {(0, 3): 0.1, (1, 3): 0.3, (0, 4): 0.2,
                                                (1, 4): 0.2, (0, 0): 0.05, (1, 0): 0.05})
    out = nrmse_all_components(strain, reference, length=0.5)
    got = out["nrmse_percent_all_components"]
    want = {"vx": 5.0, "vy": 0.0, "vz": 0.0, "ux": 10.0, "uy": 10.0, "uz": 0.0}
    assert got.keys() == want.keys()
    for c, v in want.items():
        assert got[c] == pytest.approx(v, rel=1e-12, abs=1e-12), c
    norm = out["nrmse_all_components_normalization"]
    assert norm["ux"]["nodes_with_own_range"] == 1 and norm["uy"]["nodes_with_own_range"] == 0
    assert norm["uy"]["zero_range_divisor"] == pytest.approx(2.0)
    assert norm["vx"]["zero_range_divisor"] == pytest.approx(1.0)
    assert "x L" in norm["vx"]["zero_range_divisor_is"]
    paper = nrmse(strain, reference, np.array([1, 2]))
    assert set(paper) == {"ux"} and paper["ux"].mean_percent == pytest.approx(5.0, rel=1e-12)


def test_shears_curvature_error_is_scored_through_the_arms_length():
    """Shear: vx, vy vary (range 8), u never: u is divided by the v range / L = 8 / 0.04 =
    200 1/m, so an ux error of 9 1/m is 4.5 %; vy's own range scores its 0.08 as 1 %."""
    strain, reference = _series({(0, 0): 8.0, (1, 0): 8.0, (0, 1): 8.0, (1, 1): 8.0},
                                {(0, 3): 9.0, (1, 3): 9.0, (0, 1): 0.08, (1, 1): 0.08})
    got = nrmse_all_components(strain, reference, length=0.04)["nrmse_percent_all_components"]
    assert got["ux"] == pytest.approx(4.5, rel=1e-12)
    assert got["vy"] == pytest.approx(1.0, rel=1e-12)
    assert got["uy"] == got["uz"] == got["vx"] == 0.0
    assert got["vz"] == 0.0  # vz has no range of its own: by the largest v range, error 0


def test_unknown_length_or_no_range_at_all_leave_the_figure_null_with_the_reason():
    strain, reference = _series({(0, 3): 2.0}, {(0, 0): 0.05})
    out = nrmse_all_components(strain, reference, length=None)
    assert out["nrmse_percent_all_components"]["vx"] is None
    assert "length is unknown" in out["nrmse_all_components_normalization"]["vx"][
        "zero_range_divisor_is"]
    assert out["nrmse_percent_all_components"]["uy"] == 0.0  # u has its range: no length needed
    strain, reference = _series({}, {(0, 3): 0.1})
    out = nrmse_all_components(strain, reference, length=0.5)
    assert all(v is None for v in out["nrmse_percent_all_components"].values())


def test_a_sample_not_recorded_is_left_out_not_counted_as_zero():
    """Samples 2-5 of node 0 not recorded (NaN): they drop out of its RMSE (0.1) and its range (2:
    both values still occur): 5 %, and node 1 (no error) 0 %."""
    strain, reference = _series({(0, 3): 2.0}, {(0, 3): 0.1})
    strain[2:6, 0, 3] = np.nan
    got = nrmse_all_components(strain, reference, 0.5)["nrmse_percent_all_components"]
    assert got["ux"] == pytest.approx((5.0 + 0.0) / 2, rel=1e-12)


def test_the_shape_inside_the_settling_window_is_scored_and_after_it_is_not():
    """Extension (a straight arm: the tip frame is the base's): the recorded backbone is the
    reference shifted sideways by d and its tip turned by theta about x inside the settling
    window, exact after it. shape_settling: backbone d / L, tip theta; the samples it scores
    are those the scored window skips, t_0 excluded."""
    arm = load_arm("hydrogel")
    scenario = get_scenario("extension", arm)
    dt, settling = arm.dt, 1.0
    times = np.arange(31) * dt
    positions, rotations = reference_backbone(scenario, times)
    np.testing.assert_allclose(rotations[:, -1], np.broadcast_to(np.eye(3), (31, 3, 3)),
                               atol=1e-12)
    inside = settling_rows(times, settling, dt)
    assert np.flatnonzero(inside).tolist() == list(range(1, 10))  # 0.1 .. 0.9 s
    d, theta = 0.2e-3, math.radians(0.7)
    p = positions.copy()
    p[inside, :, 0] += d
    q = np.tile([1.0, 0.0, 0.0, 0.0], (31, 1))
    q[inside] = [math.cos(theta / 2), math.sin(theta / 2), 0.0, 0.0]
    p[0, :, 0] += 10 * d  # t_0, the initial condition: never scored
    shape, why = shape_settling(scenario, times, p, q, settling, dt)
    assert why is None
    assert shape["backbone_max_error_percent_L"] == pytest.approx(100 * d / arm.length, rel=1e-6)
    assert shape["backbone_rms_error_percent_L"] == pytest.approx(100 * d / arm.length, rel=1e-6)
    assert shape["tip_orientation_error_max_deg"] == pytest.approx(0.7, rel=1e-9)
    none, why = shape_settling(scenario, times, p, q, 0.0, dt)
    assert none is None and "no settling window" in why
    p[inside] = np.nan
    none, why = shape_settling(scenario, times, p, q, settling, dt)
    assert none is None and "whole backbone" in why


def test_the_report_gives_every_component_and_says_why_the_settling_shape_is_missing(
        tmp_path, monkeypatch):
    """The known bag of test_report (ux varies by node, its error 0.01 cos 3t; nothing else
    varies or errs) with an uy error of 0.02 added: ux as the paper's figure, uy 0.02 over the
    largest ux range; v null (the bag's description gives no length); no scenario, so no shape,
    inside the settling window or after it."""
    pytest.importorskip("rclpy")
    import test_report as known

    from soft_arm.report import metrics_from_series, read_series

    base = known.known_run

    def with_uy_error():
        times, nodes, reference, strain = base()
        strain = strain.copy()
        strain[:, :, 4] += 0.02
        return times, nodes, reference, strain

    monkeypatch.setattr(known, "known_run", with_uy_error)
    _, _, reference, _ = known.write_bag(tmp_path / "bag", False)
    m = metrics_from_series(read_series(tmp_path / "bag"), allow_no_scenario=True)
    got = m["nrmse_percent_all_components"]
    assert got["ux"] == pytest.approx(m["nrmse_percent"]["ux"], rel=1e-12)
    r = reference[1:, :, 3]
    assert got["uy"] == pytest.approx(100 * 0.02 / np.ptp(r, axis=0).max(), rel=1e-9)
    assert got["uz"] == 0.0 and got["vx"] is None and got["vz"] is None
    assert set(m["nrmse_percent"]) == {"ux"}  # the paper's figure is unchanged
    assert m["shape_settling"] is None and "shape_settling" in m["not_computed"]


def test_the_settling_shape_is_scored_against_the_reference_as_published_with_its_ramp_in():
    """Inside the settling window the arm is asked to follow the ramped reference (from the
    undeformed strain at t_0 to the paper's at the ramp's end), so that is what shape_settling
    compares with; the scored figures keep the paper's reference."""
    from types import SimpleNamespace

    from soft_arm.report import scored_scenario

    info = {"scenario": "bending", "amplitude_scale": 1.0, "ramp_time": 2.0, "duration": 30.0,
            "dt": 0.1, "arm": "hydrogel", "actuation": "active_stress", "n_nodes": 16,
            "tip_radius": 0.0005}
    series = SimpleNamespace(scenario=info)
    paper, ramped = scored_scenario(series), scored_scenario(series, ramped=True)
    nodes = np.arange(17)
    undeformed = np.broadcast_to([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (1, 17, 6))
    np.testing.assert_allclose(ramped.evaluate(np.array([0.0]), nodes)[0], undeformed,
                               atol=1e-12)
    assert np.abs(paper.evaluate(np.array([0.0]), nodes)[0] - undeformed).max() > 1.0
    late = np.array([2.0, 7.3])
    np.testing.assert_allclose(ramped.evaluate(late, nodes)[0], paper.evaluate(late, nodes)[0],
                               atol=1e-12)


def test_the_report_scores_the_settling_window_against_the_ramped_backbone():
    """A run that follows the published reference exactly (its backbone the ramped reference's
    inside the settling window, the paper's after it: the two are equal from the ramp's end):
    the report's shape_settling is zero, where the paper's reference from t_0 would put the
    resting start far off."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from soft_arm import report

    info = {"scenario": "bending", "amplitude_scale": 1.0, "ramp_time": 0.5, "duration": 6.0,
            "dt": 0.1, "arm": "hydrogel", "actuation": "active_stress", "n_nodes": 16,
            "tip_radius": 0.0005}
    holder = SimpleNamespace(scenario=info)
    paper, ramped = report.scored_scenario(holder), report.scored_scenario(holder, ramped=True)
    times = np.arange(21) * 0.1  # settling: a sixth of the 6 s run, 1 s
    positions, rotations = reference_backbone(ramped, times)
    quaternions = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_quat(
        scalar_first=True).reshape(21, 17, 4)
    series = SimpleNamespace(scenario=info, description={}, n_nodes=16, n_segments=8,
                             time=times, strain=paper.evaluate(times, np.arange(17))[0],
                             positions=positions, quaternions=quaternions, mass=None)
    metrics, _ = report._node_metrics(series, paper)
    settling = metrics["shape_settling"]
    assert settling["backbone_max_error_percent_L"] < 1e-9, settling
    assert settling["tip_orientation_error_max_deg"] < 1e-6, settling
    against_paper, _ = shape_settling(paper, times, positions, quaternions, 1.0, 0.1)
    assert against_paper["backbone_max_error_percent_L"] > 1.0, against_paper
