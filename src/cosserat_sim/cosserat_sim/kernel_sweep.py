"""Compiled (numba) RK4 integration of the Cosserat rod in arc length (Till, Aloi & Rucker 2019,
eqs. 1, 2, 8 with the BDF-alpha time derivatives of eq. 5): one sweep from the base wrench to the
tip and the scaled tip residual of the shooting problem. Allocation-free; array layout:
kernel_layout, per-step data: kernel_law.prepare.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kernel_law import end_node_values, rotation
from .kernel_layout import (
    _FM,
    END_NODE,
    N_STATE,
    P_C0,
    P_DIST,
    P_DS,
    P_GRAVITY,
    P_LOAD_SCALE,
    P_SCALE_M,
    P_SCALE_N,
    P_TIP_F,
    P_TIP_M,
    P_TIP_MASS,
    SD_ACTC,
    SD_ACTG,
    SD_DRAG,
    SD_FC,
    SD_INV,
    SD_LC,
    SD_RC,
    SD_RHOA,
    SD_RHOJ,
    SD_XH,
    STAGES_PER_INTERVAL,
    W_M,
    W_N,
    X_Q,
    X_U,
    X_V,
    X_W,
    Y_H,
    Y_M,
    Y_N,
    Y_P,
    Y_Q,
    Y_W,
)


@njit(cache=True, fastmath=_FM, error_model="numpy")
def _deriv(y, dy, sd, row, c0, dist, store, xs):
    """dy (N_STATE,) = y_s at stage point ``row`` (eqs. 1, 2, 8 with BDF rates c0 x + x_h);
    stores X (v - v*, u, q, w) into xs[row] if asked."""
    h0 = y[Y_H]
    h1 = y[Y_H + 1]
    h2 = y[Y_H + 2]
    h3 = y[Y_H + 3]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation(h0, h1, h2, h3)
    nx = y[Y_N]
    ny = y[Y_N + 1]
    nz = y[Y_N + 2]
    mx = y[Y_M]
    my = y[Y_M + 1]
    mz = y[Y_M + 2]
    qx = y[Y_Q]
    qy = y[Y_Q + 1]
    qz = y[Y_Q + 2]
    wx = y[Y_W]
    wy = y[Y_W + 1]
    wz = y[Y_W + 2]
    # constitutive law, diagonal (eq. 8 with active stress / affine actuation)
    vx = sd[row, SD_INV + X_V] * (r00 * nx + r10 * ny + r20 * nz + sd[row, SD_RC + X_V])
    vy = sd[row, SD_INV + X_V + 1] * (r01 * nx + r11 * ny + r21 * nz + sd[row, SD_RC + X_V + 1])
    ez = sd[row, SD_INV + X_V + 2] * (r02 * nx + r12 * ny + r22 * nz
                                      + sd[row, SD_RC + X_V + 2])  # v_z - 1
    vz = 1.0 + ez
    ux = sd[row, SD_INV + X_U] * (r00 * mx + r10 * my + r20 * mz + sd[row, SD_RC + X_U])
    uy = sd[row, SD_INV + X_U + 1] * (r01 * mx + r11 * my + r21 * mz + sd[row, SD_RC + X_U + 1])
    uz = sd[row, SD_INV + X_U + 2] * (r02 * mx + r12 * my + r22 * mz + sd[row, SD_RC + X_U + 2])
    vtx = c0 * vx + sd[row, SD_XH + X_V]
    vty = c0 * vy + sd[row, SD_XH + X_V + 1]
    vtz = c0 * ez + sd[row, SD_XH + X_V + 2]
    utx = c0 * ux + sd[row, SD_XH + X_U]
    uty = c0 * uy + sd[row, SD_XH + X_U + 1]
    utz = c0 * uz + sd[row, SD_XH + X_U + 2]
    qtx = c0 * qx + sd[row, SD_XH + X_Q]
    qty = c0 * qy + sd[row, SD_XH + X_Q + 1]
    qtz = c0 * qz + sd[row, SD_XH + X_Q + 2]
    wtx = c0 * wx + sd[row, SD_XH + X_W]
    wty = c0 * wy + sd[row, SD_XH + X_W + 1]
    wtz = c0 * wz + sd[row, SD_XH + X_W + 2]
    # local distributed loads: square-law drag, distributed actuation
    fx = -sd[row, SD_DRAG] * qx * abs(qx)
    fy = -sd[row, SD_DRAG + 1] * qy * abs(qy)
    fz = -sd[row, SD_DRAG + 2] * qz * abs(qz)
    lx = 0.0
    ly = 0.0
    lz = 0.0
    if dist:
        fx += sd[row, SD_ACTC + X_V] - sd[row, SD_ACTG + X_V] * vx
        fy += sd[row, SD_ACTC + X_V + 1] - sd[row, SD_ACTG + X_V + 1] * vy
        fz += sd[row, SD_ACTC + X_V + 2] - sd[row, SD_ACTG + X_V + 2] * ez
        lx = sd[row, SD_ACTC + X_U] - sd[row, SD_ACTG + X_U] * ux
        ly = sd[row, SD_ACTC + X_U + 1] - sd[row, SD_ACTG + X_U + 1] * uy
        lz = sd[row, SD_ACTC + X_U + 2] - sd[row, SD_ACTG + X_U + 2] * uz
    rho_a = sd[row, SD_RHOA]
    ax = rho_a * (wy * qz - wz * qy + qtx) - fx
    ay = rho_a * (wz * qx - wx * qz + qty) - fy
    az = rho_a * (wx * qy - wy * qx + qtz) - fz
    jx = sd[row, SD_RHOJ] * wx
    jy = sd[row, SD_RHOJ + 1] * wy
    jz = sd[row, SD_RHOJ + 2] * wz
    bx = wy * jz - wz * jy + sd[row, SD_RHOJ] * wtx - lx
    by = wz * jx - wx * jz + sd[row, SD_RHOJ + 1] * wty - ly
    bz = wx * jy - wy * jx + sd[row, SD_RHOJ + 2] * wtz - lz
    psx = r00 * vx + r01 * vy + r02 * vz
    psy = r10 * vx + r11 * vy + r12 * vz
    psz = r20 * vx + r21 * vy + r22 * vz
    dy[Y_P] = psx
    dy[Y_P + 1] = psy
    dy[Y_P + 2] = psz
    dy[Y_H] = 0.5 * (-h1 * ux - h2 * uy - h3 * uz)
    dy[Y_H + 1] = 0.5 * (h0 * ux + h2 * uz - h3 * uy)
    dy[Y_H + 2] = 0.5 * (h0 * uy + h3 * ux - h1 * uz)
    dy[Y_H + 3] = 0.5 * (h0 * uz + h1 * uy - h2 * ux)
    dy[Y_N] = r00 * ax + r01 * ay + r02 * az - sd[row, SD_FC]
    dy[Y_N + 1] = r10 * ax + r11 * ay + r12 * az - sd[row, SD_FC + 1]
    dy[Y_N + 2] = r20 * ax + r21 * ay + r22 * az - sd[row, SD_FC + 2]
    dy[Y_M] = r00 * bx + r01 * by + r02 * bz - (psy * nz - psz * ny) - sd[row, SD_LC]
    dy[Y_M + 1] = r10 * bx + r11 * by + r12 * bz - (psz * nx - psx * nz) - sd[row, SD_LC + 1]
    dy[Y_M + 2] = r20 * bx + r21 * by + r22 * bz - (psx * ny - psy * nx) - sd[row, SD_LC + 2]
    dy[Y_Q] = vtx - (uy * qz - uz * qy) + (wy * vz - wz * vy)
    dy[Y_Q + 1] = vty - (uz * qx - ux * qz) + (wz * vx - wx * vz)
    dy[Y_Q + 2] = vtz - (ux * qy - uy * qx) + (wx * vy - wy * vx)
    dy[Y_W] = utx - (uy * wz - uz * wy)
    dy[Y_W + 1] = uty - (uz * wx - ux * wz)
    dy[Y_W + 2] = utz - (ux * wy - uy * wx)
    if store:
        xs[row, X_V] = vx
        xs[row, X_V + 1] = vy
        xs[row, X_V + 2] = ez
        xs[row, X_U] = ux
        xs[row, X_U + 1] = uy
        xs[row, X_U + 2] = uz
        xs[row, X_Q] = qx
        xs[row, X_Q + 1] = qy
        xs[row, X_Q + 2] = qz
        xs[row, X_W] = wx
        xs[row, X_W + 1] = wy
        xs[row, X_W + 2] = wz


@njit(cache=True, fastmath=_FM, error_model="numpy")
def sweep(z, sd, prm, n, store, xs, ynodes, work, res):
    """Integrate the rod from the base wrench z (6, scaled by P_SCALE_N, P_SCALE_M) to the tip;
    res (6) = scaled tip residual. Returns its max-norm (NaN if not finite). With store, writes
    stage values xs (5N, N_STAGE_VALUES) and node states ynodes (N+1, N_STATE). work: (13,
    N_STATE) scratch (rows 0..5 used here)."""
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
    y[Y_H] = 1.0
    for i in range(3):
        y[Y_N + i] = z[W_N + i] * sn
        y[Y_M + i] = z[W_M + i] * sm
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
        hn = 1.0 / math.sqrt(y[Y_H] * y[Y_H] + y[Y_H + 1] * y[Y_H + 1] + y[Y_H + 2] * y[Y_H + 2]
                             + y[Y_H + 3] * y[Y_H + 3])
        for i in range(Y_H, Y_H + 4):
            y[i] *= hn
        if store:
            end_node_values(y, sd, row + END_NODE, xs)
            for i in range(N_STATE):
                ynodes[j, i] = y[i]
    # tip: n(L) = F + m_tip (g - a_tip), a_tip = R (q_t + w x q); m(L) = M
    tip_row = (n - 1) * STAGES_PER_INTERVAL + END_NODE
    h0 = y[Y_H]
    h1 = y[Y_H + 1]
    h2 = y[Y_H + 2]
    h3 = y[Y_H + 3]
    qx = y[Y_Q]
    qy = y[Y_Q + 1]
    qz = y[Y_Q + 2]
    wx = y[Y_W]
    wy = y[Y_W + 1]
    wz = y[Y_W + 2]
    ax = c0 * qx + sd[tip_row, SD_XH + X_Q] + wy * qz - wz * qy
    ay = c0 * qy + sd[tip_row, SD_XH + X_Q + 1] + wz * qx - wx * qz
    az = c0 * qz + sd[tip_row, SD_XH + X_Q + 2] + wx * qy - wy * qx
    # R of the unit quaternion written without the 1/|h|^2 of kernel_law.rotation (h is
    # normalised above)
    gx = h0 * h0 + h1 * h1 - h2 * h2 - h3 * h3
    acc0 = gx * ax + 2.0 * (h1 * h2 - h0 * h3) * ay + 2.0 * (h1 * h3 + h0 * h2) * az
    acc1 = 2.0 * (h1 * h2 + h0 * h3) * ax + (h0 * h0 - h1 * h1 + h2 * h2 - h3 * h3) * ay \
        + 2.0 * (h2 * h3 - h0 * h1) * az
    acc2 = 2.0 * (h1 * h3 - h0 * h2) * ax + 2.0 * (h2 * h3 + h0 * h1) * ay \
        + (h0 * h0 - h1 * h1 - h2 * h2 + h3 * h3) * az
    lam = prm[P_LOAD_SCALE]
    mt = prm[P_TIP_MASS]
    res[W_N] = (y[Y_N] - lam * (prm[P_TIP_F] + mt * prm[P_GRAVITY]) + mt * acc0) / sn
    res[W_N + 1] = (y[Y_N + 1] - lam * (prm[P_TIP_F + 1] + mt * prm[P_GRAVITY + 1])
                    + mt * acc1) / sn
    res[W_N + 2] = (y[Y_N + 2] - lam * (prm[P_TIP_F + 2] + mt * prm[P_GRAVITY + 2])
                    + mt * acc2) / sn
    for i in range(3):
        res[W_M + i] = (y[Y_M + i] - lam * prm[P_TIP_M + i]) / sm
    rmax = 0.0
    for i in range(6):
        a = abs(res[i])
        if not math.isfinite(a):
            return np.nan
        if a > rmax:
            rmax = a
    return rmax
