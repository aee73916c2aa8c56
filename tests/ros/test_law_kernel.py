"""segment_controller.law_kernel: the compiled bare law gives the Python law's floats, bit for
bit, per call (with the controller's state after it) and over closed-loop runs; a stale
ahead-of-time build is not used."""
from __future__ import annotations

import numpy as np
import pytest

from arm_interface.config import load_arm
from reference_gen.scenarios import get_scenario
from segment_controller import law_kernel
from segment_controller.law import LAW_BACKENDS, ControlGains, SegmentController
from soft_arm.experiment import RunSettings, run

INTEGRAL = ControlGains(p1=1.0, v1=0.5, p2=1.0, v2=0.5, i1=1.0, i2=1.0)
WITH_ACCELERATION = ControlGains(p1=0.7, v1=0.3, p2=1.1, v2=0.9, km1=0.4, km2=0.3, i1=2.0,
                                 i2=0.5)


def _pair(segment, gains):
    """(python, compiled) controllers; the compiled one counts its kernel calls in .calls."""
    compiled = SegmentController(segment, gains, "sampled", law_backend="compiled")
    kernel = compiled._kernel
    compiled.calls = 0

    def counted(*args):
        compiled.calls += 1
        return kernel(*args)

    compiled._kernel = counted
    return SegmentController(segment, gains, "sampled", law_backend="python"), compiled


def _same_state(a: SegmentController, b: SegmentController) -> None:
    assert np.array_equal(a.error_integral, b.error_integral)
    assert a.history_restarts == b.history_restarts
    assert [s.t for s in a._history] == [s.t for s in b._history]
    for x, y in zip(a._history, b._history):
        assert np.array_equal(x.strain, y.strain) and np.array_equal(x.rate, y.rate)


@pytest.mark.parametrize("scenario,segment,gains,actuation", [
    ("bending", 3, INTEGRAL, "active_stress"),
    ("torsion", 8, WITH_ACCELERATION, "active_stress"),
    ("extension", 1, INTEGRAL, "distributed_load"),
    ("shear", 5, WITH_ACCELERATION, "distributed_load"),
])
def test_compiled_law_equals_python_bit_for_bit(scenario, segment, gains, actuation):
    """Noisy states around the reference, with what a distributed controller meets: samples
    left out of the integral (late answers), lost samples (a history restart), a feedback
    scale change, a repeated sample and a reset."""
    arm = load_arm("hydrogel").replace(actuation_model=actuation)
    sc = get_scenario(scenario, arm)
    seg = sc.arm.segment(segment)
    python, compiled = _pair(seg, gains)
    assert compiled.law_build.startswith("compiled") and python.law_build == "python"
    rng = np.random.default_rng(segment)
    refs = [sc.reference(i * arm.dt, seg.nodes) for i in range(160)]
    steps = [i for i in range(150) if i not in (40, 41)]  # two lost: t_42 restarts the history
    for i in steps:
        if i == 90:
            for c in (python, compiled):
                c.set_feedback_scale(np.array([1.0, 0.5, 0.8, 1.0, 0.25, 0.9]))
        if i == 120:
            for c in (python, compiled):
                c.reset(refs[i])
        x = refs[i].strain + 0.02 * rng.standard_normal(refs[i].strain.shape)
        xt = refs[i].strain_rate + 0.05 * rng.standard_normal(x.shape)
        integrate = i % 7 != 3
        a = python.command(x, xt, refs[i], refs[i + 1], integrate=integrate)
        b = compiled.command(x, xt, refs[i], refs[i + 1], integrate=integrate)
        assert np.array_equal(a, b), (i, np.max(np.abs(a - b)))
        _same_state(python, compiled)
        if i == 60:  # the same sample again (a repeat) gives the same answer in both
            assert np.array_equal(python.command(x, xt, refs[i], refs[i + 1]),
                                  compiled.command(x, xt, refs[i], refs[i + 1]))
            _same_state(python, compiled)
    assert python.history_restarts == compiled.history_restarts == 1
    # the Python path took only the history's starts (the first sample, the restart) and
    # the repeat
    assert compiled.calls == len(steps) - 2


def test_compiled_law_takes_views_and_zero_stretch_like_numpy():
    """Unaligned, read-only views on received bytes (the controller node's rates), a state
    with zero stretch (A/A0 = 1/|v| = inf: numpy's value, not an exception, in both) and
    states of other memory layouts."""
    arm = load_arm("hydrogel")
    seg = arm.segment(2)
    sc = get_scenario("bending", arm)
    python, compiled = _pair(seg, INTEGRAL)
    r0, r1 = sc.reference(0.0, seg.nodes), sc.reference(arm.dt, seg.nodes)
    for c in (python, compiled):
        c.reset(r0)  # the history's steady state: the compiled path, not the start's
    n = len(seg.nodes)
    raw = bytes(4) + np.linspace(-1.0, 1.0, 6 * n).tobytes()
    xt = np.frombuffer(raw, dtype="<f8", count=6 * n, offset=4).reshape(n, 6)
    assert not xt.flags.aligned and not xt.flags.writeable
    x = r0.strain.copy()
    x[3, :3] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        a = python.command(x, xt, r0, r1)
        b = compiled.command(x, xt, r0, r1)
    assert compiled.calls == 1
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.isfinite(a[3]).all() and np.isfinite(np.delete(a, 3, axis=0)).all()
    # strided and Fortran-ordered states (the sections' reduction sees the layout as given)
    rng = np.random.default_rng(3)
    wide = np.zeros((n, 9))
    wide[:, 1:7] = sc.reference(arm.dt, seg.nodes).strain + 0.01 * rng.standard_normal((n, 6))
    r2, r3 = sc.reference(2 * arm.dt, seg.nodes), sc.reference(3 * arm.dt, seg.nodes)
    x, xt = wide[:, 1:7], np.asfortranarray(rng.standard_normal((n, 6)))
    assert np.array_equal(python.command(x, xt, r1, r2), compiled.command(x, xt, r1, r2))
    x = np.asfortranarray(x)  # einsum sums a Fortran-ordered (n, 3) in another order
    assert np.array_equal(python.command(x, xt, r2, r3), compiled.command(x, xt, r2, r3))
    assert compiled.calls == 3


@pytest.mark.parametrize("changes", [
    dict(scenario="bending", duration=8.0),
    dict(scenario="torsion", duration=6.0, plant_youngs_scale=1.3),
    dict(scenario="shear", duration=3.0, actuation="distributed_load"),
    dict(scenario="extension", duration=6.0, fail_segment=4),
])
def test_closed_loop_runs_are_identical_with_either_backend(changes):
    python = run(RunSettings(law_backend="python", **changes))
    compiled = run(RunSettings(law_backend="compiled", **changes))
    assert np.array_equal(python.strain, compiled.strain)
    assert np.array_equal(python.actuation, compiled.actuation)
    assert python.metrics()["nrmse_percent"] == compiled.metrics()["nrmse_percent"]


def test_both_compiled_builds_agree():
    """The just-in-time function and the ahead-of-time module (when `make venv` built it) on
    the same random inputs, every flag combination."""
    jit = law_kernel.load()[0] if law_kernel.load()[1] == "just-in-time" else None
    if jit is None:
        from numba import njit

        jit = njit(law_kernel._signature(), cache=True, error_model="numpy")(
            law_kernel.sampled_law_step)
    aot = law_kernel._ahead_of_time()
    builds = {"jit": jit, "pure python": law_kernel.sampled_law_step}
    if aot is not None:
        builds["aot"] = aot
    rng = np.random.default_rng(7)
    n = 10
    inputs = [rng.standard_normal((n, 6)) for _ in range(9)]
    inputs.insert(2, np.abs(rng.standard_normal(n)))  # A/A0
    gains = np.abs(rng.standard_normal((5, 6)))
    bdf = np.array([15.0, -20.0, 5.0, -0.1])
    for flags in np.ndindex(2, 2, 2):
        results = {}
        for name, kernel in builds.items():
            integral = np.ones((n, 6))
            rate, out = np.empty((n, 6)), np.empty((n, 6))
            kernel(*inputs, gains, bdf, 0.8, *(bool(f) for f in flags), integral, rate, out)
            results[name] = (integral, rate, out)
        first = results["pure python"]
        for name, got in results.items():
            for u, v in zip(first, got):
                assert np.array_equal(u, v), (name, flags)


def test_a_stale_ahead_of_time_build_is_not_used(monkeypatch):
    if law_kernel._ahead_of_time() is None:
        pytest.skip("no ahead-of-time build here (`make venv` builds it when a C compiler is "
                    "there)")
    monkeypatch.setattr(law_kernel, "source_version", lambda: 12345)
    assert law_kernel._ahead_of_time() is None


def test_no_c_compiler_is_one_line_and_a_cached_just_in_time_kernel(tmp_path):
    """`make venv`'s build step on a machine without a C compiler: one line saying so, exit 1
    (make goes on), and numba's cache filled for the controllers. The build goes to a copy of
    the module, so this package's own build is left as it is."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    package = tmp_path / "segment_controller"
    package.mkdir()
    (package / "__init__.py").write_text("")
    # a module name no build has (this checkout's build would be found through the editable
    # install's finder)
    source = Path(law_kernel.__file__).read_text()
    assert 'AOT_MODULE = "_law_kernel_aot"' in source
    (package / "law_kernel.py").write_text(
        source.replace('AOT_MODULE = "_law_kernel_aot"', 'AOT_MODULE = "_law_kernel_aot_test"'))
    env = dict(os.environ, CC="/nonexistent/cc", LDSHARED="/nonexistent/cc",
               PYTHONPATH=str(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "segment_controller.law_kernel"], env=env,
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("law kernel: not built ahead of time"), lines
    assert not list(package.glob("_law_kernel_aot_test*"))
    assert list((package / "__pycache__").glob("law_kernel.sampled_law_step-*.nbi"))


def test_law_backend_is_checked():
    arm = load_arm("hydrogel")
    assert LAW_BACKENDS == ("python", "compiled")
    with pytest.raises(ValueError, match="law_backend must be one of"):
        SegmentController(arm.segment(1), INTEGRAL, "sampled", law_backend="fortran")
    with pytest.raises(ValueError, match="unknown law_backend"):
        run(RunSettings(law_backend="fortran", duration=1.0))
