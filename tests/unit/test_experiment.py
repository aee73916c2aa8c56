"""The in-process closed loop of `soft-arm run` (soft_arm.experiment), its metrics and figures."""
from __future__ import annotations

import json

import numpy as np
import pytest

from segment_controller.law import GAIN_PRESETS, ControlGains
from soft_arm.experiment import RunSettings, run
from soft_arm.metrics import nrmse
from soft_arm.run_cli import run_main

SHORT = dict(scenario="bending", arm="hydrogel", n_nodes=40, duration=20.0)


@pytest.mark.parametrize("timing", ["implicit", "sampled"])
def test_integral_gains_remove_the_gravity_error(timing):
    """Bending, hydrogel underwater, N = 40, 20 s. With the paper's gains the buoyant weight
    leaves ux about 5 % NRMSE (feedback only divides it by 1 + p); the integral term of the
    default gains removes most of it, in both timings."""
    paper = run(RunSettings(**SHORT, timing=timing, gains=GAIN_PRESETS["paper"])).metrics()
    ours = run(RunSettings(**SHORT, timing=timing, gains=GAIN_PRESETS["integral"])).metrics()
    assert 3.0 < paper["nrmse_percent"]["ux"] < 7.0
    assert ours["nrmse_percent"]["ux"] < 1.5
    assert ours["nrmse_percent"]["ux"] < 0.3 * paper["nrmse_percent"]["ux"]
    for m in (paper, ours):
        assert m["nrmse_percent"]["uy"] < 0.1
        assert m["solver"]["max_residual"] < 1e-9


def test_sampled_paper_gains_leave_an_alternating_mode_that_v_half_damps():
    """DESIGN.md 4: with the one-sample delay, p = v = 1 puts a pole at z = -1. The step-to-step
    alternation of the strain error shows it; v = 0.5 removes it."""
    def alternation(gains):
        r = run(RunSettings(**{**SHORT, "duration": 10.0}, timing="sampled", gains=gains))
        e = (r.strain - r.reference)[20:, 1:, 3]  # ux error after the start
        d2 = e[2:] - 2 * e[1:-1] + e[:-2]  # second difference: large for an alternating mode
        return np.abs(d2).max()

    marginal = alternation(GAIN_PRESETS["paper"])
    damped = alternation(ControlGains(v1=0.5, v2=0.5))
    assert damped < 0.2 * marginal


def test_failed_segment_is_passive_and_the_others_still_track():
    ok = run(RunSettings(**SHORT, timing="sampled"))
    failed = run(RunSettings(**SHORT, timing="sampled", fail_segment=3))
    arm = failed.arm
    rows = arm.segment_nodes(3)
    assert np.all(failed.actuation[1:, rows] == 0.0)
    assert np.any(ok.actuation[1:, rows] != 0.0)
    per_seg_ok = ok.metrics()["nrmse_percent_per_segment"]
    per_seg_failed = failed.metrics()["nrmse_percent_per_segment"]
    # the dead segment loses its bending; the base segments 1-2 keep tracking
    assert per_seg_failed["3"]["uy"] > 20 * per_seg_ok["3"]["uy"]
    for k in ("1", "2"):
        assert per_seg_failed[k]["uy"] < 1.0


def test_metrics_match_an_independent_nrmse(tmp_path):
    r = run(RunSettings(**{**SHORT, "duration": 5.0}, timing="implicit"))
    r.save(tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    data = np.load(tmp_path / "timeseries.npz")
    s, ref = data["strain"][1:, 1:], data["reference"][1:, 1:]
    # independent: per node RMSE / range, mean over nodes with a range
    c = 4  # uy
    rng = ref[:, :, c].max(0) - ref[:, :, c].min(0)
    keep = rng > 0
    want = np.mean(np.sqrt(np.mean((s[:, :, c] - ref[:, :, c]) ** 2, 0))[keep] / rng[keep]) * 100
    assert m["nrmse_percent_whole_run"]["uy"] == pytest.approx(want, rel=1e-12)
    # the scored figure skips the declared settling time (a sixth of this 5 s run from rest)
    settle = m["settings"]["settling_time_s"]
    assert settle == pytest.approx(5.0 / 6.0)
    late = data["time"][1:] >= settle - 1e-9
    s, ref = s[late], ref[late]
    rng = ref[:, :, c].max(0) - ref[:, :, c].min(0)
    keep = rng > 0
    want = np.mean(np.sqrt(np.mean((s[:, :, c] - ref[:, :, c]) ** 2, 0))[keep] / rng[keep]) * 100
    assert m["nrmse_percent"]["uy"] == pytest.approx(want, rel=1e-12)
    assert set(m["nrmse_percent_per_node"]["uy"]) == {str(j) for j in np.nonzero(keep)[0] + 1}
    assert m["settings"]["n_nodes"] == 40 and m["solver"]["steps"] == 50


def test_nrmse_rejects_bad_shapes():
    with pytest.raises(ValueError, match="must both be"):
        nrmse(np.zeros((3, 4, 6)), np.zeros((3, 5, 6)), np.arange(4))
    with pytest.raises(ValueError, match="zero length"):
        nrmse(np.zeros((0, 4, 6)), np.zeros((0, 4, 6)), np.arange(4))


def test_run_command_writes_metrics_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    assert run_main(["torsion", "--N", "40", "--duration", "3", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["nrmse_percent"]) == {"uz"}
    for name in ("snapshots.png", "actuation.png", "tracking.png", "timeseries.npz"):
        assert (out / name).stat().st_size > 1000
    assert "nrmse_percent" in capsys.readouterr().out


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="unknown scenario"):
        run(RunSettings(scenario="twist"))
    with pytest.raises(ValueError, match="timing"):
        run(RunSettings(timing="late"))
