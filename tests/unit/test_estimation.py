"""Local estimator of one segment (segment_controller.estimation) and its place in the loop."""
import numpy as np
import pytest

from arm_interface.config import load_arm
from cosserat_sim.sensors import SegmentMeasurement, SensorSettings, sensed_spans
from segment_controller.estimation import EstimatorSettings, SegmentEstimator
from soft_arm.experiment import ClosedLoop, RunSettings

ARM = load_arm("hydrogel")
SEG = ARM.segment(2)  # nodes 11..20


def _filter(tf, bandwidth_memory=0.0):
    return EstimatorSettings(filter_time_constant=tf, curvature_filter_time_constant=tf,
                             bandwidth_memory=bandwidth_memory)


def _measure(t, strain, spans=None, rate=None):
    spans = spans or tuple((j, j) for j in SEG.nodes)
    return SegmentMeasurement(t, 2, spans, strain, rate)


def _reference(t):
    s = np.asarray(SEG.arc_length)[:, None]
    x = np.zeros((10, 6))
    x[:, 2] = 1.0
    x[:, 3:] = 500.0 * s / ARM.length * np.sin(3.0 * t)
    xt = np.zeros((10, 6))
    xt[:, 3:] = 1500.0 * s / ARM.length * np.cos(3.0 * t)
    return x, xt


def test_a_tracked_reference_is_estimated_without_lag_however_fast():
    est = SegmentEstimator(SEG, _filter(2.0))
    for i in range(50):
        x, xt = _reference(i * SEG.dt)
        xe, xte = est.update(_measure(i * SEG.dt, x), x, xt)
        np.testing.assert_allclose(xe, x, atol=1e-9)
        np.testing.assert_allclose(xte, xt, atol=1e-9)


def test_noise_is_filtered_and_a_constant_error_is_recovered():
    rng = np.random.default_rng(0)
    est = SegmentEstimator(SEG, _filter(1.0))
    errors, rates = [], []
    for i in range(600):
        x, xt = _reference(i * SEG.dt)
        y = x - 10.0 + rng.standard_normal(x.shape)  # true error xbar - x = 10, noise 1
        xe, xte = est.update(_measure(i * SEG.dt, y), x, xt)
        if i > 100:
            errors.append((x - xe)[:, 3:] - 10.0)
            rates.append((xt - xte)[:, 3:])
    assert abs(np.mean(errors)) < 0.1 and np.std(errors) < 0.5  # 1.0 unfiltered
    assert np.std(rates) < 1.0  # a backward difference of the noise has std sqrt(2)/dt = 14


@pytest.mark.parametrize("omega, filtered", [(0.05, True), (20.0, False)])
def test_the_filter_memory_is_limited_by_the_references_own_frequency(omega, filtered):
    """A 2 s filter on a 0.05 rad/s reference filters the noise; on a 20 rad/s one (omega dt = 2,
    the shear scenario's) the one on u is shortened to nothing: only the line fit over the nodes
    acts. The one on v is not shortened (the adaptation learns from v's unfiltered error)."""
    est = SegmentEstimator(SEG, _filter(2.0, bandwidth_memory=5.0))
    rng = np.random.default_rng(1)
    errors = []
    for i in range(300):
        t = i * SEG.dt
        x, xt = np.zeros((10, 6)), np.zeros((10, 6))
        x[:, 3], xt[:, 3] = np.sin(omega * t), omega * np.cos(omega * t)
        x[:, 0], xt[:, 0] = x[:, 3], xt[:, 3]
        xe, _ = est.update(_measure(t, x + rng.standard_normal(x.shape)), x, xt)
        if i > 100:
            errors.append((xe - x)[:, [3, 0]])
    spread, spread_v = np.std(np.array(errors), axis=(0, 1))  # unit noise; a line fit over 10
    assert spread_v < 0.2  # nodes alone leaves sqrt(2/10)
    if filtered:
        assert est.reference_frequency < 0.5 and spread < 0.2
    else:
        assert est.reference_frequency > 10.0 and 0.35 < spread < 0.55


def test_no_filter_passes_the_measurement_through():
    est = SegmentEstimator(SEG, _filter(0.0))
    x, xt = _reference(0.3)
    y = x + 0.25
    np.testing.assert_allclose(est.update(_measure(0.3, y), x, xt)[0], y)


def test_a_dropped_sample_is_bridged_by_prediction():
    est = SegmentEstimator(SEG, _filter(0.0))
    x, xt = _reference(0.0)
    est.update(_measure(0.0, x - 1.0), x, xt)
    est.update(_measure(0.1, x - 2.0), x, xt)  # the error grows 10 /s
    xe, _ = est.update(None, x, xt)
    np.testing.assert_allclose(x - xe, 3.0)
    assert est.predicted_only == 1


@pytest.mark.parametrize("k", [1, 2])
def test_sparse_channels_give_every_node_the_reference_shape_plus_the_error(k):
    """One channel: a uniform error is exact; two channels: an error linear in s is exact."""
    spans = sensed_spans(SEG.nodes, k)
    s = np.asarray(SEG.arc_length)
    x, xt = _reference(0.4)
    true_error = np.outer(1.0 + (k - 1) * 100.0 * s, np.ones(6))
    true = x - true_error
    means = np.array([true[SEG.nodes.index(a):SEG.nodes.index(b) + 1].mean(0) for a, b in spans])
    est = SegmentEstimator(SEG, EstimatorSettings())
    xe, _ = est.update(_measure(0.4, means, spans), x, xt)
    np.testing.assert_allclose(xe, true, rtol=1e-12, atol=1e-9)


def test_an_estimator_accepts_nothing_from_another_segment():
    est = SegmentEstimator(SEG, EstimatorSettings())
    x, xt = _reference(0.0)
    with pytest.raises(ValueError, match="not within its own nodes"):
        est.update(_measure(0.0, x[:1], ((20, 21),)), x, xt)
    with pytest.raises(ValueError, match="segment 3's measurement"):
        est.update(SegmentMeasurement(0.0, 3, ((21, 30),), x[:1], None), x, xt)


def test_in_the_loop_a_controller_depends_only_on_its_own_segments_measurement():
    """Perturb segment 3's measurement: segments 1, 2 and 4..8 command exactly the same."""
    settings = RunSettings(scenario="bending", duration=1.0, estimator=EstimatorSettings(),
                           sensors=SensorSettings(sensed_nodes_per_segment=2,
                                                  publish_rates=False, noise_sigma=1e-3))
    commands = []
    for perturb in (False, True):
        loop = ClosedLoop(settings)
        measure = loop.sensors.measure

        def tampered(t, strain, rate, measure=measure, perturb=perturb):
            out = measure(t, strain, rate)
            if perturb:
                m = out[2]
                out[2] = SegmentMeasurement(m.t, m.segment, m.spans, m.strain + 5.0, m.rate)
            return out

        loop.sensors.measure = tampered
        loop.step()  # one step: afterwards the shared plant differs, as it should
        commands.append(loop.offset.copy())
    rows3 = np.asarray(ARM.segment_nodes(3))
    others = np.setdiff1d(np.arange(1, ARM.n_nodes + 1), rows3)
    np.testing.assert_array_equal(commands[0][others], commands[1][others])
    assert not np.allclose(commands[0][rows3], commands[1][rows3])


def test_the_noise_level_is_measured_and_softens_only_the_curvature_feedback():
    """White noise of sigma on every node: the second difference along s gives the noise after
    the spatial projection (a line over 10 nodes: sigma sqrt(mean of the hat matrix's
    diagonal) = sigma sqrt(2/10)) as a share of the reference range; a smooth error gives
    nothing."""
    rng = np.random.default_rng(3)
    settings = EstimatorSettings(noise_memory=200.0)
    noisy, clean = SegmentEstimator(SEG, settings), SegmentEstimator(SEG, settings)
    ranges = []
    for est in (noisy, clean):
        est.widen_reference_range(np.stack([_reference(t)[0] for t in np.arange(0, 2.1, 0.01)]))
    sigma = 25.0  # 1.1 % of the u range after the projection
    for i in range(2000):
        t = i * SEG.dt
        x, xt = _reference(t)
        slow_error = 3.0 * np.sin(0.2 * t)
        noisy.update(_measure(t, x - slow_error + sigma * rng.standard_normal(x.shape)), x, xt)
        clean.update(_measure(t, x - slow_error), x, xt)
        ranges.append(x)
    u_range = np.ptp(np.array(ranges)[..., 3:], axis=(0, 1))
    expected = sigma * np.sqrt(2 / 10) / u_range
    np.testing.assert_allclose(noisy.noise_share[3:], expected, rtol=0.1)
    assert np.all(clean.noise_share[3:] < 1e-3 * expected)
    share0 = settings.curvature_noise_share
    np.testing.assert_allclose(noisy.feedback_scale[3:],
                               1 / (1 + (noisy.noise_share[3:] / share0) ** 2))
    assert np.all(noisy.feedback_scale[3:] < 0.5)
    np.testing.assert_array_equal(noisy.feedback_scale[:3], 1.0)  # v: no range, no softening
    np.testing.assert_allclose(clean.feedback_scale, 1.0, atol=1e-6)
    level = noisy.noise_share
    noisy.reset()  # a gap: the filter restarts, the sensors' noise level stays
    np.testing.assert_array_equal(noisy.noise_share, level)
    off = SegmentEstimator(SEG, EstimatorSettings(curvature_noise_share=0.0))
    for i in range(50):
        x, xt = _reference(i * SEG.dt)
        off.update(_measure(i * SEG.dt, x + sigma * rng.standard_normal(x.shape)), x, xt)
    np.testing.assert_array_equal(off.feedback_scale, 1.0)


def _line_fit(s, values):
    """Least-squares line in s through each column of values (n, k), at the nodes s (n,)."""
    return np.stack([np.polyval(np.polyfit(s, column, 1), s) for column in values.T], axis=1)


def test_the_adaptation_learns_from_the_unfiltered_error_on_v_and_the_filtered_one_on_u():
    """On v (no reference range: its filters as set, the error fully projected) the adaptation
    gets this sample's measured error projected onto a line in s, unfiltered in time; on u the
    filtered estimate."""
    rng = np.random.default_rng(5)
    est = SegmentEstimator(SEG, EstimatorSettings())
    assert est.adaptation_error is None
    for i in range(30):
        x, xt = _reference(i * SEG.dt)
        y = x - 0.5 + 0.1 * rng.standard_normal(x.shape)
        xe, _ = est.update(_measure(i * SEG.dt, y), x, xt)
    line = _line_fit(np.asarray(SEG.arc_length), (x - y)[:, :3])
    np.testing.assert_allclose(est.adaptation_error[:, :3], line, atol=1e-12)
    np.testing.assert_allclose(est.adaptation_error[:, 3:], (x - xe)[:, 3:], atol=1e-12)
    assert not np.allclose(est.adaptation_error[:, :3], (x - xe)[:, :3])  # v is filtered (0.2 s)
    est.update(None, x, xt)  # a gap: nothing to learn from
    assert est.adaptation_error is None


def _plain_filter(tf_v, tf_u):
    """The alpha-beta filter alone: memories as set, no bandwidth limit, no noise scaling."""
    return EstimatorSettings(filter_time_constant=tf_v, curvature_filter_time_constant=tf_u,
                             bandwidth_memory=0.0, curvature_noise_share=0.0,
                             filter_noise_share=0.0)


TF = np.array([0.5, 0.5, 0.5, 2.0, 2.0, 2.0])  # s, the memories on v and u of the tests below


def test_the_filter_answers_a_step_in_the_error_as_a_critically_damped_pair():
    """The error xbar - x steps from 0 to E after the first sample, the same at every node (the
    line in s holds it exactly). The estimate's error dynamics over one sample are
    [[1 - alpha, 1 - alpha], [-beta, 1 - beta]] on (E - e, (E_t - e_t) dt): trace 2 theta,
    determinant theta^2, a double pole at theta = exp(-dt / T_f). Its k-th power from (E, 0)
    gives e_k = E (1 - theta^k (1 - k (1 - theta))) and e_t,k = E k theta^(k-1) (1 - theta)^2 /
    dt."""
    dt = SEG.dt
    est = SegmentEstimator(SEG, _plain_filter(TF[0], TF[3]))
    x, xt = np.zeros((10, 6)), np.zeros((10, 6))
    x[:, 2] = 1.0
    step = np.array([0.01, -0.02, 0.03, 5.0, -7.0, 2.0])
    est.update(_measure(0.0, x), x, xt)
    theta = np.exp(-dt / TF)
    for k in range(1, 80):
        xe, xte = est.update(_measure(k * dt, x - step), x, xt)
        e = step * (1.0 - theta**k * (1.0 - k * (1.0 - theta)))
        e_t = step * k * theta ** (k - 1) * (1.0 - theta) ** 2 / dt
        np.testing.assert_allclose(x - xe, np.broadcast_to(e, x.shape), rtol=1e-9,
                                   atol=1e-12 * np.abs(step).max(), err_msg=f"sample {k}")
        np.testing.assert_allclose(xt - xte, np.broadcast_to(e_t, x.shape), rtol=1e-9,
                                   atol=1e-12 * np.abs(step).max(), err_msg=f"sample {k}")


def test_the_filter_follows_a_ramp_in_the_error_without_a_steady_lag():
    """The error grows at rate r from zero (a constant-rate model's own input): from (0, r dt)
    the same dynamics give the lag r dt k theta^(k+1) and the rate's shortfall
    r theta^k (1 + k (1 - theta)), both to zero: no steady-state lag."""
    dt = SEG.dt
    est = SegmentEstimator(SEG, _plain_filter(TF[0], TF[3]))
    x, xt = np.zeros((10, 6)), np.zeros((10, 6))
    x[:, 2] = 1.0
    r = np.array([0.02, 0.01, -0.03, 4.0, 1.0, -3.0])  # per s
    theta = np.exp(-dt / TF)
    for k in range(0, 400):
        xe, xte = est.update(_measure(k * dt, x - r * k * dt), x, xt)
        lag = r * dt * k * theta ** (k + 1)
        shortfall = r * theta**k * (1.0 + k * (1.0 - theta))
        np.testing.assert_allclose((x - xe) - r * k * dt, np.broadcast_to(-lag, x.shape),
                                   atol=1e-9 * np.abs(r).max(), err_msg=f"sample {k}")
        np.testing.assert_allclose((xt - xte) - r, np.broadcast_to(-shortfall, x.shape),
                                   atol=1e-9 * np.abs(r).max(), err_msg=f"sample {k}")
    np.testing.assert_allclose(x - xe, np.broadcast_to(r * k * dt, x.shape), rtol=1e-6)
    np.testing.assert_allclose(xt - xte, np.broadcast_to(r, x.shape), rtol=1e-6)


def test_clean_sensors_are_not_filtered_in_time_and_noisy_ones_are():
    settings = EstimatorSettings()  # T_f 0.2 s on v, 2 s on u; s_f = 0.002
    s_f, dt = settings.filter_noise_share, SEG.dt
    alpha, _ = settings.gains(dt, noise_share=np.array([np.nan] * 3 + [s_f] * 3))
    assert alpha[0] == pytest.approx(1 - np.exp(-dt / 0.2) ** 2)  # no range: as set
    assert alpha[3] == pytest.approx(1 - np.exp(-dt / 1.0) ** 2)  # r = 1: memory halved
    alpha, _ = settings.gains(dt, noise_share=np.zeros(6))
    np.testing.assert_array_equal(alpha, 1.0)  # no noise: no memory
    # in the loop (no bandwidth limit): a clean, slowly changing error is taken as measured,
    # the same error with noise is filtered, and without the noise scaling the clean one lags
    rng = np.random.default_rng(7)
    misfit = {}
    for name, sigma, share in (("clean", 0.0, s_f), ("noisy", 3.0, s_f), ("fixed", 0.0, 0.0)):
        est = SegmentEstimator(SEG, EstimatorSettings(bandwidth_memory=0.0,
                                                      filter_noise_share=share))
        est.widen_reference_range(np.stack([_reference(t)[0] for t in np.arange(0, 2.1, 0.01)]))
        out = []
        for i in range(600):
            t = i * dt
            x, xt = _reference(t)
            error = 3.0 * np.sin(0.2 * t)
            xe, _ = est.update(_measure(t, x - error + sigma * rng.standard_normal(x.shape)),
                               x, xt)
            if i > 300:
                out.append((x - xe)[:, 3:] - error)
        misfit[name] = float(np.sqrt(np.mean(np.square(out))))
    print(f"\n[noise-scaled filter] misfit {misfit}")
    assert misfit["clean"] < 1e-4 < 1e-2 < misfit["fixed"]
    assert misfit["noisy"] < 0.5 * 3.0 * np.sqrt(2 / 10)  # the projection alone leaves 1.34


def test_a_fast_error_is_not_taken_for_noise_where_every_node_is_sensed():
    """An error that changes fast in time but smoothly in s (shear's, omega dt = 2): with every
    node sensed the noise is measured along s and reads nothing; with two channels only the
    time difference is left, and it reads the error itself."""
    full, sparse = SegmentEstimator(SEG), SegmentEstimator(SEG)
    spans = sensed_spans(SEG.nodes, 2)
    for i in range(200):
        t = i * SEG.dt
        x, xt = _reference(t)
        y = x - 3.0 * np.sin(20.0 * t)
        full.update(_measure(t, y), x, xt)
        sparse.update(_measure(t, np.array([y[:5].mean(axis=0), y[5:].mean(axis=0)]), spans),
                      x, xt)
    assert np.all(full.noise_share[3:] < 1e-9)
    assert np.all(sparse.noise_share[3:] > 1e-3)
