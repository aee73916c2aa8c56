"""Compiled (numba) time step of the Cosserat rod (Till, Aloi & Rucker 2019, eqs. 1-9): stage
data, warm start, shooting solve and the BDF-alpha history bookkeeping, in one call per step.
Everything is allocation-free in the inner loops and compiled with ``cache=True``; the Python
layer (simulator.py) owns the arrays.

The kernel's modules:
- kernel_layout: the column constants of every array (state y, stage values X, SP, SD, PRM),
  status codes;
- kernel_law: the constitutive law, its per-step data (prepare), actuation, sections;
- kernel_sweep: RK4 in arc length and the tip residual;
- kernel_shooting: Newton / Broyden / Levenberg-Marquardt on the base wrench;
- kernel (this module): one time step (advance) and the history (commit, commit_static).
"""
from __future__ import annotations

import sys

import numpy as np
from numba import njit

from .kernel_law import prepare, stage_actuation
from .kernel_layout import (
    _FM,
    CONVERGED,
    N_STAGE_VALUES,
    N_STATE,
    N_WRENCH,
    P_C0,
    P_DIST,
    P_LOAD_SCALE,
    P_STRAIN_PROFILE,
    SD_XH,
    STAGES_PER_INTERVAL,
)
from .kernel_shooting import newton


@njit(cache=True, fastmath=_FM, error_model="numpy")
def commit(c0, sd, xs, xc, xp, xt, n):
    """Accept the solved step: X(i-2) <- X(i-1), X(i-1) <- X(i), X_t(i-1) <- c0 X(i) + X_h."""
    for row in range(n * STAGES_PER_INTERVAL):
        for i in range(N_STAGE_VALUES):
            x = xs[row, i]
            xp[row, i] = xc[row, i]
            xc[row, i] = x
            xt[row, i] = c0 * x + sd[row, SD_XH + i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def commit_static(xs, xc, xp, xt, n):
    """Accept an equilibrium as a state at rest: X(i-1) = X(i-2) = X, X_t = 0."""
    for row in range(n * STAGES_PER_INTERVAL):
        for i in range(N_STAGE_VALUES):
            xc[row, i] = xs[row, i]
            xp[row, i] = xs[row, i]
            xt[row, i] = 0.0


@njit(cache=True, fastmath=_FM, error_model="numpy")
def advance(coef, sp, act, amap, afrac, nrow, sact, ext, xc, xp, xt, sd, prm, n, comp, z, zhist,
            nhist, jac, jstate, xs, ys, ynodes, work, nw, tol, max_iter, refresh_ratio,
            extrapolate):
    """One whole time step in compiled code: stage data, warm start (linear extrapolation of the
    base wrench from the last two steps when extrapolate and nhist[0] >= 2), shooting solve,
    history update. coef = (c0, c1, c2, d1). Sweeps store into the scratch xs, ys; on success
    they are committed (history xc, xp, xt; node states ynodes (N+1, N_STATE)); on failure z, the
    history and ynodes are left unchanged. Returns (status, iterations, sweeps, residual)."""
    c0 = coef[0]
    prm[P_C0] = c0
    stage_actuation(act, amap, afrac, nrow, sp, sact, n, prm[P_STRAIN_PROFILE] != 0.0)
    prepare(c0, coef[1], coef[2], coef[3], sp, sact, ext, xc, xp, xt, sd, prm[P_LOAD_SCALE],
            prm[P_DIST] != 0.0, comp, n)
    zs = nw[13, :N_WRENCH]
    for i in range(N_WRENCH):
        zs[i] = z[i]
        if extrapolate == 2 and nhist[0] >= 3:
            z[i] = 3.0 * (zhist[0, i] - zhist[1, i]) + zhist[2, i]
        elif extrapolate >= 1 and nhist[0] >= 2:
            z[i] = 2.0 * zhist[0, i] - zhist[1, i]
    status, it, sweeps, res = newton(z, jac, jstate, sd, prm, n, xs, ys, work, nw, tol,
                                     max_iter, refresh_ratio)
    if status == CONVERGED:
        commit(c0, sd, xs, xc, xp, xt, n)
        for j in range(n + 1):
            for i in range(N_STATE):
                ynodes[j, i] = ys[j, i]
        for i in range(N_WRENCH):
            zhist[2, i] = zhist[1, i]
            zhist[1, i] = zhist[0, i]
            zhist[0, i] = z[i]
        nhist[0] += 1
    else:
        for i in range(N_WRENCH):
            z[i] = zs[i]
        jstate[0] = 0
    return status, it, sweeps, res


def new_work_arrays():
    """Scratch arrays of the kernels: work (13, N_STATE) and nw (14, 7)."""
    return np.zeros((13, N_STATE)), np.zeros((14, 7))


def needs_compiling() -> bool:
    """Whether the first step will compile the kernel (its cache is empty or was flushed)."""
    from . import kernel_cache, kernel_law

    return kernel_cache.needs_compiling([advance, commit, commit_static,
                                         kernel_law.update_sections])


def _check_cache() -> None:
    from . import kernel_cache, kernel_law, kernel_layout, kernel_shooting, kernel_sweep

    kernel_cache.flush_if_sources_changed(
        [kernel_layout, kernel_law, kernel_sweep, kernel_shooting, sys.modules[__name__]])


_check_cache()
