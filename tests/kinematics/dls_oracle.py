"""The DLS attempt in plain numpy, vectorised over many poses: the oracle the compiled kernel
(`services.kinematics.ik_kernel.refine`) is checked against (tests/kinematics/test_ik_kernel.py).

The same algorithm (see `services.kinematics.spatial_ik`'s docstring), written the other way: one
numpy pass per iteration over the rows still active (converged, stalled or exhausted rows leave),
the damped normal equations solved by a Cholesky unrolled over their m ≤ 6 entries. It was the
service's path without numba; numba is required now, so only the tests run it.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x (N, m) with a x = b for symmetric positive definite a (N, m, m), b (N, m): Cholesky
    unrolled over the m ≤ 6 entries, vectorised over N."""
    m = a.shape[-1]
    low: list[list[Any]] = [[None] * m for _ in range(m)]
    for j in range(m):
        s = a[:, j, j].copy()
        for k in range(j):
            s -= low[j][k] * low[j][k]
        d = np.sqrt(s)
        low[j][j] = d
        inv = 1.0 / d
        for i in range(j + 1, m):
            s = a[:, i, j].copy()
            for k in range(j):
                s -= low[i][k] * low[j][k]
            low[i][j] = s * inv
    y: list[np.ndarray] = []
    for i in range(m):
        s = b[:, i].copy()
        for k in range(i):
            s -= low[i][k] * y[k]
        y.append(s / low[i][i])
    x: list[Any] = [None] * m
    for i in reversed(range(m)):
        s = y[i]
        for k in range(i + 1, m):
            s = s - low[k][i] * x[k]
        x[i] = s / low[i][i]
    return np.stack(x, -1)


def batch_step(ik, jac, e, lam, q, opt, projections):
    """The LM step for each row, limit-blocked columns dropped, clamped into the limits."""
    eye = np.eye(ik.rows)
    dq = np.einsum(
        "nrj,nr->nj", jac, spd_solve(jac @ np.swapaxes(jac, 1, 2) + lam[:, None, None] * eye, e)
    )
    cand = q + dq
    blocked = (cand < ik.lower) | (cand > ik.upper)
    # blocked joints go to their limit, the others solve for the error that leaves
    fixed = np.zeros_like(blocked)
    for _ in range(projections):
        rows = np.flatnonzero(blocked.any(axis=1))
        if not rows.size:
            break
        fixed[rows] |= blocked[rows]
        b = fixed[rows]
        jr = jac[rows]
        shift = np.where(b, np.clip(cand[rows], ik.lower, ik.upper) - q[rows], 0.0)
        e_rest = e[rows] - np.einsum("nij,nj->ni", jr, shift)
        jb = jr * ~b[:, None, :]
        # (J M)(J M)ᵀ = (J M) Jᵀ for a 0/1 diagonal M
        free = np.einsum(
            "nrj,nr->nj",
            jb,
            spd_solve(jb @ np.swapaxes(jr, 1, 2) + lam[rows, None, None] * eye, e_rest),
        )
        dq[rows] = np.where(b, shift, free)
        cand = q + dq
        blocked = ((cand < ik.lower) | (cand > ik.upper)) & ~fixed
    step = np.sqrt(np.einsum("ni,ni->n", dq, dq))
    long = step > opt.max_step
    if long.any():
        dq[long] *= (opt.max_step / step[long])[:, None]
    return np.clip(q + dq, ik.lower, ik.upper)


def batch_refine(ik, targets, q0, opt=None, projections=None):
    """One LM attempt per row of targets (N, 4, 4) from q0 (N, dof), as `ik` (a `SpatialIK`)
    would make it with `opt` (default: its options) and `projections` passes of the limit
    projection (default: its own). Returns (q, ok, pos_err, rot_err, iterations (N,)): each
    row's Jacobian evaluations, as the kernel counts them."""
    opt = opt or ik.options
    projections = ik.projections if projections is None else projections
    n = len(targets)
    q = ik.clamp(q0)
    pose, jac = ik._batch_fk_jac(q)
    e, ep, er = ik._batch_error(targets, pose)
    cost = np.einsum("ni,ni->n", e, e)
    lam = np.full(n, opt.damping)
    ok = (ep <= opt.tol_position) & (er <= opt.tol_orientation)
    active = np.flatnonzero(~ok)
    window = opt.stall_window
    history = np.empty((opt.max_iterations + 1, n))  # cost after each Jacobian evaluation
    history[0] = cost
    resets = np.full(n, opt.stall_resets)
    since = np.zeros(n, dtype=int)  # the evaluation from which the stall window counts
    evaluations = np.ones(n, dtype=int)
    iterations = 1
    while active.size and iterations < opt.max_iterations:
        cand = batch_step(ik, jac[active], e[active], lam[active], q[active], opt, projections)
        c_pose, c_jac = ik._batch_fk_jac(cand)
        c_e, c_ep, c_er = ik._batch_error(targets[active], c_pose)
        c_cost = np.einsum("ni,ni->n", c_e, c_e)
        evaluations[active] += 1
        better = c_cost < cost[active]
        acc = active[better]
        q[acc], jac[acc], e[acc], ep[acc], er[acc], cost[acc] = (
            cand[better], c_jac[better], c_e[better], c_ep[better], c_er[better], c_cost[better]
        )  # fmt: skip
        lam[acc] = np.maximum(lam[acc] * opt.damping_down, opt.damping_min)
        rej = active[~better]
        lam[rej] *= opt.damping_up
        history[iterations, active] = cost[active]
        iterations += 1
        ok[active] = (ep[active] <= opt.tol_position) & (er[active] <= opt.tol_orientation)
        active = active[~ok[active]]
        stalled = lam[active] > opt.damping_max
        if iterations > window:
            old = history[iterations - 1 - window, active]
            stalled |= (iterations - since[active] > window) & (
                cost[active] > opt.stall_ratio * old
            )
        give_up = stalled & (resets[active] == 0)
        reset = active[stalled & ~give_up]
        resets[reset] -= 1
        since[reset] = iterations - 1
        lam[reset] = opt.damping
        active = active[~give_up]
    return q, ok, ep, er, evaluations
