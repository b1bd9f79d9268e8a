"""The spatial PINN's forward passes for ONE pose, compiled with numba (`ik_kernel`'s `njit`).

For one pose numpy's per-operation overhead, not the arithmetic, was most of the network's time
(a 3×256 pass: ~38 µs in numpy, ~14 µs here, loaded box). `seed_and_solve` runs the whole common
case of a single-pose solve (network, head order, first attempts) in one call.
"""

from __future__ import annotations

import math

import numpy as np

from services.kinematics import ik_kernel
from services.kinematics.ik_kernel import (
    dls_step,
    errors_at,
    fk_jac,
    njit,
    pose_err,
    refine,
)
from services.kinematics.kernel_cache import drop_stale_cache

# numba's cache of this module goes stale when `ik_kernel` changes (`kernel_cache` says why): after
# an edit of it the cached `seed_and_solve` would still run the old `refine`.
drop_stale_cache(__file__, ik_kernel.__file__)


def pack_mlp(trunk_linears, out_weight, out_bias) -> tuple:
    """(w0, b0, ws, bs, w_out, b_out) float32 for `mlp_silu`, from (weight, bias) numpy pairs."""
    f32 = np.float32
    w0, b0 = trunk_linears[0]
    hid = w0.shape[0]
    rest = trunk_linears[1:]
    return (
        np.ascontiguousarray(w0, f32), np.ascontiguousarray(b0, f32),
        np.ascontiguousarray(np.stack([w for w, _ in rest]) if rest else np.zeros((0, hid, hid)), f32),
        np.ascontiguousarray(np.stack([b for _, b in rest]) if rest else np.zeros((0, hid)), f32),
        np.ascontiguousarray(out_weight, f32), np.ascontiguousarray(out_bias, f32),
    )  # fmt: skip


@njit(cache=True)
def pose_inputs(target, reach, position_only, wrist, wrist_offset, arm_frame, shoulder, x):
    """The global network's inputs for one pose (target: position, then rotation row-major) into
    x, as `SpatialPinn.features`: p / reach, R, the wrist point w = p − R·c over reach, then
    `model.arm_frame_inputs` of w about the shoulder."""
    for a in range(3):
        x[a] = target[a] / reach
    if position_only:
        return
    for a in range(9):
        x[3 + a] = target[3 + a]
    if not wrist:
        return
    c0, c1, c2 = wrist_offset[0], wrist_offset[1], wrist_offset[2]  # w = p − R·c
    wx = target[0] - (target[3] * c0 + target[4] * c1 + target[5] * c2)
    wy = target[1] - (target[6] * c0 + target[7] * c1 + target[8] * c2)
    wz = target[2] - (target[9] * c0 + target[10] * c1 + target[11] * c2)
    x[12], x[13], x[14] = wx / reach, wy / reach, wz / reach
    if not arm_frame:
        return
    vx, vy, vz = wx - shoulder[0], wy - shoulder[1], wz - shoulder[2]
    rho = math.sqrt(vx * vx + vy * vy + 1e-9)
    dist = math.sqrt(vx * vx + vy * vy + vz * vz)
    c, s = vx / rho, vy / rho
    elev = math.atan2(vz, rho)
    x[15], x[16], x[17], x[18] = c, s, rho / reach, dist / reach
    x[19] = (2.0 * dist / reach - 1.0) ** 2
    x[20], x[21], x[22] = elev, math.sin(elev), math.cos(elev)
    x[23], x[24] = vz / reach, math.acos(min(max(dist / reach, -1.0), 1.0))
    for b in range(3):  # Rz(−φ)·R, row-major
        r0, r1, r2 = target[3 + b], target[6 + b], target[9 + b]
        x[25 + b] = c * r0 + s * r1
        x[28 + b] = c * r1 - s * r0
        x[31 + b] = r2


@njit(cache=True, fastmath=True, inline="always")
def silu(v):
    """v · σ(v), without libm's exp (a call per activation was ~40 % of a 64×2 pass):
    e^−v = (e^(−v/64))^64, the inner one by its Taylor series to u⁹ on |u| ≤ 0.47 (relative
    error ~1e-10, ~1e-8 after the six squarings), v clamped to ±30 where σ is 0 or 1 to float32's
    precision. Within 2 ulp of torch's SiLU."""
    u = min(max(-np.float64(v), -30.0), 30.0) * (1.0 / 64.0)
    e = 1.0 + u * (1.0 + u * (1 / 2 + u * (1 / 6 + u * (1 / 24 + u * (1 / 120 + u * (
        1 / 720 + u * (1 / 5040 + u * (1 / 40320 + u * (1 / 362880)))))))))  # fmt: skip
    e *= e
    e *= e
    e *= e
    e *= e
    e *= e
    e *= e
    return v / (1.0 + e)


@njit(cache=True, fastmath=True)
def mlp_trunk(x, w0, b0, ws, bs):
    """h, the SiLU MLP trunk of x (w0 (h, in), ws (L−1, h, h)), float32. Each layer's sums
    first, then its activations in a loop of their own, which vectorises (inside the sums'
    loop they did not): 64×2 trunk ~18 % faster."""
    hdim = w0.shape[0]
    h = np.empty(hdim, dtype=np.float32)
    g = np.empty(hdim, dtype=np.float32)
    for i in range(hdim):
        s = b0[i]
        for k in range(x.shape[0]):
            s += w0[i, k] * x[k]
        h[i] = s
    for i in range(hdim):
        h[i] = silu(h[i])
    for layer in range(ws.shape[0]):
        w = ws[layer]
        for i in range(hdim):
            s = bs[layer, i]
            for k in range(hdim):
                s += w[i, k] * h[k]
            g[i] = s
        for i in range(hdim):
            g[i] = silu(g[i])
        h, g = g, h
    return h


@njit(cache=True, fastmath=True, inline="always")
def output_row(h, w_out, b_out, i):
    """Output i of the network's last layer, from the trunk's h."""
    s = b_out[i]
    for k in range(h.shape[0]):
        s += w_out[i, k] * h[k]
    return s


@njit(cache=True, fastmath=True)
def mlp_silu(x, w0, b0, ws, bs, w_out, b_out, out):
    """out = W_out · h + b_out, h the SiLU MLP trunk of x: one pose's whole network pass in one
    call (float32; numpy's per-operation overhead was most of it)."""
    h = mlp_trunk(x, w0, b0, ws, bs)
    for i in range(w_out.shape[0]):
        out[i] = output_row(h, w_out, b_out, i)


@njit(cache=True)
def squash_head(h, w_out, b_out, k, mid, half, lower, upper, q_out):
    """Head k's joints (its n outputs) into the limits, as `squash_heads`, into q_out (n,)."""
    n = mid.shape[0]
    for i in range(n):
        v = mid[i] + half[i] * math.tanh(output_row(h, w_out, b_out, k * n + i))
        q_out[i] = min(max(v, lower[i]), upper[i])


@njit(cache=True)
def squash_heads(out, heads, mid, half, lower, upper, q_out):
    """Head outputs (heads·n raw values first in `out`) into the limits: mid + half · tanh(·),
    clipped (tanh of a huge argument is exactly ±1), as float64 (heads, n)."""
    n = mid.shape[0]
    for k in range(heads):
        for i in range(n):
            v = mid[i] + half[i] * math.tanh(out[k * n + i])
            q_out[k, i] = min(max(v, lower[i]), upper[i])


@njit(cache=True)
def seed_and_solve(origins, prismatic, tip, lower, upper, target, reach, position_only,
                   w0, b0, ws, bs, w_out, b_out, wrist, wrist_offset, arm_frame, shoulder, heads, mid, half,
                   q_cur, has_current, opt, rows, first_n, ordered, q_out):  # fmt: skip
    """The single-pose solve's common case in one call: the global network's heads for the
    target, ordered by score (lowest predicted loss first) with the current joints before them
    when their error is already below the best head's prediction, else after them, into
    `ordered` (heads (+1), n); then attempts from the first `first_n` (+1 when the current joints
    lead), first converged wins. Returns (attempts, ok, pos_err, rot_err, iterations, seeds
    ordered, current first); rot_err is the full orientation error also where only the position
    is solved for (rows 3).

    A head's joints are computed when it is tried (the scores first, one output each): a pose
    the best head solves, nine in ten, pays for one head's outputs and tanh, not for all of
    them, so that more heads (fewer poses left to the library) cost the common case little.
    Rows not tried are filled in before a miss returns, for the caller's next attempts."""
    n = mid.shape[0]
    x = np.empty(w0.shape[1], dtype=np.float32)
    pose_inputs(target, reach, position_only, wrist, wrist_offset, arm_frame, shoulder, x)
    h = mlp_trunk(x, w0, b0, ws, bs)
    score = np.empty(heads)
    order = np.empty(heads, dtype=np.int64)
    for k in range(heads):  # scored and ranked by insertion: a few heads, no sort's allocations
        s = output_row(h, w_out, b_out, heads * n + k)
        score[k] = s
        j = k
        while j > 0 and score[order[j - 1]] > s:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
    lead = False
    if has_current:
        cost, _, _ = errors_at(origins, prismatic, tip, lower, upper, target, q_cur, rows)
        lead = math.log(cost + 1e-12) < score[order[0]]
    m = heads + (1 if has_current else 0)
    first_head = 1 if lead else 0  # the row of the best head
    current_row = 0 if lead else heads
    if has_current:
        for i in range(n):
            ordered[current_row, i] = min(max(q_cur[i], lower[i]), upper[i])
    k_first = min(first_n + (1 if lead else 0), m)
    q = np.empty(n)
    best, b_ep, b_er = 1e300, 0.0, 0.0
    iterations = 0
    attempts = 0
    ok = False
    for r in range(m):
        if ok:  # the rows after a hit are not needed: left as they are
            break
        if not (has_current and r == current_row):
            squash_head(h, w_out, b_out, order[r - first_head], mid, half, lower, upper, ordered[r])
        if r >= k_first:  # filled only, for the caller's next attempts
            continue
        o, ep, er, it = refine(
            origins, prismatic, tip, lower, upper, target, ordered[r], opt, rows, q
        )
        iterations += it
        attempts += 1
        if o:
            q_out[:] = q
            ok, b_ep, b_er = True, ep, er
        elif ep + er < best:
            best, b_ep, b_er = ep + er, ep, er
            q_out[:] = q
    if rows == 3:  # solved for the position: the orientation's residual is still reported
        _, _, b_er = errors_at(origins, prismatic, tip, lower, upper, target, q_out, 6)
    return attempts, ok, b_ep, b_er, iterations, m, lead


@njit(cache=True)
def local_seed(origins, prismatic, tip, lower, upper, mid, half, target, q0, damping, e_scale,
               step_scale, corr_scale, w0, b0, ws, bs, w_out, b_out, q_out):  # fmt: skip
    """The local-mode network (`local.LocalPinn`) for one pose: the damped step
    from q0, the MLP's correction on [scaled q0, sin, cos, scaled pose error, step], clipped."""
    n = q0.shape[0]
    q = np.empty(n)
    for i in range(n):
        q[i] = min(max(q0[i], lower[i]), upper[i])
    pose = np.empty(12)
    jac = np.empty((6, n))
    e = np.empty(6)
    fk_jac(origins, prismatic, tip, q, pose, jac, 6)
    pose_err(target, pose, 6, e)
    dq = np.empty(n)
    dls_step(jac, e, damping, 6, n, dq)
    x = np.empty(4 * n + 6, dtype=np.float32)
    for i in range(n):
        x[i] = (q[i] - mid[i]) / half[i]
        x[n + i] = math.sin(q[i])
        x[2 * n + i] = math.cos(q[i])
        x[3 * n + 6 + i] = dq[i] * step_scale
    for r in range(6):
        x[3 * n + r] = e[r] * e_scale[r]
    out = np.empty(n, dtype=np.float32)
    mlp_silu(x, w0, b0, ws, bs, w_out, b_out, out)
    for i in range(n):
        q_out[i] = min(max(q[i] + dq[i] + corr_scale * out[i], lower[i]), upper[i])


# ---------------------------------------------------------------- one call, few arguments
#
# numba's dispatcher types and unboxes every argument of every call, ~0.1 µs each here: the 28
# of `seed_and_solve` cost ~2.7 µs of a served solve of ~12 (the whole refinement of a good seed
# is ~4 µs). `pack_seed_and_solve` gathers the 23 that do not change between poses into three
# buffers once per solver; `seed_and_solve_packed` takes views of them (no copies) and also
# flattens and checks the 4×4 target, which cost ~1 µs more in numpy.

META_FIELDS = ("n", "hidden", "inputs", "layers", "outputs", "heads", "rows", "first_n",
               "position_only", "wrist", "arm_frame", "options")  # fmt: skip
"""The int64 buffer's head: sizes and flags, then `prismatic` (n)."""


def pack_seed_and_solve(chain_args: tuple, net_args: tuple, solve_args: tuple) -> tuple:
    """(f64, f32, i64) buffers for `seed_and_solve_packed` from `seed_and_solve`'s constant
    arguments, in its order: (origins, prismatic, tip, lower, upper), (reach, position_only,
    w0, b0, ws, bs, w_out, b_out, wrist, wrist_offset, arm_frame, shoulder, heads, mid, half),
    (opt, rows, first_n)."""
    origins, prismatic, tip, lower, upper = chain_args
    (reach, position_only, w0, b0, ws, bs, w_out, b_out,
     wrist, wrist_offset, arm_frame, shoulder, heads, mid, half) = net_args  # fmt: skip
    opt, rows, first_n = solve_args
    n, (hidden, inputs), layers, outputs = len(mid), w0.shape, ws.shape[0], w_out.shape[0]
    f64 = np.concatenate(
        [np.ravel(a).astype(np.float64) for a in
         (origins, tip, lower, upper, wrist_offset, shoulder, mid, half, opt, [reach])]
    )  # fmt: skip
    f32 = np.concatenate([np.ravel(a).astype(np.float32) for a in (w0, b0, ws, bs, w_out, b_out)])
    meta = [n, hidden, inputs, layers, outputs, heads, rows, first_n,
            position_only, wrist, arm_frame, len(opt)]  # fmt: skip
    i64 = np.array([*meta, *np.asarray(prismatic, dtype=np.int64)], dtype=np.int64)
    return f64, f32, i64


@njit(cache=True)
def seed_and_solve_packed(f64, f32, i64, target, q_cur, has_current, ordered, q_out, flat):
    """`seed_and_solve` with its constants from `pack_seed_and_solve`'s buffers, for a 4×4
    `target`: its flat form (position, rotation rows) goes into `flat` (12,). Returns
    `seed_and_solve`'s tuple, or attempts −1 (nothing tried) when the target is not finite."""
    for r in range(3):
        flat[r] = target[r, 3]
        for c in range(3):
            flat[3 + 3 * r + c] = target[r, c]
    for v in flat:
        if not math.isfinite(v):
            return -1, False, 0.0, 0.0, 0, 0, False
    n, hidden, inputs, layers, outputs = i64[0], i64[1], i64[2], i64[3], i64[4]
    heads, rows, first_n, n_opt = i64[5], i64[6], i64[7], i64[11]
    p = 0
    origins = f64[p : p + 16 * n].reshape((n, 4, 4))
    p += 16 * n
    tip = f64[p : p + 16].reshape((4, 4))
    p += 16
    lower, upper = f64[p : p + n], f64[p + n : p + 2 * n]
    p += 2 * n
    wrist_offset, shoulder = f64[p : p + 3], f64[p + 3 : p + 6]
    p += 6
    mid, half = f64[p : p + n], f64[p + n : p + 2 * n]
    p += 2 * n
    opt = f64[p : p + n_opt]
    reach = f64[p + n_opt]
    p = 0
    w0 = f32[p : p + hidden * inputs].reshape((hidden, inputs))
    p += hidden * inputs
    b0 = f32[p : p + hidden]
    p += hidden
    ws = f32[p : p + layers * hidden * hidden].reshape((layers, hidden, hidden))
    p += layers * hidden * hidden
    bs = f32[p : p + layers * hidden].reshape((layers, hidden))
    p += layers * hidden
    w_out = f32[p : p + outputs * hidden].reshape((outputs, hidden))
    p += outputs * hidden
    b_out = f32[p : p + outputs]
    prismatic = i64[len(META_FIELDS) : len(META_FIELDS) + n] != 0
    return seed_and_solve(
        origins, prismatic, tip, lower, upper, flat, reach, i64[8] != 0,
        w0, b0, ws, bs, w_out, b_out, i64[9] != 0, wrist_offset, i64[10] != 0, shoulder, heads,
        mid, half, q_cur, has_current, opt, rows, first_n, ordered, q_out,
    )  # fmt: skip
