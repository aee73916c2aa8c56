"""Compiled (numba) kernels of the Cosserat rod: RK4 sweep in arc length, shooting residual,
Newton / Broyden / Levenberg-Marquardt on the base wrench, BDF-alpha history bookkeeping.

Till, Aloi & Rucker 2019 (the paper's eqs. 1-9). Everything here is allocation-free in the inner
loops and compiled with ``cache=True``; the Python layer (simulator.py) owns the arrays.

Layout. The rod has N intervals; interval j (node j-1 -> node j, j = 1..N) has 5 *stage points*
(rows ``5 (j-1) + k``): k = 0..3 are the RK4 stages (s_{j-1}, s_{j-1} + ds/2 twice, s_j) and k = 4
is the end node s_j itself (evaluated on the RK4 result, used to report node j and for the tip
condition). Each stage point keeps its own BDF history, so every stage has an exact time history.

State vector y (19): p (3, global, m), h (4, unit quaternion w,x,y,z: local -> global), n (3, N),
m (3, N m) global internal force/moment, q (3, m/s), w (3, rad/s) local velocities.

Stage values X (rows, 12): v - v* (3), u (3, 1/m), q (3), w (3) at each stage point. The history
keeps v - v* rather than v: with v_z ~ 1 and c0 ~ 1e4/s the BDF rate c0 v + v_h would lose
c0 * eps to cancellation, which sets a residual floor above the tolerance at small dt.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# fastmath without nnan/ninf: NaN checks must survive optimisation.
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}

N_STATE = 19
N_STAGE_VALUES = 12
STAGES_PER_INTERVAL = 5

# ---- static section properties per stage point (SP columns) ------------------------------------
SP_KSE = 0  # 3: shear/extension stiffness diag, N
SP_KBT = 3  # 3: bending/torsion stiffness diag, N m^2
SP_BSE = 6  # 3: damping, N s
SP_BBT = 9  # 3: N m^2 s
SP_RHOA = 12  # mass per length, kg/m
SP_RHOJ = 13  # 3: rho diag(I, I, 2I), kg m
SP_DRAG = 16  # 3: 1/2 rho_w D c, kg/m^2
SP_WEIGHT = 19  # 3: (rho - rho_w) A g, N/m (global)
N_SP = 22

# ---- per-step stage data (SD columns), built by prepare() --------------------------------------
SD_INV = 0  # 6: 1 / (K + c0 B [+ P + c0 D])
SD_RC = 6  # 6: constant part of the constitutive right-hand side
SD_XH = 12  # 12: BDF history terms of v, u, q, w
SD_RHOA = 24
SD_RHOJ = 25  # 3
SD_DRAG = 28  # 3
SD_FC = 31  # 3: constant global distributed force, N/m
SD_LC = 34  # 3: constant global distributed moment, N m/m
SD_ACTC = 37  # 6: distributed_load actuation: constant local part
SD_ACTG = 43  # 6: distributed_load actuation: gain on the strain
N_SD = 49

# ---- parameter vector (PRM) --------------------------------------------------------------------
P_C0 = 0
P_DS = 1
P_SCALE_N = 2  # EI/L^2 of the base section, N
P_SCALE_M = 3  # EI/L, N m
P_TIP_F = 4  # 3, global N
P_TIP_M = 7  # 3, global N m
P_TIP_MASS = 10
P_GRAVITY = 11  # 3
P_LOAD_SCALE = 14  # homotopy parameter lambda in [0, 1]
P_DIST = 15  # 1.0: distributed_load actuation model
P_STRAIN_PROFILE = 16  # 1.0: node commands act as active strains (stage_actuation)
N_PRM = 17

# ---- kernel status codes (errors.SolveStatus) --------------------------------------------------
CONVERGED = 0
MAX_ITERATIONS = 1
NOT_FINITE = 2
SINGULAR = 3
STALLED = 4


@njit(cache=True, fastmath=_FM, error_model="numpy")
def stage_actuation(act, amap, afrac, nrow, sp, sact, n, strain_profile):
    """Node actuation act (N+1, 18) -> stage actuation sact (5N, 18) over the material it owns.

    Stage point ``row`` takes wa act[ia] + wb act[ib] (ia, ib = amap[row], wa, wb = afrac[row]).
    strain_profile: each node's command is an active *strain* K_node^-1 act; the stage applies
    K_stage times that strain field, so the strain between nodes follows the command, whatever
    the taper (column i of act uses stiffness diagonal i: K_se for 0..2, K_bt for 3..5). The
    strain gain and rate gain columns are mapped the same way (p K_node -> p K_stage)."""
    for row in range(n * STAGES_PER_INTERVAL):
        ia = amap[row, 0]
        ib = amap[row, 1]
        wa = afrac[row, 0]
        wb = afrac[row, 1]
        for i in range(6):
            ca = wa
            cb = wb
            if strain_profile:
                ks = sp[row, i]
                ca = wa * ks / sp[nrow[ia], i]
                cb = wb * ks / sp[nrow[ib], i]
            for c in range(0, 18, 6):
                sact[row, c + i] = ca * act[ia, c + i] + cb * act[ib, c + i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def prepare(c0, c1, c2, d1, sp, sact, ext, xc, xp, xt, sd, lam, dist, comp, n):
    """Build the per-step stage data sd (5N, N_SD) from section properties sp (5N, N_SP),
    stage actuation sact (5N, 18: offset, strain_gain, rate_gain), node external loads ext
    (N+1, 6: global force N/m, moment N m/m), and the history xc, xp, xt (5N, 12) = X(i-1), X(i-2),
    X_t(i-1). lam scales every load (homotopy); dist = 1 for the distributed_load model;
    comp = 1 cancels gravity and drag (environment compensation)."""
    for j in range(1, n + 1):
        for k in range(STAGES_PER_INTERVAL):
            row = (j - 1) * STAGES_PER_INTERVAL + k
            for i in range(6):
                stiff = sp[row, SP_KSE + i]
                damp = sp[row, SP_BSE + i]
                a = sact[row, i]
                pg = sact[row, 6 + i]
                dg = sact[row, 12 + i]
                xh = c1 * xc[row, i] + c2 * xp[row, i] + d1 * xt[row, i]
                # the law in terms of xi = x - x*:  a - P x - D x_t = (a - P x*) - P xi - D xi_t
                a0 = lam * (a - pg) if i == 2 else lam * a
                if dist:
                    sd[row, SD_INV + i] = 1.0 / (stiff + c0 * damp)
                    sd[row, SD_RC + i] = -damp * xh
                    sd[row, SD_ACTC + i] = a0 - dg * xh
                    sd[row, SD_ACTG + i] = pg + c0 * dg
                else:
                    sd[row, SD_INV + i] = 1.0 / (stiff + c0 * damp + pg + c0 * dg)
                    sd[row, SD_RC + i] = a0 - (damp + dg) * xh
                    sd[row, SD_ACTC + i] = 0.0
                    sd[row, SD_ACTG + i] = 0.0
                sd[row, SD_XH + i] = xh
            for i in range(6, 12):
                sd[row, SD_XH + i] = c1 * xc[row, i] + c2 * xp[row, i] + d1 * xt[row, i]
            sd[row, SD_RHOA] = sp[row, SP_RHOA]
            for i in range(3):
                sd[row, SD_RHOJ + i] = sp[row, SP_RHOJ + i]
                if comp:
                    sd[row, SD_DRAG + i] = 0.0
                    sd[row, SD_FC + i] = lam * ext[j, i]
                else:
                    sd[row, SD_DRAG + i] = sp[row, SP_DRAG + i]
                    sd[row, SD_FC + i] = lam * (sp[row, SP_WEIGHT + i] + ext[j, i])
                sd[row, SD_LC + i] = lam * ext[j, 3 + i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _deriv(y, dy, sd, row, c0, dist, store, xs):
    """dy = y_s at stage point ``row`` (eqs. 1, 2, 8 with BDF rates); stores v, u, q, w if asked."""
    h0 = y[3]
    h1 = y[4]
    h2 = y[5]
    h3 = y[6]
    tw = 2.0 / (h0 * h0 + h1 * h1 + h2 * h2 + h3 * h3)
    r00 = 1.0 - tw * (h2 * h2 + h3 * h3)
    r01 = tw * (h1 * h2 - h0 * h3)
    r02 = tw * (h1 * h3 + h0 * h2)
    r10 = tw * (h1 * h2 + h0 * h3)
    r11 = 1.0 - tw * (h1 * h1 + h3 * h3)
    r12 = tw * (h2 * h3 - h0 * h1)
    r20 = tw * (h1 * h3 - h0 * h2)
    r21 = tw * (h2 * h3 + h0 * h1)
    r22 = 1.0 - tw * (h1 * h1 + h2 * h2)
    nx = y[7]
    ny = y[8]
    nz = y[9]
    mx = y[10]
    my = y[11]
    mz = y[12]
    qx = y[13]
    qy = y[14]
    qz = y[15]
    wx = y[16]
    wy = y[17]
    wz = y[18]
    # constitutive law, diagonal (eq. 8 with active stress / affine actuation)
    vx = sd[row, 0] * (r00 * nx + r10 * ny + r20 * nz + sd[row, 6])
    vy = sd[row, 1] * (r01 * nx + r11 * ny + r21 * nz + sd[row, 7])
    ez = sd[row, 2] * (r02 * nx + r12 * ny + r22 * nz + sd[row, 8])  # v_z - 1
    vz = 1.0 + ez
    ux = sd[row, 3] * (r00 * mx + r10 * my + r20 * mz + sd[row, 9])
    uy = sd[row, 4] * (r01 * mx + r11 * my + r21 * mz + sd[row, 10])
    uz = sd[row, 5] * (r02 * mx + r12 * my + r22 * mz + sd[row, 11])
    vtx = c0 * vx + sd[row, 12]
    vty = c0 * vy + sd[row, 13]
    vtz = c0 * ez + sd[row, 14]
    utx = c0 * ux + sd[row, 15]
    uty = c0 * uy + sd[row, 16]
    utz = c0 * uz + sd[row, 17]
    qtx = c0 * qx + sd[row, 18]
    qty = c0 * qy + sd[row, 19]
    qtz = c0 * qz + sd[row, 20]
    wtx = c0 * wx + sd[row, 21]
    wty = c0 * wy + sd[row, 22]
    wtz = c0 * wz + sd[row, 23]
    # local distributed loads: square-law drag, distributed actuation
    fx = -sd[row, 28] * qx * abs(qx)
    fy = -sd[row, 29] * qy * abs(qy)
    fz = -sd[row, 30] * qz * abs(qz)
    lx = 0.0
    ly = 0.0
    lz = 0.0
    if dist:
        fx += sd[row, 37] - sd[row, 43] * vx
        fy += sd[row, 38] - sd[row, 44] * vy
        fz += sd[row, 39] - sd[row, 45] * ez
        lx = sd[row, 40] - sd[row, 46] * ux
        ly = sd[row, 41] - sd[row, 47] * uy
        lz = sd[row, 42] - sd[row, 48] * uz
    rho_a = sd[row, 24]
    ax = rho_a * (wy * qz - wz * qy + qtx) - fx
    ay = rho_a * (wz * qx - wx * qz + qty) - fy
    az = rho_a * (wx * qy - wy * qx + qtz) - fz
    jx = sd[row, 25] * wx
    jy = sd[row, 26] * wy
    jz = sd[row, 27] * wz
    bx = wy * jz - wz * jy + sd[row, 25] * wtx - lx
    by = wz * jx - wx * jz + sd[row, 26] * wty - ly
    bz = wx * jy - wy * jx + sd[row, 27] * wtz - lz
    psx = r00 * vx + r01 * vy + r02 * vz
    psy = r10 * vx + r11 * vy + r12 * vz
    psz = r20 * vx + r21 * vy + r22 * vz
    dy[0] = psx
    dy[1] = psy
    dy[2] = psz
    dy[3] = 0.5 * (-h1 * ux - h2 * uy - h3 * uz)
    dy[4] = 0.5 * (h0 * ux + h2 * uz - h3 * uy)
    dy[5] = 0.5 * (h0 * uy + h3 * ux - h1 * uz)
    dy[6] = 0.5 * (h0 * uz + h1 * uy - h2 * ux)
    dy[7] = r00 * ax + r01 * ay + r02 * az - sd[row, 31]
    dy[8] = r10 * ax + r11 * ay + r12 * az - sd[row, 32]
    dy[9] = r20 * ax + r21 * ay + r22 * az - sd[row, 33]
    dy[10] = r00 * bx + r01 * by + r02 * bz - (psy * nz - psz * ny) - sd[row, 34]
    dy[11] = r10 * bx + r11 * by + r12 * bz - (psz * nx - psx * nz) - sd[row, 35]
    dy[12] = r20 * bx + r21 * by + r22 * bz - (psx * ny - psy * nx) - sd[row, 36]
    dy[13] = vtx - (uy * qz - uz * qy) + (wy * vz - wz * vy)
    dy[14] = vty - (uz * qx - ux * qz) + (wz * vx - wx * vz)
    dy[15] = vtz - (ux * qy - uy * qx) + (wx * vy - wy * vx)
    dy[16] = utx - (uy * wz - uz * wy)
    dy[17] = uty - (uz * wx - ux * wz)
    dy[18] = utz - (ux * wy - uy * wx)
    if store:
        xs[row, 0] = vx
        xs[row, 1] = vy
        xs[row, 2] = ez
        xs[row, 3] = ux
        xs[row, 4] = uy
        xs[row, 5] = uz
        xs[row, 6] = qx
        xs[row, 7] = qy
        xs[row, 8] = qz
        xs[row, 9] = wx
        xs[row, 10] = wy
        xs[row, 11] = wz


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _end_node_values(y, sd, row, xs):
    """v, u (constitutive law with the interval's own data) and q, w at the end node ``row``."""
    h0 = y[3]
    h1 = y[4]
    h2 = y[5]
    h3 = y[6]
    tw = 2.0 / (h0 * h0 + h1 * h1 + h2 * h2 + h3 * h3)
    r00 = 1.0 - tw * (h2 * h2 + h3 * h3)
    r01 = tw * (h1 * h2 - h0 * h3)
    r02 = tw * (h1 * h3 + h0 * h2)
    r10 = tw * (h1 * h2 + h0 * h3)
    r11 = 1.0 - tw * (h1 * h1 + h3 * h3)
    r12 = tw * (h2 * h3 - h0 * h1)
    r20 = tw * (h1 * h3 - h0 * h2)
    r21 = tw * (h2 * h3 + h0 * h1)
    r22 = 1.0 - tw * (h1 * h1 + h2 * h2)
    for b in range(2):
        ox = y[7 + 3 * b]
        oy = y[8 + 3 * b]
        oz = y[9 + 3 * b]
        xs[row, 3 * b] = sd[row, 3 * b] * (r00 * ox + r10 * oy + r20 * oz + sd[row, 6 + 3 * b])
        xs[row, 3 * b + 1] = sd[row, 3 * b + 1] * (r01 * ox + r11 * oy + r21 * oz
                                                   + sd[row, 7 + 3 * b])
        xs[row, 3 * b + 2] = sd[row, 3 * b + 2] * (r02 * ox + r12 * oy + r22 * oz
                                                   + sd[row, 8 + 3 * b])
    for i in range(6):
        xs[row, 6 + i] = y[13 + i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def sweep(z, sd, prm, n, store, xs, ynodes, work, res):
    """Integrate the rod from the base wrench z (6, scaled) to the tip; res (6) = scaled tip
    residual. Returns its max-norm (NaN if not finite). With store, writes stage values xs and
    node states ynodes (N+1, 19)."""
    c0 = prm[P_C0]
    ds = prm[P_DS]
    sn = prm[P_SCALE_N]
    sm = prm[P_SCALE_M]
    dist = prm[P_DIST] != 0.0
    y = work[0]
    yt = work[1]
    k1 = work[2]
    k2 = work[3]
    k3 = work[4]
    k4 = work[5]
    for i in range(N_STATE):
        y[i] = 0.0
    y[3] = 1.0
    for i in range(3):
        y[7 + i] = z[i] * sn
        y[10 + i] = z[3 + i] * sm
    if store:
        for i in range(N_STATE):
            ynodes[0, i] = y[i]
    half = 0.5 * ds
    sixth = ds / 6.0
    for j in range(1, n + 1):
        row = (j - 1) * STAGES_PER_INTERVAL
        _deriv(y, k1, sd, row, c0, dist, store, xs)
        for i in range(N_STATE):
            yt[i] = y[i] + half * k1[i]
        _deriv(yt, k2, sd, row + 1, c0, dist, store, xs)
        for i in range(N_STATE):
            yt[i] = y[i] + half * k2[i]
        _deriv(yt, k3, sd, row + 2, c0, dist, store, xs)
        for i in range(N_STATE):
            yt[i] = y[i] + ds * k3[i]
        _deriv(yt, k4, sd, row + 3, c0, dist, store, xs)
        for i in range(N_STATE):
            y[i] += sixth * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
        hn = 1.0 / math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5] + y[6] * y[6])
        for i in range(3, 7):
            y[i] *= hn
        if store:
            _end_node_values(y, sd, row + 4, xs)
            for i in range(N_STATE):
                ynodes[j, i] = y[i]
    # tip: n(L) = F + m_tip (g - a_tip), a_tip = R (q_t + w x q); m(L) = M
    tip_row = (n - 1) * STAGES_PER_INTERVAL + 4
    h0 = y[3]
    h1 = y[4]
    h2 = y[5]
    h3 = y[6]
    qx = y[13]
    qy = y[14]
    qz = y[15]
    wx = y[16]
    wy = y[17]
    wz = y[18]
    ax = c0 * qx + sd[tip_row, 18] + wy * qz - wz * qy
    ay = c0 * qy + sd[tip_row, 19] + wz * qx - wx * qz
    az = c0 * qz + sd[tip_row, 20] + wx * qy - wy * qx
    gx = h0 * h0 + h1 * h1 - h2 * h2 - h3 * h3
    acc0 = gx * ax + 2.0 * (h1 * h2 - h0 * h3) * ay + 2.0 * (h1 * h3 + h0 * h2) * az
    acc1 = 2.0 * (h1 * h2 + h0 * h3) * ax + (h0 * h0 - h1 * h1 + h2 * h2 - h3 * h3) * ay \
        + 2.0 * (h2 * h3 - h0 * h1) * az
    acc2 = 2.0 * (h1 * h3 - h0 * h2) * ax + 2.0 * (h2 * h3 + h0 * h1) * ay \
        + (h0 * h0 - h1 * h1 - h2 * h2 + h3 * h3) * az
    lam = prm[P_LOAD_SCALE]
    mt = prm[P_TIP_MASS]
    res[0] = (y[7] - lam * (prm[P_TIP_F] + mt * prm[P_GRAVITY]) + mt * acc0) / sn
    res[1] = (y[8] - lam * (prm[P_TIP_F + 1] + mt * prm[P_GRAVITY + 1]) + mt * acc1) / sn
    res[2] = (y[9] - lam * (prm[P_TIP_F + 2] + mt * prm[P_GRAVITY + 2]) + mt * acc2) / sn
    for i in range(3):
        res[3 + i] = (y[10 + i] - lam * prm[P_TIP_M + i]) / sm
    rmax = 0.0
    for i in range(6):
        a = abs(res[i])
        if not math.isfinite(a):
            return np.nan
        if a > rmax:
            rmax = a
    return rmax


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
    they are committed (history xc, xp, xt; node states ynodes (N+1, 19)); on failure z, the
    history and ynodes are left unchanged. Returns (status, iterations, sweeps, residual)."""
    c0 = coef[0]
    prm[P_C0] = c0
    stage_actuation(act, amap, afrac, nrow, sp, sact, n, prm[P_STRAIN_PROFILE] != 0.0)
    prepare(c0, coef[1], coef[2], coef[3], sp, sact, ext, xc, xp, xt, sd, prm[P_LOAD_SCALE],
            prm[P_DIST] != 0.0, comp, n)
    zs = nw[13, :6]
    for i in range(6):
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
        for i in range(6):
            zhist[2, i] = zhist[1, i]
            zhist[1, i] = zhist[0, i]
            zhist[0, i] = z[i]
        nhist[0] += 1
    else:
        for i in range(6):
            z[i] = zs[i]
        jstate[0] = 0
    return status, it, sweeps, res


def new_work_arrays():
    """Scratch arrays of the kernels: work (13, 19) and nw (14, 7)."""
    return np.zeros((13, N_STATE)), np.zeros((14, 7))


@njit(cache=True, fastmath=_FM, error_model="numpy")
def update_sections(sp0, xc, sp, scale, n):
    """Sections of an incompressible rod from its own stretch: A/A0 = 1/|v| per stage point.

    sp0 (5N, N_SP): the undeformed sections; xc (5N, 12): the committed stage values (v - v*
    first); writes sp and scale (5N,) = A/A0. Stiffness and damping scale with A (K_se, B_se) and
    A^2 (K_bt, B_bt: the radius scales isotropically); the mass per reference length is conserved
    (rho A0); the rotary inertia per reference length scales with A (the same mass at a squared
    radius of gyration proportional to A); the drag diameter with sqrt(A); the buoyant weight is
    unchanged (the element's volume A |v| ds = A0 ds is conserved)."""
    for row in range(n * STAGES_PER_INTERVAL):
        vx = xc[row, 0]
        vy = xc[row, 1]
        vz = 1.0 + xc[row, 2]
        a = 1.0 / math.sqrt(vx * vx + vy * vy + vz * vz)
        scale[row] = a
        a2 = a * a
        for i in range(3):
            sp[row, SP_KSE + i] = sp0[row, SP_KSE + i] * a
            sp[row, SP_KBT + i] = sp0[row, SP_KBT + i] * a2
            sp[row, SP_BSE + i] = sp0[row, SP_BSE + i] * a
            sp[row, SP_BBT + i] = sp0[row, SP_BBT + i] * a2
            sp[row, SP_RHOJ + i] = sp0[row, SP_RHOJ + i] * a
            sp[row, SP_DRAG + i] = sp0[row, SP_DRAG + i] * math.sqrt(a)
            sp[row, SP_WEIGHT + i] = sp0[row, SP_WEIGHT + i]
        sp[row, SP_RHOA] = sp0[row, SP_RHOA]
