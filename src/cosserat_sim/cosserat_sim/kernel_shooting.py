"""Compiled (numba) shooting on the base wrench of the Cosserat rod (Till, Aloi & Rucker 2019):
the 6 x 6 problem tip residual(z) = 0 for the scaled base wrench z, solved by Newton with a reused
Jacobian, Broyden updates, forward-difference refreshes and Levenberg-Marquardt as the fallback.
Each residual evaluation is one kernel_sweep.sweep. Allocation-free.
"""
from __future__ import annotations

import math

from numba import njit

from .kernel_layout import _FM, CONVERGED, MAX_ITERATIONS, NOT_FINITE, SINGULAR, STALLED
from .kernel_sweep import sweep


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _fd_jacobian(z, r, jac, sd, prm, n, xs, ynodes, work, zp, rp):
    """Forward-difference Jacobian of the scaled residual (6 sweeps); False if non-finite."""
    for k in range(6):
        for i in range(6):
            zp[i] = z[i]
        hk = 1e-7 * (1.0 + abs(z[k]))
        zp[k] = z[k] + hk
        hk = zp[k] - z[k]
        val = sweep(zp, sd, prm, n, False, xs, ynodes, work, rp)
        if not math.isfinite(val):
            return False
        for i in range(6):
            jac[i, k] = (rp[i] - r[i]) / hk
    return True


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _solve6(a, b, x, lu):
    """x = a^-1 b by Gaussian elimination with partial pivoting (a, b untouched). False if
    singular."""
    for i in range(6):
        for k in range(6):
            lu[i, k] = a[i, k]
        lu[i, 6] = b[i]
    amax = 0.0
    for i in range(6):
        for k in range(6):
            if abs(a[i, k]) > amax:
                amax = abs(a[i, k])
    if not amax > 0.0:
        return False
    for c in range(6):
        piv = c
        best = abs(lu[c, c])
        for i in range(c + 1, 6):
            if abs(lu[i, c]) > best:
                best = abs(lu[i, c])
                piv = i
        if not best > 1e-14 * amax:
            return False
        if piv != c:
            for k in range(7):
                tmp = lu[c, k]
                lu[c, k] = lu[piv, k]
                lu[piv, k] = tmp
        inv = 1.0 / lu[c, c]
        for i in range(c + 1, 6):
            f = lu[i, c] * inv
            if f != 0.0:
                for k in range(c, 7):
                    lu[i, k] -= f * lu[c, k]
    for i in range(5, -1, -1):
        acc = lu[i, 6]
        for k in range(i + 1, 6):
            acc -= lu[i, k] * x[k]
        x[i] = acc / lu[i, i]
    return True


@njit(cache=True, fastmath=_FM, error_model="numpy")
def newton(z, jac, jstate, sd, prm, n, xs, ynodes, work, nw, tol, max_iter, refresh_ratio):
    """Solve the shooting problem for z (6, scaled base wrench), starting from z.

    Newton with a reused Jacobian (jac, valid if jstate[0] == 1) and Broyden updates; the
    Jacobian is refreshed by finite differences when a step is rejected or convergence is slower
    than refresh_ratio per iteration; Levenberg-Marquardt when even a fresh Jacobian fails.
    On return xs/ynodes hold the sweep at the final z. nw: (12, 7) scratch.
    Returns (status, iterations, sweeps, residual)."""
    r = nw[0, :6]
    r_try = nw[1, :6]
    z_try = nw[2, :6]
    dz = nw[3, :6]
    zp = nw[4, :6]
    rp = nw[5, :6]
    rhs = nw[6, :6]
    lu = nw[7:13, :]
    jtj = work[6:12, :6]
    jjx = work[12, :6]
    sweeps = 1
    res = sweep(z, sd, prm, n, True, xs, ynodes, work, r)
    if not math.isfinite(res):
        return NOT_FINITE, 0, sweeps, res
    if res <= tol:
        return CONVERGED, 0, sweeps, res
    fresh = False
    if jstate[0] != 1:
        if not _fd_jacobian(z, r, jac, sd, prm, n, xs, ynodes, work, zp, rp):
            return NOT_FINITE, 0, sweeps + 6, res
        sweeps += 6
        jstate[0] = 1
        fresh = True
    lm = False
    mu = 0.0
    it = 0
    while it < max_iter:
        it += 1
        if lm:
            for i in range(6):
                acc = 0.0
                for k in range(6):
                    acc -= jac[k, i] * r[k]
                rhs[i] = acc
                for k in range(6):
                    acc2 = 0.0
                    for l in range(6):
                        acc2 += jac[l, i] * jac[l, k]
                    jtj[i, k] = acc2
            for i in range(6):
                jjx[i] = jtj[i, i]
            for i in range(6):
                jtj[i, i] += mu * max(jjx[i], 1e-12)
            ok = _solve6(jtj, rhs, dz, lu)
        else:
            for i in range(6):
                rhs[i] = -r[i]
            ok = _solve6(jac, rhs, dz, lu)
        if not ok:
            if not fresh:
                if not _fd_jacobian(z, r, jac, sd, prm, n, xs, ynodes, work, zp, rp):
                    return NOT_FINITE, it, sweeps + 6, res
                sweeps += 6
                fresh = True
                continue
            if not lm:
                lm = True
                mu = 1e-3
                continue
            return SINGULAR, it, sweeps, res
        for i in range(6):
            z_try[i] = z[i] + dz[i]
        res_try = sweep(z_try, sd, prm, n, True, xs, ynodes, work, r_try)
        sweeps += 1
        if math.isfinite(res_try) and res_try < res:
            # Broyden (good) update: jac += (dr - jac dz) dz^T / (dz . dz)
            dd = 0.0
            for i in range(6):
                dd += dz[i] * dz[i]
            if dd > 0.0:
                for i in range(6):
                    acc = r_try[i] - r[i]
                    for k in range(6):
                        acc -= jac[i, k] * dz[k]
                    acc /= dd
                    for k in range(6):
                        jac[i, k] += acc * dz[k]
            ratio = res_try / res
            for i in range(6):
                z[i] = z_try[i]
                r[i] = r_try[i]
            res = res_try
            if res <= tol:
                return CONVERGED, it, sweeps, res
            fresh = False
            if lm:
                mu *= 0.3
                if mu < 1e-7:
                    lm = False
            elif ratio > refresh_ratio:
                if not _fd_jacobian(z, r, jac, sd, prm, n, xs, ynodes, work, zp, rp):
                    return NOT_FINITE, it, sweeps + 6, res
                sweeps += 6
                fresh = True
        else:
            if not fresh:
                if not _fd_jacobian(z, r, jac, sd, prm, n, xs, ynodes, work, zp, rp):
                    return NOT_FINITE, it, sweeps + 6, res
                sweeps += 6
                fresh = True
            elif not lm:
                lm = True
                mu = 1e-3
            else:
                mu *= 4.0
                if mu > 1e12:
                    # restore the stored sweep to the best point before giving up
                    sweep(z, sd, prm, n, True, xs, ynodes, work, r)
                    return STALLED, it, sweeps + 1, res
    # keep the stored sweep consistent with the best z
    sweep(z, sd, prm, n, True, xs, ynodes, work, r)
    return MAX_ITERATIONS, it, sweeps + 1, res

