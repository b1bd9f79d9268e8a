"""The DLS attempt without numba: generated straight-line Python for one pose, numpy over many.

`SpatialIK` uses these when `ik_kernel.AVAILABLE` is False; the same algorithm as the kernels
(see `spatial_ik`'s docstring), kept as the reference they were checked against.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x (N, m) with a x = b for symmetric positive definite a (N, m, m), b (N, m): Cholesky
    unrolled over the m ≤ 6 entries, vectorised over N (4× faster than np.linalg.solve's
    per-matrix LU at N = 10,000, m = 6)."""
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


def refine_python(ik, target_flat, q0):
    """`SpatialIK._refine` in the generated straight-line Python (no numba)."""
    opt = ik.options
    lo, hi = ik._lo, ik._hi
    n = ik.dof
    tol_p, tol_r = opt.tol_position, opt.tol_orientation
    q = [min(max(v, lo[i]), hi[i]) for i, v in enumerate(q0)]
    pose, jac = ik._fk_jac(*q)
    e, ep, er = ik._error(target_flat, pose)
    cost = sum(v * v for v in e)
    lam = opt.damping
    iterations = 1
    window, ratio, max_step2 = opt.stall_window, opt.stall_ratio, opt.max_step * opt.max_step
    history = [cost]
    resets, since = opt.stall_resets, 0
    while True:
        if ep <= tol_p and er <= tol_r:
            return q, True, ep, er, iterations
        if iterations >= opt.max_iterations:
            return q, False, ep, er, iterations
        if lam > opt.damping_max or (
            iterations - since > window and cost > ratio * history[iterations - 1 - window]
        ):
            if not resets:
                return q, False, ep, er, iterations
            resets, since, lam = resets - 1, iterations - 1, opt.damping
        dq = ik._solve(jac, e, lam)
        cand = ik._advance(q, dq)
        if cand is None:
            # The joints the step would push past a limit go to the limit; the others are
            # solved again, without those columns, for the error that leaves (repeated while
            # that pushes further joints past theirs).
            rows = ik.rows
            shift: dict[int, float] = {}
            jl = list(jac)
            e_rest = list(e)
            for _ in range(ik.projections):
                blocked = [
                    i for i in range(n) if i not in shift and not lo[i] <= q[i] + dq[i] <= hi[i]
                ]
                if not blocked:
                    break
                for i in blocked:
                    d = shift[i] = min(max(q[i] + dq[i], lo[i]), hi[i]) - q[i]
                    for r in range(rows):
                        e_rest[r] -= jl[r * n + i] * d
                        jl[r * n + i] = 0.0
                dq = list(ik._solve(jl, e_rest, lam))
                for i, d in shift.items():
                    dq[i] = d
            step2 = sum(v * v for v in dq)
            if step2 > max_step2:
                k = math.sqrt(max_step2 / step2)
                dq = [v * k for v in dq]
            cand = [min(max(q[i] + dq[i], lo[i]), hi[i]) for i in range(n)]
        c_pose, c_jac = ik._fk_jac(*cand)
        iterations += 1
        c_e, c_ep, c_er = ik._error(target_flat, c_pose)
        c_cost = sum(v * v for v in c_e)
        if c_cost < cost:
            q, jac, e, ep, er, cost = cand, c_jac, c_e, c_ep, c_er, c_cost
            lam = max(lam * opt.damping_down, opt.damping_min)
        else:
            lam *= opt.damping_up
        history.append(cost)


def batch_step(ik, jac, e, lam, q):
    """The LM step for each row, limit-blocked columns dropped, clamped into the limits."""
    eye = np.eye(ik.rows)
    dq = np.einsum(
        "nrj,nr->nj", jac, spd_solve(jac @ np.swapaxes(jac, 1, 2) + lam[:, None, None] * eye, e)
    )
    cand = q + dq
    blocked = (cand < ik.lower) | (cand > ik.upper)
    # as in `_refine`: blocked joints go to their limit, the others solve for the rest
    fixed = np.zeros_like(blocked)
    for _ in range(ik.batch_projections):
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
    long = step > ik.options.max_step
    if long.any():
        dq[long] *= (ik.options.max_step / step[long])[:, None]
    return np.clip(q + dq, ik.lower, ik.upper)


def batch_refine(ik, targets, q0, opt):
    """`SpatialIK._batch_refine` vectorised in numpy over the rows still active (no numba)."""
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
    iterations = 1
    while active.size and iterations < opt.max_iterations:
        cand = batch_step(ik, jac[active], e[active], lam[active], q[active])
        c_pose, c_jac = ik._batch_fk_jac(cand)
        c_e, c_ep, c_er = ik._batch_error(targets[active], c_pose)
        c_cost = np.einsum("ni,ni->n", c_e, c_e)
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
    return q, ok, ep, er, iterations
