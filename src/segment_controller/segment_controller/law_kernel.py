"""The bare sampled law's per-step arithmetic as one compiled call, for
``SegmentController(law_backend="compiled")``.

``sampled_law_step`` computes what :meth:`SegmentController.command` computes for the bare law
(no LawOptions, BDF reference rates) at one sample: the error integral's increment, the BDF
rate of the next reference and the actuation, with the sections of the measured stretch (A/A0
passed in, formed by numpy's einsum as the Python law does: its summation order depends on the
memory layout, so a compiled sum would differ in the last bit). Its arithmetic is
the Python law's operation for operation, in the same order, without fastmath (no reassociation,
no fused multiply-add), so both backends give the same floats: tests/ros/test_law_kernel.py holds
them to bit equality, per call and over closed-loop runs. The history's bookkeeping
(reference_history.py), the reference checks (law_inputs.py) and the restarts stay in Python;
law.py calls this only when the history is in its steady state (its newest sample is the one at
t_i).

Two ways to compile it (``load``):

- ahead of time: ``python -m segment_controller.law_kernel`` (``make venv`` runs it) builds the
  extension module ``_law_kernel_aot`` beside this file with numba.pycc. Importing it needs
  numpy only, so a controller process starts as fast as with the Python law. It carries the
  hash of this function's source and signature and is used only while they match;
- just in time (numba.njit, cached on disk), when there is no current ahead-of-time build
  (no C compiler when the venv was made, or the source changed since): the process then pays
  numba's import, about 0.85 CPU s once.

Why: in a distributed lockstep run the law cost 0.19 ms of a controller's CPU per step (a
`soft-arm bench --system-only` with the law replaced by zeros: 0.80 -> 0.61 ms per controller
per step), about 30 numpy calls on 60 numbers each.

The compiled wrappers check nothing (an ahead-of-time build reads any buffer as the signature
says): the caller passes C-contiguous, aligned float64 arrays of the shapes below.
"""
from __future__ import annotations

import hashlib
import importlib
import inspect
import sys
from pathlib import Path
from typing import Callable

#: the compiled module's name (an extension module in this package)
AOT_MODULE = "_law_kernel_aot"


def sampled_law_step(x, xt, area, now_strain, now_rate, previous_strain, next_strain, next_accel,
                     stiffness0, inertia0, gains, bdf, damping_time, active_stress,
                     acceleration_on, integrate, error_integral, next_rate, out):
    """One sample of the bare sampled law; writes its results in place.

    Inputs, (n, 6) float64 unless said: x, xt the measured strain (1, 1/m) and rate (1/s) at
    t_i; area (n,) A/A0 = 1/|v| of x (SegmentController.measured_area_scale); now_strain,
    now_rate the reference and its BDF rate at t_i (the history's newest sample);
    previous_strain the sample before it (now_strain when the history holds one);
    next_strain, next_accel the reference and its acceleration (1/s^2) at t_{i+1};
    stiffness0 (Kse, Kbt) (N, N m^2) and inertia0 M (kg/m, kg m) of the undeformed sections;
    gains (5, 6): the rows p, v, i (1/s), km and dt * g (s) per component; bdf (4,): c0, c1,
    c2 (1/s) and d1; damping_time tau (s); flags active_stress (the actuation model),
    acceleration_on (km != 0) and integrate (add this sample to the integral).

    Outputs: error_integral (n, 6) (s, s/m) gets dt g (xbar(t_i) - x) when integrate;
    next_rate (n, 6) the BDF rate of next_strain; out (n, 6) the actuation (N, N m, or per
    metre).
    """
    n = x.shape[0]
    c0 = bdf[0]
    c1 = bdf[1]
    c2 = bdf[2]
    d1 = bdf[3]
    for i in range(n):
        scale = area[i]
        square = scale * scale
        for j in range(6):
            if integrate:
                error_integral[i, j] = error_integral[i, j] + gains[4, j] * (
                    now_strain[i, j] - x[i, j])
            rate = (((c0 * next_strain[i, j] + c1 * now_strain[i, j])
                     + c2 * previous_strain[i, j]) + d1 * now_rate[i, j])
            next_rate[i, j] = rate
            strain_term = (gains[0, j] * (now_strain[i, j] - x[i, j])
                           + gains[2, j] * error_integral[i, j])
            rate_term = gains[1, j] * (now_rate[i, j] - xt[i, j])
            if active_stress:
                undeformed = 1.0 if j == 2 else 0.0
                strain_term = strain_term + (next_strain[i, j] - undeformed)
                rate_term = rate_term + rate
            factor = scale if j < 3 else square
            a = (stiffness0[i, j] * factor) * (strain_term + damping_time * rate_term)
            if acceleration_on:
                inertia_factor = 1.0 if j < 3 else scale
                a = a + (gains[3, j] * (inertia0[i, j] * inertia_factor)) * next_accel[i, j]
            out[i, j] = a


def _signature():
    from numba import types

    matrix_in = types.Array(types.float64, 2, "C", readonly=True)  # writable arrays convert
    matrix_out = types.Array(types.float64, 2, "C")
    vector_in = types.Array(types.float64, 1, "C", readonly=True)
    # x, xt, area, the five reference arrays, stiffness0, inertia0, gains, bdf, tau, the
    # three flags, then the outputs
    return types.void(matrix_in, matrix_in, vector_in, *(5 * [matrix_in]), matrix_in,
                      matrix_in, matrix_in, vector_in, types.float64,
                      types.boolean, types.boolean, types.boolean,
                      matrix_out, matrix_out, matrix_out)


def source_version() -> int:
    """A 63-bit hash of the kernel's source: an ahead-of-time build of other source is stale."""
    text = inspect.getsource(sampled_law_step) + inspect.getsource(_signature)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def _ahead_of_time() -> Callable | None:
    try:
        module = importlib.import_module(f"{__package__}.{AOT_MODULE}")
    except ImportError:
        return None
    return module.sampled_law_step if module.source_version() == source_version() else None


_loaded: tuple[Callable, str] | None = None


def load() -> tuple[Callable, str]:
    """(the compiled sampled_law_step, "ahead-of-time" or "just-in-time"), once per process."""
    global _loaded
    if _loaded is None:
        kernel = _ahead_of_time()
        if kernel is not None:
            _loaded = (kernel, "ahead-of-time")
        else:
            from numba import njit

            _loaded = (njit(_signature(), cache=True, error_model="numpy")(sampled_law_step),
                       "just-in-time")
    return _loaded


def build(output_dir: Path | None = None) -> Path:
    """Compile the ahead-of-time module (numba.pycc, needs a C compiler) into this package's
    directory (or output_dir); returns its path."""
    from numba import types
    from numba.pycc import CC

    cc = CC(AOT_MODULE)
    cc.output_dir = str(output_dir or Path(__file__).parent)
    cc.verbose = False
    cc.export("sampled_law_step", _signature())(sampled_law_step)
    version = source_version()

    def built_version():
        return version

    cc.export("source_version", types.int64())(built_version)
    cc.compile()
    return Path(cc.output_dir) / cc.output_file


def main(argv: list[str] | None = None) -> int:
    """``python -m segment_controller.law_kernel``: build the ahead-of-time module; one line
    either way, exit 1 when it cannot be built (the controllers then compile just in time,
    from the on-disk cache this fills)."""
    import warnings

    warnings.simplefilter("ignore")  # numba.pycc's pending-deprecation notice
    try:
        path = build()
    except Exception as exc:  # noqa: BLE001 - no compiler, no numba: said, not fatal
        reason = (str(exc).strip().splitlines() or [""])[0]
        print(f"law kernel: not built ahead of time ({type(exc).__name__}: {reason}); "
              f"controllers with law_backend=compiled compile it just in time (cached now)",
              file=sys.stderr)
        load()  # fills numba's on-disk cache: no controller compiles it at a run's start
        return 1
    print(f"law kernel: built {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
