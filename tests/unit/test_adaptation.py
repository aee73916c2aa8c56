"""The adaptive feedforward (segment_controller.adaptation, LawOptions.adaptation_time): each
controller learns its own section's modulus scale from its own tracking error."""
import math

import numpy as np
import pytest

from arm_interface.config import load_arm
from segment_controller.adaptation import THETA_BOUNDS, FeedforwardAdaptation
from segment_controller.law import GAIN_PRESETS, LawOptions, SegmentController

DT, P, I = 0.1, 1.0, 1.0


def _error_model_loop(theta_true: float, demand: np.ndarray, adaptation_time: float = 8.0,
                      noise: float = 0.0, seed: int = 4):
    """The error model itself, to the letter: a stress error (theta* - theta) w through the
    sampled PI loop, (1 + p + i dt) e_k = d_k - i I_{k-1}; the adaptation sees only e (plus
    white measurement noise of sigma ``noise``) and w."""
    rng = np.random.default_rng(seed)
    adapt = FeedforwardAdaptation(adaptation_time, DT, np.full(6, P), np.full(6, I))
    integral = np.zeros(demand.shape[1:])
    history = []
    for w in demand:
        d = (theta_true - adapt.scale) * w
        e = (d - I * integral) / (1.0 + P + I * DT)
        integral += DT * e
        adapt.update(e + noise * rng.standard_normal(e.shape), w)
        history.append(adapt.scale.copy())
    return np.array(history)


def _slow_demand(steps: int = 1200) -> np.ndarray:
    """(steps, 10, 6) torsion- and extension-like demands at 10 nodes, period 120 s."""
    t = np.arange(steps) * DT
    s = np.linspace(0.1, 1.0, 10)
    demand = np.zeros((len(t), 10, 6))
    demand[:, :, 5] = 60.0 * s[None, :] * np.cos(2 * math.pi * t / 120.0)[:, None]
    demand[:, :, 2] = -0.25 + 0.25 * np.cos(2 * math.pi * t / 120.0)[:, None]
    return demand


def test_on_its_own_error_model_the_scale_converges_to_the_true_one():
    # a slow reference (the bending/torsion period, 120 s) at 10 nodes: the regime where the
    # integral alone lags and where a step without the augmented error ran away
    theta = _error_model_loop(0.3, _slow_demand())
    np.testing.assert_allclose(theta[-1, [2, 5]], 0.3, atol=1e-3)
    np.testing.assert_array_equal(theta[:, [0, 1, 3, 4]], 0.0)  # no demand: nothing learned
    assert theta[:, 5].max() <= 0.303  # no overshoot beyond 1 % on the way


def test_a_fast_reference_shortens_the_adaptation_time():
    from segment_controller.adaptation import REFERENCE_RADIANS

    t = np.arange(300) * DT  # 30 s
    demand = np.zeros((len(t), 10, 6))
    demand[:, :, 0] = 4.0 * np.sin(2.0 * t)[:, None]  # 2 rad/s
    adapt_history = _error_model_loop(0.3, demand)
    assert abs(adapt_history[-1, 0] - 0.3) < 0.01
    # the same loop, its adaptation time read back: omega from the demand's own differences
    adapt = FeedforwardAdaptation(8.0, DT, np.full(6, P), np.full(6, I))
    times = []
    for w in demand:
        adapt.update(np.zeros_like(w), w)
        times.append(adapt.adaptation_times[0])
    omega = 2.0 * math.sin(2.0 * DT / 2.0) / DT  # what a backward difference sees of 2 rad/s
    expected = 8.0 / (1.0 + omega * 8.0 / REFERENCE_RADIANS)
    # its 1 s memory is a third of the period: the estimate swings with the phase, about right
    # on average
    assert np.mean(times[-100:]) == pytest.approx(expected, rel=0.1)
    slow = FeedforwardAdaptation(8.0, DT, np.full(6, P), np.full(6, I))
    for w in _slow_demand():
        slow.update(np.zeros_like(w), w)
    assert slow.adaptation_times[5] > 7.5  # 0.05 rad/s: barely shortened


def test_with_noisy_errors_the_scale_still_converges():
    # noise of sigma 1 (1/m) on uz, whose demand peaks at 60 1/m: 3 % of its range as in the
    # robustness table's noise_3pct, unfiltered here (the estimator filters it in the arm)
    demand = _slow_demand(2400)
    theta = _error_model_loop(0.3, demand, noise=1.0)
    deviation = np.abs(theta[-600:, 5] - 0.3)
    assert deviation.max() < 0.05 and deviation.mean() < 0.02, (deviation.max(), deviation.mean())
    noiseless = _error_model_loop(0.3, demand)
    assert np.abs(noiseless[-600:, 5] - 0.3).max() < 1e-3


def test_the_scale_stays_within_its_bounds():
    demand = np.ones((400, 4, 6))
    theta = _error_model_loop(10.0, demand, adaptation_time=0.5)
    assert theta.max() == pytest.approx(THETA_BOUNDS[1])
    theta = _error_model_loop(-10.0, demand, adaptation_time=0.5)
    assert theta.min() == pytest.approx(THETA_BOUNDS[0])


def test_the_closed_loop_learns_the_plants_modulus_and_tracks_better():
    from soft_arm.experiment import ClosedLoop, RunSettings, run, run_metrics

    for scale in (0.7, 1.3):
        settings = RunSettings(scenario="torsion", duration=60.0, plant_youngs_scale=scale,
                               law_options=LawOptions(adaptation_time=8.0))
        loop = ClosedLoop(settings)
        for _ in range(loop.n_steps):
            loop.step()
        for c in loop.controllers:
            assert c.adaptation.scale[5] == pytest.approx(scale - 1.0, abs=0.01), c.nodes
            assert abs(c.adaptation.scale[3]) < 0.05 and abs(c.adaptation.scale[4]) < 0.05
    # the same row with and without: the error the integral alone leaves is what goes
    settings = RunSettings(scenario="torsion", duration=60.0, plant_youngs_scale=1.3)
    without = run_metrics(run(settings))
    adapted = run_metrics(run(RunSettings(scenario="torsion", duration=60.0,
                                          plant_youngs_scale=1.3,
                                          law_options=LawOptions(adaptation_time=8.0))))
    assert adapted["nrmse_percent"]["uz"] < 0.5 * without["nrmse_percent"]["uz"]
    assert (adapted["shape"]["tip_orientation_error_max_deg"]
            < without["shape"]["tip_orientation_error_max_deg"])


def test_adaptation_needs_sampled_active_stress_and_a_valid_time():
    segment = load_arm("hydrogel").segment(1)
    gains = GAIN_PRESETS["integral"]
    with pytest.raises(ValueError, match="adaptation_time"):
        LawOptions(adaptation_time=-1.0)
    with pytest.raises(ValueError, match="sampled"):
        SegmentController(segment, gains, "implicit", options=LawOptions(adaptation_time=8.0))
    with pytest.raises(ValueError, match="adaptation_time"):
        FeedforwardAdaptation(0.0, DT, np.ones(6), np.ones(6))
    assert SegmentController(segment, gains).adaptation is None
