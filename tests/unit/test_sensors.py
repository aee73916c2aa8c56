"""Sensor model (cosserat_sim.sensors): noise, bias, quantization, drops, rates, sparse spans."""
import numpy as np
import pytest

from cosserat_sim.sensors import SensorModel, SensorSettings, sensed_spans, span_channel_name

SEGMENTS = [tuple(range(1, 11)), tuple(range(11, 21))]


def _state(seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((21, 6)), rng.standard_normal((21, 6))


def test_ideal_sensor_publishes_the_true_state_of_its_own_segment_only():
    strain, rate = _state()
    out = SensorModel(SensorSettings(), SEGMENTS).measure(0.3, strain, rate)
    assert [m.segment for m in out] == [1, 2]
    np.testing.assert_array_equal(out[1].strain, strain[11:21])
    np.testing.assert_array_equal(out[1].rate, rate[11:21])
    assert out[1].spans == tuple((j, j) for j in range(11, 21))
    assert SensorSettings(seed=4).ideal and not SensorSettings(bias=0.1).ideal


def test_noise_has_the_configured_sigma_per_component_and_is_seeded():
    sigma = (0.0, 0.01, 0.02, 1.0, 2.0, 0.0)
    strain, rate = np.zeros((21, 6)), np.zeros((21, 6))
    model = SensorModel(SensorSettings(noise_sigma=sigma, seed=3), SEGMENTS)
    samples = np.array([model.measure(0.0, strain, rate)[0].strain for _ in range(2000)])
    np.testing.assert_allclose(samples.reshape(-1, 6).std(axis=0), sigma, rtol=0.05, atol=1e-12)
    again = SensorModel(SensorSettings(noise_sigma=sigma, seed=3), SEGMENTS)
    np.testing.assert_array_equal(again.measure(0.0, strain, rate)[0].strain, samples[0])


def test_bias_and_quantization():
    strain, rate = _state()
    m = SensorModel(SensorSettings(bias=0.5, quantization=(0.25,) * 3 + (0.0,) * 3),
                    SEGMENTS).measure(0.0, strain, rate)[0]
    np.testing.assert_allclose(m.strain[:, 3:], strain[1:11, 3:] + 0.5)
    np.testing.assert_allclose(m.strain[:, :3], np.round((strain[1:11, :3] + 0.5) / 0.25) * 0.25)


def test_drops_are_per_segment_with_the_configured_probability_and_rates_optional():
    strain, rate = _state()
    model = SensorModel(SensorSettings(drop_probability=0.2, publish_rates=False, seed=1),
                        SEGMENTS)
    samples = [model.measure(0.1 * i, strain, rate) for i in range(1000)]
    lost = np.mean([m is None for s in samples for m in s])
    assert 0.17 < lost < 0.23 and model.dropped == sum(m is None for s in samples for m in s)
    assert all(m.rate is None for s in samples for m in s if m is not None)


def test_sparse_channels_are_means_over_equal_spans_of_the_segment():
    assert sensed_spans(range(1, 11), 1) == ((1, 10),)
    assert sensed_spans(range(11, 21), 2) == ((11, 15), (16, 20))
    assert sensed_spans(range(1, 11), 3) == ((1, 3), (4, 7), (8, 10))
    with pytest.raises(ValueError):
        sensed_spans(range(1, 11), 11)
    strain, rate = _state()
    m = SensorModel(SensorSettings(sensed_nodes_per_segment=2), SEGMENTS).measure(0, strain, rate)
    np.testing.assert_allclose(m[1].strain, [strain[11:16].mean(0), strain[16:21].mean(0)])
    assert span_channel_name((11, 15), "ux") == "11-15/ux" and span_channel_name((3, 3), "vx") \
        == "3/vx"


@pytest.mark.parametrize("bad", [dict(noise_sigma=-1.0), dict(drop_probability=1.0),
                                 dict(sensed_nodes_per_segment=0), dict(bias=(1.0, 2.0))])
def test_bad_settings_are_rejected(bad):
    with pytest.raises(ValueError):
        SensorSettings(**bad)
