"""The collision checker's compiled checks (numba, `cache=True`, like `ik_kernel`): forward
kinematics of the capsules, then the first contact of a configuration (or of each one of a
batch, or along a path) with the table plane, the obstacles and the other links, and the sampled
contact counts of the collision matrix.

Arrays, as `collision.CollisionChecker` packs them (all float64 unless said):
  origins (n, 4, 4), prismatic (n,) bool   the chain's z-form (`kernel_layout.chain_arrays`)
  caps (m, 7)        per capsule a (3), b (3), radius, in its body's z-form frame: body 0 is the
                     base (identity), body k > 0 rides on z-form frame k − 1
  cap_body (m,) int  each capsule's body
  hull               the tuple (verts (V, 3), vstart (m + 1,) int, hull_radius (m,), exact (m,)
                     bool): capsule k's hull piece is the hull of verts[vstart[k]:vstart[k+1]]
                     (its body's z-form frame) grown by hull_radius[k]; exact: the capsule is
                     the shape itself, no piece to test
  pairs (P, 2) int   the capsule pairs of the enabled link pairs
  table_caps (T,) int  the capsules checked against the table plane z = table_z
  obs (K, OBS_WIDTH) per obstacle its row (`collision_scene`: kind, pose, dims, bound)
Contacts are coded (kind, i, j): NONE = free; SELF (capsules i, j); TABLE (capsule i);
OBSTACLE (capsule i, obstacle j). Touching within `margin` counts as contact.

Each capsule is a bound, its distances exact (`collision_distance`); where it touches, the hull
piece it bounds decides, by GJK (`collision_gjk`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from services.kinematics import collision_distance, collision_gjk, collision_scene
from services.kinematics.collision_distance import (
    capsule_gap,
    capsule_hits_obstacle,
    near_obstacle,
    segment_segment_gap,
)
from services.kinematics.collision_gjk import pieces_touch
from services.kinematics.collision_scene import OBS_WIDTH, SPHERE
from services.kinematics.kernel_cache import drop_stale_cache

# The checks compile in the distances, GJK and the obstacle kinds: cached against those files too.
drop_stale_cache(
    __file__, collision_distance.__file__, collision_gjk.__file__, collision_scene.__file__
)

NONE, SELF, TABLE, OBSTACLE = -1, 0, 1, 2


@njit(cache=True)
def place(q, origins, prismatic, caps, cap_body, world, frames):
    """Every capsule's end points in the base frame into world (m, 6); frames (dof + 1, 3, 4)
    is the bodies' poses, filled on the way (the caller's, so that nothing is allocated)."""
    n = q.shape[0]
    frames[0, :, :] = 0.0
    for a in range(3):
        frames[0, a, a] = 1.0
    for i in range(n):
        o = origins[i]
        f, g = frames[i], frames[i + 1]
        for a in range(3):
            for b in range(4):
                g[a, b] = f[a, 0] * o[0, b] + f[a, 1] * o[1, b] + f[a, 2] * o[2, b]
            g[a, 3] += f[a, 3]
        if prismatic[i]:
            for a in range(3):
                g[a, 3] += g[a, 2] * q[i]
        else:
            c, s = math.cos(q[i]), math.sin(q[i])
            for a in range(3):
                x, y = g[a, 0], g[a, 1]
                g[a, 0] = x * c + y * s
                g[a, 1] = y * c - x * s
    for k in range(caps.shape[0]):
        f = frames[cap_body[k]]
        for e in range(2):
            for a in range(3):
                world[k, 3 * e + a] = (
                    f[a, 0] * caps[k, 3 * e]
                    + f[a, 1] * caps[k, 3 * e + 1]
                    + f[a, 2] * caps[k, 3 * e + 2]
                    + f[a, 3]
                )


@njit(cache=True)
def _lowest(verts, vstart, frames, cap_body, k):
    """The lowest z (base frame) of hull piece k's vertices."""
    f = frames[cap_body[k]]
    low = math.inf
    for v in range(vstart[k], vstart[k + 1]):
        z = f[2, 0] * verts[v, 0] + f[2, 1] * verts[v, 1] + f[2, 2] * verts[v, 2] + f[2, 3]
        low = min(low, z)
    return low


@njit(cache=True)
def contact_in(world, frames, ws, S, caps, cap_body, hull, pairs, table_caps, table_z, obs, margin):
    """The first contact (kind, i, j) of capsules placed at `world` (m, 6) on the bodies'
    `frames`, or (NONE, -1, -1): the table first, then obstacles, then the link pairs (cheapest
    and likeliest first). Each capsule is a bound: where it touches, its hull piece decides
    (`pieces_touch`), unless the capsule is the shape itself (`exact`). hull: the tuple
    (verts, vstart, hull_radius, exact); ws, S: scratch (4, 8) and (9, 3)."""
    verts, vstart, hrad, exact = hull
    p, d, ts, box = ws[0], ws[1], ws[2], ws[3]
    for t in range(table_caps.shape[0]):
        k = table_caps[t]
        if min(world[k, 2], world[k, 5]) - caps[k, 6] < table_z + margin and (
            exact[k] or _lowest(verts, vstart, frames, cap_body, k) - hrad[k] < table_z + margin
        ):
            return TABLE, k, -1
    for j in range(obs.shape[0]):
        for k in range(caps.shape[0]):
            d2, near = near_obstacle(world, k, caps[k, 6], obs, j, margin)
            if near and capsule_hits_obstacle(
                world, k, caps[k, 6], obs, j, margin, d2, p, d, ts, box
            ):
                if exact[k]:
                    return OBSTACLE, k, j
                core = obs[j, 13] if int(obs[j, 0]) == SPHERE else 0.0
                gx, gy, gz = segment_segment_gap(
                    world[k, 0], world[k, 1], world[k, 2], world[k, 3], world[k, 4], world[k, 5],
                    obs[j, 1], obs[j, 2], obs[j, 3], obs[j, 1], obs[j, 2], obs[j, 3],
                )  # fmt: skip
                reach = hrad[k] + core + margin
                if pieces_touch(
                    verts, vstart, frames, cap_body, k, k, obs, j, reach, gx, gy, gz, S
                ):
                    return OBSTACLE, k, j
    for p in range(pairs.shape[0]):
        i, k = pairs[p, 0], pairs[p, 1]
        reach = caps[i, 6] + caps[k, 6]
        gx, gy, gz = capsule_gap(world, i, k)
        if gx * gx + gy * gy + gz * gz < reach * reach and (
            (exact[i] and exact[k])
            or pieces_touch(
                verts, vstart, frames, cap_body, i, k, obs, -1, hrad[i] + hrad[k], gx, gy, gz, S
            )
        ):
            return SELF, i, k
    return NONE, -1, -1


@njit(cache=True)
def first_contact(
    q, origins, prismatic, caps, cap_body, hull, pairs, table_caps, table_z, obs, margin
):
    """`contact_in` at the configuration q (dof,)."""
    world = np.empty((caps.shape[0], 6))
    frames = np.empty((origins.shape[0] + 1, 3, 4))
    place(q, origins, prismatic, caps, cap_body, world, frames)
    return contact_in(
        world, frames, np.empty((4, 8)), np.empty((9, 3)), caps, cap_body, hull, pairs,
        table_caps, table_z, obs, margin,
    )  # fmt: skip


@njit(cache=True)
def free_batch(
    Q, origins, prismatic, caps, cap_body, hull, pairs, table_caps, table_z, obs, margin
):
    """Per row of Q (N, dof): True where the configuration is free (one thread)."""
    out = np.empty(Q.shape[0], dtype=np.bool_)
    world = np.empty((caps.shape[0], 6))
    frames = np.empty((origins.shape[0] + 1, 3, 4))
    ws = np.empty((4, 8))
    S = np.empty((9, 3))
    for n in range(Q.shape[0]):
        place(Q[n], origins, prismatic, caps, cap_body, world, frames)
        kind = contact_in(
            world, frames, ws, S, caps, cap_body, hull, pairs, table_caps, table_z, obs, margin
        )[0]
        out[n] = kind == NONE
    return out


@njit(cache=True)
def first_contact_on_path(
    q0, q1, steps, origins, prismatic, caps, cap_body, hull, pairs, table_caps, table_z, obs, margin
):
    """The first of q0 + (q1 − q0)·s/steps, s = 0 … steps, in contact: (s, kind, i, j), or
    (-1, NONE, -1, -1) where all are free."""
    world = np.empty((caps.shape[0], 6))
    frames = np.empty((origins.shape[0] + 1, 3, 4))
    ws = np.empty((4, 8))
    S = np.empty((9, 3))
    q = np.empty(q0.shape[0])
    for s in range(steps + 1):
        u = s / steps if steps > 0 else 0.0
        for i in range(q0.shape[0]):
            q[i] = q0[i] + (q1[i] - q0[i]) * u
        place(q, origins, prismatic, caps, cap_body, world, frames)
        kind, i, j = contact_in(
            world, frames, ws, S, caps, cap_body, hull, pairs, table_caps, table_z, obs, margin
        )
        if kind != NONE:
            return s, kind, i, j
    return -1, NONE, -1, -1


@njit(cache=True)
def body_contacts(Q, origins, prismatic, caps, cap_body, hull, bodies, table_z, grow):
    """For the collision matrix: over the rows of Q, how often each pair of bodies touches
    (counts (B, B), upper triangle), how often they come within `grow` of touching (near, the
    same), both judged on the hull pieces (adjacent bodies on the capsules alone: they are
    disabled whatever they do), and how often each body touches the table (B,)."""
    verts, vstart, hrad, exact = hull
    m = caps.shape[0]
    counts = np.zeros((bodies, bodies), dtype=np.int64)
    nears = np.zeros((bodies, bodies), dtype=np.int64)
    table = np.zeros(bodies, dtype=np.int64)
    world = np.empty((m, 6))
    frames = np.empty((origins.shape[0] + 1, 3, 4))
    hit = np.zeros((bodies, bodies), dtype=np.bool_)
    near = np.zeros((bodies, bodies), dtype=np.bool_)
    on_table = np.zeros(bodies, dtype=np.bool_)
    S = np.empty((9, 3))
    obs = np.empty((0, OBS_WIDTH))
    for n in range(Q.shape[0]):
        place(Q[n], origins, prismatic, caps, cap_body, world, frames)
        hit[:, :] = False
        near[:, :] = False
        on_table[:] = False
        for i in range(m):
            bi = cap_body[i]
            if min(world[i, 2], world[i, 5]) - caps[i, 6] < table_z and (
                exact[i] or _lowest(verts, vstart, frames, cap_body, i) - hrad[i] < table_z
            ):
                on_table[bi] = True
            for k in range(i + 1, m):
                bk = cap_body[k]
                lo, hi = min(bi, bk), max(bi, bk)
                if bk == bi or hit[lo, hi]:
                    continue
                reach = caps[i, 6] + caps[k, 6] + grow
                gx, gy, gz = capsule_gap(world, i, k)
                gap2 = gx * gx + gy * gy + gz * gz
                if gap2 >= reach * reach:
                    continue
                if hi == lo + 1 or (exact[i] and exact[k]):
                    near[lo, hi] = True
                    hit[lo, hi] = gap2 < (reach - grow) ** 2
                    continue
                core = hrad[i] + hrad[k]
                if near[lo, hi] or pieces_touch(
                    verts, vstart, frames, cap_body, i, k, obs, -1, core + grow, gx, gy, gz, S
                ):  # fmt: skip
                    near[lo, hi] = True
                    hit[lo, hi] = pieces_touch(
                        verts, vstart, frames, cap_body, i, k, obs, -1, core, gx, gy, gz, S
                    )  # fmt: skip
        for a in range(bodies):
            if on_table[a]:
                table[a] += 1
            for b in range(a + 1, bodies):
                if hit[a, b]:
                    counts[a, b] += 1
                if near[a, b]:
                    nears[a, b] += 1
    return counts, nears, table
