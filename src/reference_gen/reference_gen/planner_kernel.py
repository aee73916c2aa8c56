"""The planner's Levenberg-Marquardt iterations, compiled (numba): the whole loop runs without
returning to Python, which is what keeps a goal's planning within a control period.

The algorithm (docs/planner.md, reference_gen.planner): each step is the damped Gauss-Newton step
on the goal residual closest to the regularization target z_ref (the null-space pull) while the
pull is on; the pull stops once its steps are shorter than null_tol or a step is refused, and
plain damped Gauss-Newton converges onto the goal. Steps are limited to max_step (a trust
region), projected onto the bounds, and accepted when the goal's cost does not grow (or stays
within tol). A refused step is retried ten times more damped.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .kinematics import _chain, _mm, _points, _rotation_log, _tip

POSE, SHAPE = 0, 1


@njit(cache=True)
def _strains(z, free, scale, n):
    x = np.zeros((n, 6))
    for k in range(n):
        x[k, 2] = 1.0
    c = free.size
    for k in range(n):
        for j in range(c):
            x[k, free[j]] += z[k * c + j] / scale[k * c + j]
    return x


@njit(cache=True)
def _residual(mode, z, lengths, free, scale, goal_p, goal_r, has_rot, weight, pts, seg, sigma):
    """Weighted goal residual r (m) and its Jacobian (rows, z) at z."""
    n = lengths.size
    c = free.size
    x = _strains(z, free, scale, n)
    positions = np.empty((n + 1, 3))
    rotations = np.empty((n + 1, 3, 3))
    if mode == POSE:
        full = np.empty((6, 6 * n))
        _tip(lengths, x, positions, rotations, full)
        rows = 6 if has_rot else 3
        r = np.empty(rows)
        jac = np.empty((rows, n * c))
        for i in range(3):
            r[i] = goal_p[i] - positions[n, i]
        if has_rot:
            e = _rotation_log(_mm(goal_r, rotations[n].T.copy()))
            for i in range(3):
                r[3 + i] = weight * e[i]
        for k in range(n):
            for j in range(c):
                col = 6 * k + free[j]
                for i in range(rows):
                    w = weight if i >= 3 else 1.0
                    jac[i, k * c + j] = w * full[i, col] / scale[k * c + j]
        return r, jac
    m = pts.shape[0]
    twists = np.empty((n, 6, 6))
    _chain(lengths, x, True, positions, rotations, twists)
    points = np.empty((m, 3))
    frames = np.empty((m, 3, 3))
    pj = np.empty((m, 3, 6 * n))
    _points(lengths, x, seg, sigma, positions, rotations, twists, True, points, frames, pj)
    r = np.empty(3 * m)
    jac = np.empty((3 * m, n * c))
    for i in range(m):
        for a in range(3):
            r[3 * i + a] = pts[i, a] - points[i, a]
            for k in range(n):
                for j in range(c):
                    jac[3 * i + a, k * c + j] = pj[i, a, 6 * k + free[j]] / scale[k * c + j]
    return r, jac


@njit(cache=True)
def _damped_step(jac, rhs, mu):
    """argmin |J d - rhs|^2 + mu |d|^2, in the smaller normal-equation form."""
    m, n = jac.shape
    if m <= n:
        a = jac @ jac.T
        for i in range(m):
            a[i, i] += mu
        return jac.T @ np.linalg.solve(a, rhs)
    a = jac.T @ jac
    for i in range(n):
        a[i, i] += mu
    return np.linalg.solve(a, jac.T @ rhs)


@njit(cache=True)
def lm(mode, z, z_ref, has_ref, lower, upper, lengths, free, scale, goal_p, goal_r, has_rot,
       weight, pts, seg, sigma, tol, mu, mu_min, mu_max, max_iterations, null_tol, step_tol,
       max_step):
    """LM from z (module docstring); returns the last accepted z and the iterations used."""
    r, jac = _residual(mode, z, lengths, free, scale, goal_p, goal_r, has_rot, weight, pts, seg,
                       sigma)
    cost = r @ r
    pull = has_ref
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        d = (z_ref - z) if pull else np.zeros_like(z)
        step = d + _damped_step(jac, r - jac @ d, mu)
        longest = np.abs(step).max()
        if longest > max_step:
            step *= max_step / longest
        z_new = np.minimum(np.maximum(z + step, lower), upper)
        r_new, jac_new = _residual(mode, z_new, lengths, free, scale, goal_p, goal_r, has_rot,
                                   weight, pts, seg, sigma)
        cost_new = r_new @ r_new
        moved = np.abs(z_new - z).max()
        if cost_new <= max(cost, tol):
            stalled = (not pull) and cost_new > tol and cost - cost_new <= 1e-8 * cost
            z, r, jac, cost = z_new, r_new, jac_new, cost_new
            mu = max(mu / 10.0, mu_min)
            if pull and moved <= null_tol:
                pull = False
            if ((not pull) and cost <= tol) or stalled or moved <= step_tol:
                break
        else:
            mu *= 10.0
            pull = False
            if mu > mu_max:
                break
    return z, iterations
