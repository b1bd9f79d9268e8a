"""ONE planar target's solve, compiled with numba (`HybridSolver.solve_point`): network seed, DLS
refinement, closed-form fallback and the elbow nearest the current pose, in one call.

Why compiled when the same steps interpreted took ~27 µs: the loop asks for one target a frame,
and after a frame's sleep on this kind of VM the interpreted steps cost ~280 µs (their bytecode,
the numpy mat-vecs and their dispatch out of the caches), where this call costs ~5 µs warm and a
few tens cold. The arithmetic is the batch path's (`HybridSolver._refine`, the same damping law)
in float64; the network's mat-vecs sum in a loop rather than in BLAS, so a seed may differ from
numpy's in the last bits, which the refinement's tolerance absorbs (answers agreed with the
interpreted path to 1e-9 m over 48,000 targets of 16 networks when it was replaced).
"""

from __future__ import annotations

import math

import numpy as np

from services.kinematics.ik_kernel import njit

TAU = 2.0 * math.pi

# `solve_one`'s scalar parameters, in one float64 vector
(L1, L2, R_MIN, R_MAX, W0, LAM_MAX2, REJECT2, TOL, STEPS, DAMPING2, ACCEPT, POLAR, SILU) = range(13)
N_PARAMS = 13


@njit(cache=True, inline="always")
def _wrap(a):
    return (a + math.pi) % TAU - math.pi


@njit(cache=True, inline="always")
def _act(v, silu):
    if silu:
        return v / (1.0 + math.exp(-v))
    return math.tanh(v)


@njit(cache=True)
def network_one(w0, b0, ws, bs, w_out, b_out, f0, f1, n_features, elbow, silu, out):
    """The network's four outputs for one target's features (f0[, f1]) and elbow (±1) into out:
    the first layer's elbow column folded into its bias as `NumpyMLP.forward_one` does."""
    hdim = w0.shape[0]
    last = w0.shape[1] - 1
    h = np.empty(hdim)
    g = np.empty(hdim)
    for i in range(hdim):
        s = (b0[i] + w0[i, last]) if elbow > 0 else (b0[i] - w0[i, last])
        s = s + w0[i, 0] * f0
        if n_features > 1:
            s = s + w0[i, 1] * f1
        h[i] = _act(s, silu)
    for layer in range(ws.shape[0]):
        w = ws[layer]
        for i in range(hdim):
            s = 0.0
            for k in range(hdim):
                s += w[i, k] * h[k]
            g[i] = _act(s + bs[layer, i], silu)
        h, g = g, h
    for i in range(w_out.shape[0]):
        s = 0.0
        for k in range(hdim):
            s += w_out[i, k] * h[k]
        out[i] = s + b_out[i]


@njit(cache=True)
def closed_form_one(x, y, elbow, l1, l2):
    c = max(-1.0, min(1.0, (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)))
    q2 = elbow * math.acos(c)
    q1 = _wrap(math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2)))
    err = math.hypot(
        x - (l1 * math.cos(q1) + l2 * math.cos(q1 + q2)),
        y - (l1 * math.sin(q1) + l2 * math.sin(q1 + q2)),
    )
    return q1, _wrap(q2), err


@njit(cache=True)
def solve_one(p, w0, b0, ws, bs, w_out, b_out, x, y, has_current, c1, c2, elbow):
    """(q1, q2, position error, the network's raw error, fallback, reachable) for the world
    target (x, y); `elbow` the branch the network is asked for; with `has_current` the answer
    is the elbow nearer (c1, c2). `p`: the parameters above."""
    l1, l2, rmin, rmax = p[L1], p[L2], p[R_MIN], p[R_MAX]
    r = math.hypot(x, y)
    reachable = (rmin - 1e-12) <= r <= (rmax + 1e-12)
    gx, gy = x, y
    if not reachable or r > rmax or r < rmin:
        rc = min(max(r, rmin), rmax)
        if r > 1e-15:
            gx, gy = x / r * rc, y / r * rc
        else:
            gx, gy = rc, 0.0
        r = rc
    phi = math.atan2(gy, gx)
    polar = p[POLAR] > 0.5
    h = np.empty(4)
    if polar:
        network_one(
            w0, b0, ws, bs, w_out, b_out, (2.0 * r - rmin - rmax) / (rmax - rmin), 0.0, 1,
            elbow, p[SILU] > 0.5, h,
        )  # fmt: skip
    else:
        network_one(w0, b0, ws, bs, w_out, b_out, gx / rmax, gy / rmax, 2, elbow, p[SILU] > 0.5, h)
    q1 = math.atan2(h[1], h[0]) + (phi if polar else 0.0)
    q2 = math.atan2(h[3], h[2])
    ex = gx - (l1 * math.cos(q1) + l2 * math.cos(q1 + q2))
    ey = gy - (l1 * math.sin(q1) + l2 * math.sin(q1 + q2))
    err = math.hypot(ex, ey)
    raw_err = err
    extra = 0.0
    w_sing, lam_max2, reject2, tol = p[W0], p[LAM_MAX2], p[REJECT2], p[TOL]
    for _ in range(int(p[STEPS])):
        if err <= tol:
            break
        s1, co1 = math.sin(q1), math.cos(q1)
        s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
        j12, j22 = -l2 * s12, l2 * c12
        j11, j21 = -l1 * s1 + j12, l1 * co1 + j22
        w = abs(j11 * j22 - j12 * j21)
        lam2 = p[DAMPING2] + extra + (lam_max2 * (1.0 - w / w_sing) ** 2 if w < w_sing else 0.0)
        a11 = j11 * j11 + j12 * j12 + lam2
        a12 = j11 * j21 + j12 * j22
        a22 = j21 * j21 + j22 * j22 + lam2
        det = a11 * a22 - a12 * a12
        y0 = (a22 * ex - a12 * ey) / det
        y1 = (a11 * ey - a12 * ex) / det
        n1, n2 = q1 + j11 * y0 + j21 * y1, q2 + j12 * y0 + j22 * y1
        nx = gx - (l1 * math.cos(n1) + l2 * math.cos(n1 + n2))
        ny = gy - (l1 * math.sin(n1) + l2 * math.sin(n1 + n2))
        n_err = math.hypot(nx, ny)
        if n_err < err:
            q1, q2, ex, ey, err = n1, n2, nx, ny, n_err
        else:
            extra = max(10.0 * extra, reject2)
    q1, q2 = _wrap(q1), _wrap(q2)
    fallback = not (err <= p[ACCEPT])
    if fallback:
        q1, q2, err = closed_form_one(gx, gy, 1.0 if q2 >= 0 else -1.0, l1, l2)
    if has_current:
        shift = 2.0 * math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        m1, m2 = _wrap(q1 + shift), _wrap(-q2)
        if _wrap(m1 - c1) ** 2 + _wrap(m2 - c2) ** 2 < _wrap(q1 - c1) ** 2 + _wrap(q2 - c2) ** 2:
            q1, q2 = m1, m2
            err = math.hypot(
                gx - (l1 * math.cos(q1) + l2 * math.cos(q1 + q2)),
                gy - (l1 * math.sin(q1) + l2 * math.sin(q1 + q2)),
            )
    return q1, q2, err, raw_err, fallback, reachable
