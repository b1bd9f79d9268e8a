"""The damped-least-squares attempt compiled with numba: one pose, or many in one call.

The one implementation of `SpatialIK`'s attempt (see `spatial_ik`'s docstring: LM on the
world-frame pose error, limit projection, step cap, stall window with one λ reset), over the
chain's z-form (`ZChain`: constant origins, each joint about or along its frame's z axis) given as
arrays (`kernel_layout`). An attempt costs about a microsecond per iteration: with the network's
seeds a pose takes 2–5 iterations, so the Python-level call overhead, not the arithmetic, is what
is left of a single-pose solve. numba is a pinned dependency (requirements.txt).

The first call of each function compiles it (a few seconds; cached on disk next to this file by
numba's `cache=True`, so later processes load it).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

# Option vector layout (floats, so one array crosses the call boundary instead of ten scalars).
(
    TOL_P,
    TOL_R,
    MAX_IT,
    LAM0,
    LAM_MIN,
    LAM_MAX,
    LAM_UP,
    LAM_DOWN,
    WINDOW,
    RATIO,
    RESETS,
    MAX_STEP,
    PROJ,
) = range(13)


def option_vector(opt, projections: int = 3) -> np.ndarray:
    """`DLSOptions` as the kernel's float vector."""
    return np.array(
        [
            opt.tol_position, opt.tol_orientation, opt.max_iterations, opt.damping,
            opt.damping_min, opt.damping_max, opt.damping_up, opt.damping_down,
            opt.stall_window, opt.stall_ratio, opt.stall_resets, opt.max_step, projections,
        ],
        dtype=np.float64,
    )  # fmt: skip


@njit(cache=True)
def fk_jac(origins, prismatic, tip, q, pose, jac, rows):
    """Tip pose into `pose` (12: p, R row-major) and the Jacobian's `rows` rows into jac (6, n)."""
    n = q.shape[0]
    fk_jac_ws(origins, prismatic, tip, q, pose, jac, rows, np.empty((2 * n + 7, 3)))


@njit(cache=True, fastmath=False)
def fk_jac_ws(origins, prismatic, tip, q, pose, jac, rows, ws):
    """`fk_jac` in the caller's workspace ws (2n + 7, 3): an attempt allocates once, not per
    iteration (numba's small allocations cost about what an iteration's arithmetic does)."""
    n = q.shape[0]
    r = ws[0:3]
    nr = ws[3:6]
    p = ws[6]
    jp = ws[7 : 7 + n]
    ja = ws[7 + n : 7 + 2 * n]
    for a in range(3):
        for b in range(3):
            r[a, b] = 1.0 if a == b else 0.0
        p[a] = 0.0
    for i in range(n):
        o = origins[i]
        for a in range(3):
            p[a] = p[a] + r[a, 0] * o[0, 3] + r[a, 1] * o[1, 3] + r[a, 2] * o[2, 3]
        for a in range(3):
            for b in range(3):
                nr[a, b] = r[a, 0] * o[0, b] + r[a, 1] * o[1, b] + r[a, 2] * o[2, b]
        r[:, :] = nr
        if prismatic[i]:
            for a in range(3):
                p[a] += r[a, 2] * q[i]
        else:
            c, s = math.cos(q[i]), math.sin(q[i])
            for a in range(3):
                x, y = r[a, 0], r[a, 1]
                r[a, 0] = x * c + y * s
                r[a, 1] = y * c - x * s
        for a in range(3):
            jp[i, a] = p[a]
            ja[i, a] = r[a, 2]
    for a in range(3):
        p[a] = p[a] + r[a, 0] * tip[0, 3] + r[a, 1] * tip[1, 3] + r[a, 2] * tip[2, 3]
    for a in range(3):
        for b in range(3):
            nr[a, b] = r[a, 0] * tip[0, b] + r[a, 1] * tip[1, b] + r[a, 2] * tip[2, b]
    for a in range(3):
        pose[a] = p[a]
        for b in range(3):
            pose[3 + 3 * a + b] = nr[a, b]
    if rows == 0:
        return
    for i in range(n):
        ax, ay, az = ja[i, 0], ja[i, 1], ja[i, 2]
        if prismatic[i]:
            jac[0, i], jac[1, i], jac[2, i] = ax, ay, az
            if rows >= 5:
                jac[3, i], jac[4, i], jac[5, i] = 0.0, 0.0, 0.0
            continue
        dx, dy, dz = p[0] - jp[i, 0], p[1] - jp[i, 1], p[2] - jp[i, 2]
        jac[0, i] = ay * dz - az * dy
        jac[1, i] = az * dx - ax * dz
        jac[2, i] = ax * dy - ay * dx
        if rows >= 5:
            jac[3, i], jac[4, i], jac[5, i] = ax, ay, az


@njit(cache=True)
def aim_rows(target, jac, n):
    """The aim's two angular rows (rows = 5) in place of the angular Jacobian rows 3–5: each
    joint's angular velocity ω along the target's x and y axes. Rotation about the target's z
    axis leaves the tool's z axis where it is, so it is no error and no row."""
    for i in range(n):
        wx, wy, wz = jac[3, i], jac[4, i], jac[5, i]
        jac[3, i] = target[3] * wx + target[6] * wy + target[9] * wz
        jac[4, i] = target[4] * wx + target[7] * wy + target[10] * wz


@njit(cache=True)
def pose_err(target, pose, rows, e):
    """e (rows) = (p* − p, log(R* Rᵀ)); returns (|Δp|, |Δθ|)."""
    return pose_err_ws(target, pose, rows, e, np.empty((3, 3)))


@njit(cache=True)
def pose_err_ws(target, pose, rows, e, m):
    """`pose_err` with the 3×3 workspace m."""
    e[0] = target[0] - pose[0]
    e[1] = target[1] - pose[1]
    e[2] = target[2] - pose[2]
    ep = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    if rows == 3:
        return ep, 0.0
    if rows == 5:
        # the aim: w = z × z* turns the tool's z axis onto the target's (|w| = sin θ), scaled to
        # θ like the full pose's log map, along the target's x and y axes (see `aim_rows`)
        zx, zy, zz = pose[5], pose[8], pose[11]
        tx, ty, tz = target[5], target[8], target[11]
        wx, wy, wz = zy * tz - zz * ty, zz * tx - zx * tz, zx * ty - zy * tx
        sin_t = math.sqrt(wx * wx + wy * wy + wz * wz)
        theta = math.atan2(sin_t, zx * tx + zy * ty + zz * tz)
        k = theta / sin_t if sin_t > 1e-12 else 1.0
        e[3] = k * (target[3] * wx + target[6] * wy + target[9] * wz)
        e[4] = k * (target[4] * wx + target[7] * wy + target[10] * wz)
        return ep, theta
    for a in range(3):
        for b in range(3):  # (R* Rᵀ)[a, b] = Σ_k R*[a, k] R[b, k]
            m[a, b] = (
                target[3 + 3 * a] * pose[3 + 3 * b]
                + target[4 + 3 * a] * pose[4 + 3 * b]
                + target[5 + 3 * a] * pose[5 + 3 * b]
            )
    vx, vy, vz = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
    sin_t = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_t = min(max(0.5 * (m[0, 0] + m[1, 1] + m[2, 2] - 1.0), -1.0), 1.0)
    theta = math.atan2(sin_t, cos_t)
    if theta < 1e-6:
        k = 0.5 + theta * theta / 12.0
        e[3], e[4], e[5] = k * vx, k * vy, k * vz
    elif theta < math.pi - 1e-4:
        k = theta / (2.0 * sin_t)
        e[3], e[4], e[5] = k * vx, k * vy, k * vz
    else:
        # near π: the axis from the symmetric part (R + Rᵀ)/2 − cos θ·I = (1 − cos θ)·a aᵀ
        best, col = -1e300, 0
        for a in range(3):
            d = m[a, a] - cos_t
            if d > best:
                best, col = d, a
        ax = np.empty(3)
        for a in range(3):
            ax[a] = 0.5 * (m[a, col] + m[col, a]) - (cos_t if a == col else 0.0)
        nrm = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
        sign = -1.0 if ax[0] * vx + ax[1] * vy + ax[2] * vz < 0 else 1.0
        for a in range(3):
            e[3 + a] = sign * theta * ax[a] / nrm
    return ep, math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])


@njit(cache=True)
def dls_step(jac, e, lam, rows, n, dq):
    """dq = Jᵀ (J Jᵀ + λ I)⁻¹ e, by Cholesky of the rows × rows matrix."""
    dls_step_ws(jac, e, lam, rows, n, dq, np.empty((2 * rows + 2, rows)))


@njit(cache=True)
def dls_step_ws(jac, e, lam, rows, n, dq, ws):
    """`dls_step` in the workspace ws (2·rows + 2, rows)."""
    a = ws[0:rows]
    low = ws[rows : 2 * rows]
    y = ws[2 * rows]
    x = ws[2 * rows + 1]
    for i in range(rows):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += jac[i, k] * jac[j, k]
            a[i, j] = s
        a[i, i] += lam
    for j in range(rows):
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        d = math.sqrt(s) if s > 0 else 1e-300
        low[j, j] = d
        for i in range(j + 1, rows):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            low[i, j] = s / d
    for i in range(rows):
        s = e[i]
        for k in range(i):
            s -= low[i, k] * y[k]
        y[i] = s / low[i, i]
    for i in range(rows - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, rows):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]
    for c in range(n):
        s = 0.0
        for r in range(rows):
            s += jac[r, c] * x[r]
        dq[c] = s


@njit(cache=True)
def refine(origins, prismatic, tip, lower, upper, target, q0, opt, rows, q_out):
    """One LM attempt from q0 into q_out; returns (ok, pos_err, rot_err, iterations)."""
    n = q0.shape[0]
    tol_p, tol_r, max_it = opt[TOL_P], opt[TOL_R], int(opt[MAX_IT])
    window, ratio, max_step2 = int(opt[WINDOW]), opt[RATIO], opt[MAX_STEP] * opt[MAX_STEP]
    projections = int(opt[PROJ])
    q = np.empty(n)
    for i in range(n):
        q[i] = min(max(q0[i], lower[i]), upper[i])
    pose = np.empty(12)
    jac = np.empty((6, n))
    e = np.empty(6)
    w_fk0 = np.empty((2 * n + 7, 3))
    fk_jac_ws(origins, prismatic, tip, q, pose, jac, rows, w_fk0)
    if rows == 5:
        aim_rows(target, jac, n)
    ep, er = pose_err_ws(target, pose, rows, e, np.empty((3, 3)))
    cost = 0.0
    for r in range(rows):
        cost += e[r] * e[r]
    lam = opt[LAM0]
    iterations = 1
    history = np.empty(max_it + 1)
    history[0] = cost
    resets, since = int(opt[RESETS]), 0
    dq = np.empty(n)
    cand = np.empty(n)
    c_pose = np.empty(12)
    c_jac = np.empty((6, n))
    c_e = np.empty(6)
    jl = np.empty((6, n))
    e_rest = np.empty(6)
    fixed = np.zeros(n, dtype=np.bool_)
    shift = np.zeros(n)
    w_fk = np.empty((2 * n + 7, 3))
    w_err = np.empty((3, 3))
    w_dls = np.empty((2 * rows + 2, rows))
    ok = False
    while True:
        if ep <= tol_p and er <= tol_r:
            ok = True
            break
        if iterations >= max_it:
            break
        if lam > opt[LAM_MAX] or (
            iterations - since > window and cost > ratio * history[iterations - 1 - window]
        ):
            if resets == 0:
                break
            resets -= 1
            since = iterations - 1
            lam = opt[LAM0]
        dls_step_ws(jac, e, lam, rows, n, dq, w_dls)
        outside = False
        for i in range(n):
            v = q[i] + dq[i]
            if v < lower[i] or v > upper[i]:
                outside = True
        if outside:
            # blocked joints go to their limit, the others solve again for the error that leaves
            for i in range(n):
                fixed[i] = False
            jl[:rows, :] = jac[:rows, :]
            e_rest[:rows] = e[:rows]
            for _ in range(projections):
                any_blocked = False
                for i in range(n):
                    if fixed[i]:
                        continue
                    v = q[i] + dq[i]
                    if v < lower[i] or v > upper[i]:
                        any_blocked = True
                        fixed[i] = True
                        d = min(max(v, lower[i]), upper[i]) - q[i]
                        shift[i] = d
                        for r in range(rows):
                            e_rest[r] -= jl[r, i] * d
                            jl[r, i] = 0.0
                if not any_blocked:
                    break
                dls_step_ws(jl, e_rest, lam, rows, n, dq, w_dls)
                for i in range(n):
                    if fixed[i]:
                        dq[i] = shift[i]
        s = 0.0
        for i in range(n):
            s += dq[i] * dq[i]
        k = math.sqrt(max_step2 / s) if s > max_step2 else 1.0
        for i in range(n):
            cand[i] = min(max(q[i] + k * dq[i], lower[i]), upper[i])
        fk_jac_ws(origins, prismatic, tip, cand, c_pose, c_jac, rows, w_fk)
        if rows == 5:
            aim_rows(target, c_jac, n)
        iterations += 1
        c_ep, c_er = pose_err_ws(target, c_pose, rows, c_e, w_err)
        c_cost = 0.0
        for r in range(rows):
            c_cost += c_e[r] * c_e[r]
        if c_cost < cost:
            q[:] = cand
            jac[:rows, :] = c_jac[:rows, :]
            e[:rows] = c_e[:rows]
            ep, er, cost = c_ep, c_er, c_cost
            lam = max(lam * opt[LAM_DOWN], opt[LAM_MIN])
        else:
            lam *= opt[LAM_UP]
        history[iterations - 1] = cost
    q_out[:] = q
    return ok, ep, er, iterations


@njit(cache=True)
def refine_many(origins, prismatic, tip, lower, upper, targets, q0, opt, rows, q_out, ok, ep, er):
    """`refine` for every row of targets (N, 12) and q0 (N, n); returns the iterations summed."""
    total = 0
    for i in range(targets.shape[0]):
        o, p, r, it = refine(
            origins, prismatic, tip, lower, upper, targets[i], q0[i], opt, rows, q_out[i]
        )
        ok[i], ep[i], er[i] = o, p, r
        total += it
    return total


@njit(cache=True, parallel=True)
def refine_many_parallel(
    origins, prismatic, tip, lower, upper, targets, q0, opt, rows, q_out, ok, ep, er
):
    """`refine_many` with the rows spread over numba's threads (each attempt is independent)."""
    its = np.zeros(targets.shape[0], dtype=np.int64)
    for i in prange(targets.shape[0]):
        o, p, r, it = refine(
            origins, prismatic, tip, lower, upper, targets[i], q0[i], opt, rows, q_out[i]
        )
        ok[i], ep[i], er[i] = o, p, r
        its[i] = it
    return its.sum()


def refine_rows(
    threads, origins, prismatic, tip, lower, upper, targets, q0, opt, rows, q_out, ok, ep, er
):
    """`refine_many` on one thread, or `refine_many_parallel` on `threads` of numba's (capped at
    the CPUs it found); a few hundred rows are not worth the threads' start."""
    threads = min(int(threads), numba.config.NUMBA_NUM_THREADS)
    if threads <= 1 or targets.shape[0] < 256:
        return refine_many(
            origins, prismatic, tip, lower, upper, targets, q0, opt, rows, q_out, ok, ep, er
        )
    previous = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        return refine_many_parallel(
            origins, prismatic, tip, lower, upper, targets, q0, opt, rows, q_out, ok, ep, er
        )
    finally:
        numba.set_num_threads(previous)


@njit(cache=True)
def fk_many(origins, prismatic, tip, q, poses):
    """Tip poses (N, 12) of configurations (N, n)."""
    jac = np.empty((6, q.shape[1]))
    for i in range(q.shape[0]):
        fk_jac(origins, prismatic, tip, q[i], poses[i], jac, 0)


@njit(cache=True)
def errors_at(origins, prismatic, tip, lower, upper, target, q, rows):
    """(|e|², |Δp|, |Δθ|) of the pose error at q clamped into the limits."""
    n = q.shape[0]
    qc = np.empty(n)
    for i in range(n):
        qc[i] = min(max(q[i], lower[i]), upper[i])
    pose = np.empty(12)
    jac = np.empty((6, n))
    e = np.empty(6)
    fk_jac(origins, prismatic, tip, qc, pose, jac, 0)
    ep, er = pose_err(target, pose, rows, e)
    c = 0.0
    for r in range(rows):
        c += e[r] * e[r]
    return c, ep, er


@njit(cache=True)
def first_converged(origins, prismatic, tip, lower, upper, target, seeds, opt, rows, q_out):
    """Attempts from the rows of `seeds` in order until one converges. Returns (attempts, ok,
    pos_err, rot_err, iterations): q_out holds the converged joints, else the lowest-error ones."""
    n = seeds.shape[1]
    q = np.empty(n)
    best, b_ep, b_er = 1e300, 0.0, 0.0
    iterations = 0
    for k in range(seeds.shape[0]):
        ok, ep, er, it = refine(
            origins, prismatic, tip, lower, upper, target, seeds[k], opt, rows, q
        )
        iterations += it
        if ok:
            q_out[:] = q
            return k + 1, True, ep, er, iterations
        if ep + er < best:
            best, b_ep, b_er = ep + er, ep, er
            q_out[:] = q
    return seeds.shape[0], False, b_ep, b_er, iterations
