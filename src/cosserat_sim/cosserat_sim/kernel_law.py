"""Compiled (numba) constitutive law of the Cosserat rod (Till, Aloi & Rucker 2019, eq. 8 with
active stress / affine actuation and Kelvin-Voigt damping), its per-step data and the sections.

- stage_actuation: node commands -> actuation at every stage point;
- prepare: the per-step stage data sd (inverse stiffness, constant right-hand side, BDF history,
  distributed loads) of the diagonal law K (x - x*) + B x_t = R^T (n, m) + actuation;
- rotation: R of a state's quaternion (used wherever the law maps global n, m to local);
- end_node_values: the law evaluated at an interval's end node;
- update_sections: the sections of an incompressible rod from its own stretch.
Array layout: kernel_layout.
"""
from __future__ import annotations

import math

from numba import njit

from .kernel_layout import (
    _FM,
    ACT_OFFSET,
    ACT_RATE_GAIN,
    ACT_STRAIN_GAIN,
    N_ACT,
    N_STAGE_VALUES,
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
    SP_BBT,
    SP_BSE,
    SP_DRAG,
    SP_KBT,
    SP_KSE,
    SP_RHOA,
    SP_RHOJ,
    SP_WEIGHT,
    STAGES_PER_INTERVAL,
    W_M,
    W_N,
    X_Q,
    X_V,
    Y_H,
    Y_N,
    Y_Q,
)


# inline="always": numba splices the body into the caller before LLVM sees it, so the caller is
# optimised as one body; a call boundary would let fastmath reassociate the caller differently.
@njit(cache=True, fastmath=_FM, error_model="numpy", inline="always")
def rotation(h0, h1, h2, h3):
    """R (3 x 3, local -> global) of the quaternion h = (h0, h1, h2, h3) (w, x, y, z; any norm,
    divided out by |h|^2) as the tuple (r00, r01, r02, r10, r11, r12, r20, r21, r22),
    row-major."""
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
    return r00, r01, r02, r10, r11, r12, r20, r21, r22


@njit(cache=True, fastmath=_FM, error_model="numpy")
def stage_actuation(act, amap, afrac, nrow, sp, sact, n, strain_profile):
    """Node actuation act (N+1, N_ACT) -> stage actuation sact (5N, N_ACT) over the material it
    owns.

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
                ks = sp[row, SP_KSE + i]
                ca = wa * ks / sp[nrow[ia], SP_KSE + i]
                cb = wb * ks / sp[nrow[ib], SP_KSE + i]
            # the offset, strain-gain and rate-gain blocks alike
            for c in range(ACT_OFFSET, N_ACT, ACT_STRAIN_GAIN - ACT_OFFSET):
                sact[row, c + i] = ca * act[ia, c + i] + cb * act[ib, c + i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def prepare(c0, c1, c2, d1, sp, sact, ext, xc, xp, xt, sd, lam, dist, comp, n):
    """Build the per-step stage data sd (5N, N_SD) from section properties sp (5N, N_SP),
    stage actuation sact (5N, N_ACT: offset, strain_gain, rate_gain), node external loads ext
    (N+1, 6: global force N/m, moment N m/m), and the history xc, xp, xt (5N, 12) = X(i-1), X(i-2),
    X_t(i-1). lam scales every load (homotopy); dist = 1 for the distributed_load model;
    comp = 1 cancels gravity and drag (environment compensation)."""
    for j in range(1, n + 1):
        for k in range(STAGES_PER_INTERVAL):
            row = (j - 1) * STAGES_PER_INTERVAL + k
            for i in range(6):
                stiff = sp[row, SP_KSE + i]
                damp = sp[row, SP_BSE + i]
                a = sact[row, ACT_OFFSET + i]
                pg = sact[row, ACT_STRAIN_GAIN + i]
                dg = sact[row, ACT_RATE_GAIN + i]
                xh = c1 * xc[row, i] + c2 * xp[row, i] + d1 * xt[row, i]
                # the law in terms of xi = x - x*:  a - P x - D x_t = (a - P x*) - P xi - D xi_t
                # (x* = e_z: only the extension column has a nonzero rest value)
                a0 = lam * (a - pg) if i == X_V + 2 else lam * a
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
            for i in range(X_Q, N_STAGE_VALUES):
                sd[row, SD_XH + i] = c1 * xc[row, i] + c2 * xp[row, i] + d1 * xt[row, i]
            sd[row, SD_RHOA] = sp[row, SP_RHOA]
            for i in range(3):
                sd[row, SD_RHOJ + i] = sp[row, SP_RHOJ + i]
                if comp:
                    sd[row, SD_DRAG + i] = 0.0
                    sd[row, SD_FC + i] = lam * ext[j, W_N + i]
                else:
                    sd[row, SD_DRAG + i] = sp[row, SP_DRAG + i]
                    sd[row, SD_FC + i] = lam * (sp[row, SP_WEIGHT + i] + ext[j, W_N + i])
                sd[row, SD_LC + i] = lam * ext[j, W_M + i]


@njit(cache=True, fastmath=_FM, error_model="numpy")
def end_node_values(y, sd, row, xs):
    """X at the end node ``row`` of state y (N_STATE,): v - v*, u by the law with the interval's
    own data sd, and q, w copied; written to xs[row] (xs (5N, N_STAGE_VALUES))."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation(y[Y_H], y[Y_H + 1], y[Y_H + 2],
                                                          y[Y_H + 3])
    # b = 0: v from n (X_V, SD columns 0..2); b = 1: u from m (X_U, SD columns 3..5)
    for b in range(2):
        ox = y[Y_N + 3 * b]
        oy = y[Y_N + 1 + 3 * b]
        oz = y[Y_N + 2 + 3 * b]
        xs[row, X_V + 3 * b] = sd[row, SD_INV + 3 * b] * (r00 * ox + r10 * oy + r20 * oz
                                                          + sd[row, SD_RC + 3 * b])
        xs[row, X_V + 3 * b + 1] = sd[row, SD_INV + 3 * b + 1] * (r01 * ox + r11 * oy + r21 * oz
                                                                  + sd[row, SD_RC + 1 + 3 * b])
        xs[row, X_V + 3 * b + 2] = sd[row, SD_INV + 3 * b + 2] * (r02 * ox + r12 * oy + r22 * oz
                                                                  + sd[row, SD_RC + 2 + 3 * b])
    for i in range(6):
        xs[row, X_Q + i] = y[Y_Q + i]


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
        vx = xc[row, X_V]
        vy = xc[row, X_V + 1]
        vz = 1.0 + xc[row, X_V + 2]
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
