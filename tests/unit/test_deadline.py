"""segment_controller.deadline: a controller's own estimate of late answers (issue 9's
anti-windup), and the law's integral freeze it drives. No ROS."""
from __future__ import annotations

import numpy as np
import pytest

from segment_controller.deadline import DeadlineMonitor

DT = 0.01  # s, a 100 Hz real-time driver
DEADLINE = DT


def _rhythm(n, delays_s, offset_s=123.4):
    """(stamp s, wall s) of n samples taken up ``delays_s[i]`` after their delay-free arrival."""
    return [(i * DT, offset_s + i * DT + delays_s[i]) for i in range(n)]


def test_a_jittery_but_timely_rhythm_has_no_late_sample():
    rng = np.random.default_rng(1)
    delays = 0.0002 + 0.004 * rng.random(2000)  # 0.2 .. 4.2 ms transport and wake-up
    monitor = DeadlineMonitor(DEADLINE)
    late = [monitor.is_late(t, w) for t, w in _rhythm(2000, delays)]
    assert not any(late)
    assert monitor.late == 0 and 0.0 <= monitor.delay_s < 0.0045


def test_a_stall_marks_exactly_the_samples_answered_after_their_deadline():
    # stalled 57 ms from sample 500: samples 500..505 are taken up together at its end, 57, 47,
    # 37, 27, 17 and 7 ms behind; the offset estimate creeps 1 ms a sample (drift 0.1 x 10 ms),
    # so they count 56, 45, 34, 23, 12 and 1 ms: the first five are late
    delays = np.full(1000, 0.001)
    for j, i in enumerate(range(500, 506)):
        delays[i] = 0.001 + 0.057 - j * DT
    monitor = DeadlineMonitor(DEADLINE)
    late = [i for i, (t, w) in enumerate(_rhythm(1000, delays)) if monitor.is_late(t, w)]
    assert late == [500, 501, 502, 503, 504]
    assert monitor.late == 5


def test_a_driver_that_fell_behind_for_good_is_followed_within_half_a_second():
    # from sample 300 the driver's clock lags the wall by 50 ms (it skipped ticks): the first
    # samples after count as late until the offset estimate has risen by 40 ms at 0.1 s/s
    delays = np.full(2000, 0.001)
    delays[300:] += 0.050
    monitor = DeadlineMonitor(DEADLINE, drift=0.1)
    late = [i for i, (t, w) in enumerate(_rhythm(2000, delays)) if monitor.is_late(t, w)]
    assert late and late[0] == 300
    assert 0.3 <= len(late) * DT <= 0.45, len(late)
    assert late[-1] < 360 and late == list(range(300, late[-1] + 1))


def test_reset_forgets_the_offset():
    monitor = DeadlineMonitor(DEADLINE)
    monitor.is_late(0.0, 10.0)
    assert monitor.is_late(DT, 10.0 + DT + 0.05)  # 50 ms late
    monitor.reset()
    assert not monitor.is_late(2 * DT, 20.0)  # a new rhythm: its first sample sets the offset


@pytest.mark.parametrize("deadline, drift", [(0.0, 0.1), (-1.0, 0.1), (float("nan"), 0.1),
                                             (0.01, -0.1), (0.01, float("inf"))])
def test_bad_parameters_fail_with_their_name(deadline, drift):
    with pytest.raises(ValueError, match="deadline_s|drift"):
        DeadlineMonitor(deadline, drift)


def test_the_law_does_not_integrate_a_sample_answered_late():
    """command(integrate=False) leaves the error integral as it was; True adds dt (xbar - x)."""
    from arm_interface.config import load_arm
    from reference_gen.scenarios import get_scenario
    from segment_controller.law import DEFAULT_GAINS, GAIN_PRESETS, SegmentController

    arm = load_arm("hydrogel")
    scenario = get_scenario("bending", arm)
    nodes = arm.segment_nodes(2)
    law = SegmentController(arm.segment(2), GAIN_PRESETS[DEFAULT_GAINS], "sampled", "bdf")
    ref = [scenario.reference(i * arm.dt, nodes) for i in range(4)]
    law.reset(ref[0])
    x = np.asarray(ref[0].strain) - 0.01  # 0.01 short of the reference everywhere
    xt = np.zeros_like(x)
    law.command(x, xt, ref[0], ref[1])
    after_first = law.error_integral
    np.testing.assert_allclose(after_first, arm.dt * 0.01, rtol=1e-12)
    law.command(x, xt, ref[1], ref[2], integrate=False)
    np.testing.assert_array_equal(law.error_integral, after_first)
    law.command(x + (np.asarray(ref[2].strain) - np.asarray(ref[0].strain)), xt, ref[2], ref[3])
    np.testing.assert_allclose(law.error_integral, 2 * arm.dt * 0.01, rtol=1e-9)
