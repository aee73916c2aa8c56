"""`soft-arm robustness` on a tiny subset (short runs; the table's figures are in docs)."""
import json

import numpy as np
import pytest

from soft_arm.robustness import (
    ADAPTATION_TIME,
    CASES,
    case_settings,
    main,
    noise_sigma,
    reference_ranges,
)


def test_every_case_is_a_valid_run_and_changes_what_it_says():
    for case in CASES:
        case_settings("bending", case, duration=1.0).validate()
    everything = case_settings("bending", "all_at_once", duration=1.0)
    assert everything.initial == "rest" and everything.plant_youngs_scale == 1.3
    assert everything.actuators.lag == 1.0 and everything.law_options.actuator_lag == 1.0
    assert everything.law_options.adaptation_time == ADAPTATION_TIME > 0.0
    s = everything.sensors
    assert not s.publish_rates and s.drop_probability == 0.05 and s.sensed_nodes_per_segment == 2
    assert case_settings("bending", "nominal").initial == "reference"
    assert case_settings("bending", "from_rest").sensors is None
    assert case_settings("bending", "lag_2s", baseline=True).law_options is None


def test_noise_is_a_share_of_each_components_reference_range():
    strain_range, _ = reference_ranges("torsion", duration=120.0)
    sigma = np.array(noise_sigma(strain_range, 0.01))
    assert sigma[5] == pytest.approx(0.01 * strain_range[5])
    np.testing.assert_allclose(sigma[3:5], sigma[5])  # zero-range ux, uy: the u range
    np.testing.assert_array_equal(sigma[:3], 0.0)  # no v range at all in torsion


def test_a_tiny_table_is_written(tmp_path):
    assert main(["--out", str(tmp_path), "--scenarios", "extension",
                 "--cases", "from_rest,all_at_once", "--duration", "1.5", "--jobs", "1"]) == 0
    rows = json.loads((tmp_path / "robustness.json").read_text())
    assert list(rows) == ["extension/from_rest", "extension/all_at_once"]
    for row in rows.values():
        assert set(row["nrmse_percent"]) == {"vz"}
        assert "tip_orientation_error_max_deg" in row["shape"]
    assert rows["extension/all_at_once"]["settings"]["sensors"]["sensed_nodes_per_segment"] == 2
    table = (tmp_path / "robustness.md").read_text()
    assert "extension/all_at_once" in table and "backbone" in table


def test_unknown_names_are_refused(tmp_path):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--cases", "nominal,bogus"])


def test_a_failed_step_is_retried_in_its_own_scheme_first():
    """Shear on a plant 30 % softer: the step to t = 2.2 s fails from the quadratic warm start.
    Its backward-Euler sub-steps (the last resort) put about twice the reference's shear into
    the arm (|xbar - x| 5.3 at one node, NRMSE 9.4 %); the same BDF-alpha step from a linear warm
    start converges and tracks."""
    from soft_arm.experiment import ClosedLoop

    loop = ClosedLoop(case_settings("shear", "E_x0.7", duration=2.4))
    worst, retried = 0.0, 0
    while loop.step_index < loop.n_steps:
        report = loop.step()
        retried += report.retries > 0
        t = loop.time_of(loop.step_index)
        if t > 2.05:
            error = loop.whole_reference(t)[1:, :2] - loop.sim.strains[1:, :2]
            worst = max(worst, float(np.abs(error).max()))
    print(f"\n[shear E x0.7 to 2.4 s] {retried} retried steps, max |vbar - v| after 2 s "
          f"{worst:.3f}")
    assert retried >= 1  # the case still exercises the retry
    assert worst < 0.2
