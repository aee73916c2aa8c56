"""Gains set on a running controller (``ros2 param set``): the law uses them from the next
command on, as if it had had them from the start, for both law backends."""
from __future__ import annotations

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen.scenarios import get_scenario
from segment_controller.law import ControlGains, SegmentController

BEFORE = ControlGains(p1=1.0, v1=0.5, p2=1.0, v2=0.5, i1=1.0, i2=1.0)
AFTER = ControlGains(p1=3.0, v1=0.2, p2=0.4, v2=1.5, km1=0.5, km2=0.2, i1=0.3, i2=2.0)


def _states(n: int, steps: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(4)
    undeformed = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    return [(undeformed + 0.05 * rng.standard_normal((n, 6)), rng.standard_normal((n, 6)))
            for _ in range(steps)]


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_retuned_law_equals_one_tuned_so_from_the_start(backend):
    arm = load_arm("hydrogel")
    scenario = get_scenario("bending", arm)
    segment = arm.segment(3)
    retuned = SegmentController(segment, BEFORE, "sampled", law_backend=backend)
    reference = SegmentController(segment, AFTER, "sampled", law_backend=backend)
    untouched = SegmentController(segment, BEFORE, "sampled", law_backend=backend)
    switch = 4
    for i, (x, xt) in enumerate(_states(len(segment.nodes), 10)):
        now = scenario.segment_reference(3, i * arm.dt)
        nxt = scenario.segment_reference(3, (i + 1) * arm.dt)
        if i == switch:
            retuned.set_gains(AFTER)
        a = retuned.command(x, xt, now, nxt)
        b = reference.command(x, xt, now, nxt)
        c = untouched.command(x, xt, now, nxt)
        if i < switch:
            np.testing.assert_array_equal(a, c)
        else:
            # the integral holds the raw error, so the same history gives the same command
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
            assert np.abs(a - c).max() > 1e-3 * np.abs(c).max()
    assert retuned.gains == AFTER


def test_set_gains_takes_only_control_gains():
    arm = load_arm("hydrogel")
    ctl = SegmentController(arm.segment(1), BEFORE, "sampled", law_backend="python")
    with pytest.raises(TypeError):
        ctl.set_gains({"p1": 2.0})
