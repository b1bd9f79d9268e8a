"""The collision checker's compiled kernels (numba, `cache=True`, like `ik_kernel`): forward
kinematics of the capsules and their distances to each other, the table plane and obstacles,
then, where a capsule touches, the exact test of the hull piece it bounds (GJK).

Arrays, as `collision.CollisionChecker` packs them (all float64 unless said):
  origins (n, 4, 4), prismatic (n,) bool   the chain's z-form (`ik_kernel.chain_arrays`)
  caps (m, 7)        per capsule a (3), b (3), radius, in its body's z-form frame: body 0 is the
                     base (identity), body k > 0 rides on z-form frame k − 1
  cap_body (m,) int  each capsule's body
  hull               the tuple (verts (V, 3), vstart (m + 1,) int, hull_radius (m,), exact (m,)
                     bool): capsule k's hull piece is the hull of verts[vstart[k]:vstart[k+1]]
                     (its body's z-form frame) grown by hull_radius[k]; exact: the capsule is
                     the shape itself, no piece to test
  pairs (P, 2) int   the capsule pairs of the enabled link pairs
  table_caps (T,) int  the capsules checked against the table plane z = table_z
  obs (K, OBS_WIDTH) per obstacle: kind, position (3), rotation row-major (9, obstacle → base
                     frame), dims (3: box half extents; sphere radius; cylinder radius and half
                     height), bounding-sphere radius
Contacts are coded (kind, i, j): NONE = free; SELF (capsules i, j); TABLE (capsule i);
OBSTACLE (capsule i, obstacle j). Touching within `margin` counts as contact.

Distances are exact: segment–segment (Ericson, Real-Time Collision Detection §5.1.9),
segment–box by the piecewise-quadratic squared distance between the segment's crossings of the
box's face planes, segment–cylinder by golden-section search on the point–cylinder distance
(convex along a line; 48 steps leave an error of 1e-10 of the segment's length). Hull pieces by
GJK on the Minkowski difference (support functions of point sets, boxes, cylinders, sphere
centres), which answers only "within reach?" and stops as soon as it has a proof either way; it
calls contact whenever it cannot prove the gap (degenerate or undecided), never the reverse.
"""

from __future__ import annotations

import math

import numpy as np

from services.kinematics.ik_kernel import njit

NONE, SELF, TABLE, OBSTACLE = -1, 0, 1, 2
BOX, SPHERE, CYLINDER = 0, 1, 2
OBS_WIDTH = 17
_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)
_GOLDEN_STEPS = 48
_GJK_STEPS = 48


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
def segment_segment_gap(px, py, pz, qx, qy, qz, ux, uy, uz, vx, vy, vz):
    """The vector between the nearest points of the segments p–q and u–v (from u–v's to
    p–q's). Scalars, not arrays: numba counts references to every array passed into a call,
    which costs more than this arithmetic."""
    d1x, d1y, d1z = qx - px, qy - py, qz - pz
    d2x, d2y, d2z = vx - ux, vy - uy, vz - uz
    rx, ry, rz = px - ux, py - uy, pz - uz
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-18
    if a <= eps and e <= eps:
        s, t = 0.0, 0.0
    elif a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            # Parallel segments: any s will do; t and then s are clamped below.
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-14 * a * e else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    x = rx + d1x * s - d2x * t
    y = ry + d1y * s - d2y * t
    z = rz + d1z * s - d2z * t
    return x, y, z


@njit(cache=True)
def segment_segment_d2(px, py, pz, qx, qy, qz, ux, uy, uz, vx, vy, vz):
    """Squared distance between the segments p–q and u–v (`segment_segment_gap`)."""
    x, y, z = segment_segment_gap(px, py, pz, qx, qy, qz, ux, uy, uz, vx, vy, vz)
    return x * x + y * y + z * z


@njit(cache=True)
def segment_point_d2(px, py, pz, qx, qy, qz, cx, cy, cz):
    """Squared distance from the segment p–q to the point c (scalars, as `segment_segment_d2`)."""
    dx, dy, dz = qx - px, qy - py, qz - pz
    wx, wy, wz = cx - px, cy - py, cz - pz
    dd = dx * dx + dy * dy + dz * dz
    t = 0.0 if dd <= 1e-18 else min(max((wx * dx + wy * dy + wz * dz) / dd, 0.0), 1.0)
    x, y, z = wx - t * dx, wy - t * dy, wz - t * dz
    return x * x + y * y + z * z


@njit(cache=True)
def capsule_d2(w, i, k):
    """`segment_segment_d2` of rows i and k of w (m, 6: a, b)."""
    return segment_segment_d2(
        w[i, 0], w[i, 1], w[i, 2], w[i, 3], w[i, 4], w[i, 5],
        w[k, 0], w[k, 1], w[k, 2], w[k, 3], w[k, 4], w[k, 5],
    )  # fmt: skip


@njit(cache=True)
def capsule_gap(w, i, k):
    """`segment_segment_gap` of rows i and k of w (m, 6: a, b)."""
    return segment_segment_gap(
        w[i, 0], w[i, 1], w[i, 2], w[i, 3], w[i, 4], w[i, 5],
        w[k, 0], w[k, 1], w[k, 2], w[k, 3], w[k, 4], w[k, 5],
    )  # fmt: skip


@njit(cache=True)
def segment_box_d2(p, d, half, ts):
    """Squared distance from the segment p + t·d (t in [0, 1]) to the box |x_k| ≤ half_k, in the
    box's frame (ts: scratch of 8). Between two crossings of the face planes each coordinate
    stays below, inside or above its slab, so the squared distance there is one quadratic in t:
    minimised exactly."""
    ts[0], ts[1] = 0.0, 1.0
    count = 2
    for k in range(3):
        if d[k] != 0.0:
            for sign in (-1.0, 1.0):
                t = (sign * half[k] - p[k]) / d[k]
                if 0.0 < t < 1.0:
                    ts[count] = t
                    count += 1
    for i in range(1, count):  # insertion sort: at most 8, no allocation
        v = ts[i]
        j = i - 1
        while j >= 0 and ts[j] > v:
            ts[j + 1] = ts[j]
            j -= 1
        ts[j + 1] = v
    best = math.inf
    for i in range(count - 1):
        lo, hi = ts[i], ts[i + 1]
        if hi - lo <= 0.0 and count > 2:
            continue
        mid = 0.5 * (lo + hi)
        qa, qb, qc = 0.0, 0.0, 0.0
        for k in range(3):
            x = p[k] + mid * d[k]
            if x > half[k]:
                c0 = p[k] - half[k]
            elif x < -half[k]:
                c0 = p[k] + half[k]
            else:
                continue
            qa += d[k] * d[k]
            qb += 2.0 * c0 * d[k]
            qc += c0 * c0
        t = min(max(-qb / (2.0 * qa), lo), hi) if qa > 0.0 else lo
        value = qa * t * t + qb * t + qc
        best = min(best, value)
    return max(best, 0.0)


@njit(cache=True)
def _point_cylinder(x, y, z, radius, half):
    radial = max(math.sqrt(x * x + y * y) - radius, 0.0)
    axial = max(abs(z) - half, 0.0)
    return math.sqrt(radial * radial + axial * axial)


@njit(cache=True)
def _cylinder_at(p, d, u, radius, half):
    return _point_cylinder(p[0] + u * d[0], p[1] + u * d[1], p[2] + u * d[2], radius, half)


@njit(cache=True)
def segment_cylinder_distance(p, d, radius, half, stop):
    """Distance from the segment p + t·d to the solid cylinder (axis z, |z| ≤ half, radius), in
    its frame, or a value known to be ≥ `stop` (or < it) as soon as that is decided: the search
    stops at a value below `stop` (a contact is a contact), or when the bracket is too short
    for the convex distance to dip below it (it changes by at most |d| per unit of t)."""
    length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    lo, hi = 0.0, 1.0
    x1 = hi - _GOLDEN * (hi - lo)
    x2 = lo + _GOLDEN * (hi - lo)
    f1 = _cylinder_at(p, d, x1, radius, half)
    f2 = _cylinder_at(p, d, x2, radius, half)
    best = min(_cylinder_at(p, d, 0.0, radius, half), _cylinder_at(p, d, 1.0, radius, half))
    best = min(best, min(f1, f2))
    for _ in range(_GOLDEN_STEPS):
        if best < stop or best - length * (hi - lo) >= stop:
            return best
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - _GOLDEN * (hi - lo)
            f1 = _cylinder_at(p, d, x1, radius, half)
            best = min(best, f1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + _GOLDEN * (hi - lo)
            f2 = _cylinder_at(p, d, x2, radius, half)
            best = min(best, f2)
    return best


@njit(cache=True)
def near_obstacle(world, k, r, obs, j, margin):
    """The squared distance of capsule k's segment to obstacle j's centre, and whether it is
    within the bounding sphere's reach (the common case, out of reach, is decided here)."""
    d2 = segment_point_d2(
        world[k, 0], world[k, 1], world[k, 2], world[k, 3], world[k, 4], world[k, 5],
        obs[j, 1], obs[j, 2], obs[j, 3],
    )  # fmt: skip
    bound = obs[j, 16] + r + margin
    return d2, d2 <= bound * bound


@njit(cache=True)
def capsule_hits_obstacle(world, k, r, obs, j, margin, d2, p, d, ts, box):
    """True where capsule k (row k of world, radius r) comes within `margin` of obstacle j;
    d2: its segment's squared distance to the obstacle's centre (`near_obstacle`); p, d, ts,
    box: scratch of 3, 3, 8, 3, so that nothing is allocated."""
    reach = r + margin
    cx, cy, cz = obs[j, 1], obs[j, 2], obs[j, 3]
    kind = int(obs[j, 0])
    if kind == SPHERE:
        limit = obs[j, 13] + reach
        return d2 < limit * limit
    # The segment in the obstacle's frame: Rᵀ (x − c).
    ax, ay, az = world[k, 0] - cx, world[k, 1] - cy, world[k, 2] - cz
    ex, ey, ez = world[k, 3] - world[k, 0], world[k, 4] - world[k, 1], world[k, 5] - world[k, 2]
    for m in range(3):
        p[m] = obs[j, 4 + m] * ax + obs[j, 7 + m] * ay + obs[j, 10 + m] * az
        d[m] = obs[j, 4 + m] * ex + obs[j, 7 + m] * ey + obs[j, 10 + m] * ez
    if kind == BOX:
        box[0], box[1], box[2] = obs[j, 13], obs[j, 14], obs[j, 15]
        return segment_box_d2(p, d, box, ts) < reach * reach
    # A cylinder: its bounding box first (exact and cheap; nearer than the cylinder).
    box[0], box[1], box[2] = obs[j, 13], obs[j, 13], obs[j, 14]
    if segment_box_d2(p, d, box, ts) >= reach * reach:
        return False
    return segment_cylinder_distance(p, d, obs[j, 13], obs[j, 14], reach) < reach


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


@njit(cache=True)
def plane_section(low, high, axis, cut, basis):
    """The convex hull's cross-section at the plane axis·x = cut of the points low ∪ high (on
    either side of it): the 2-D hull, in the plane's `basis` (2, 3), of where every segment
    from a low point to a high point crosses the plane (a polytope's section is the hull of its
    edges' crossings, and every edge is such a segment). Returns (k, 2)."""
    count = low.shape[0] * high.shape[0]
    pts = np.empty((count, 2))
    n = 0
    for i in range(low.shape[0]):
        ti = low[i, 0] * axis[0] + low[i, 1] * axis[1] + low[i, 2] * axis[2]
        for j in range(high.shape[0]):
            tj = high[j, 0] * axis[0] + high[j, 1] * axis[1] + high[j, 2] * axis[2]
            u = (cut - ti) / (tj - ti) if tj != ti else 0.0
            x = low[i, 0] + u * (high[j, 0] - low[i, 0])
            y = low[i, 1] + u * (high[j, 1] - low[i, 1])
            z = low[i, 2] + u * (high[j, 2] - low[i, 2])
            pts[n, 0] = x * basis[0, 0] + y * basis[0, 1] + z * basis[0, 2]
            pts[n, 1] = x * basis[1, 0] + y * basis[1, 1] + z * basis[1, 2]
            n += 1
    return hull_2d(pts[:n])


@njit(cache=True)
def hull_2d(pts):
    """Andrew's monotone chain: the convex hull's vertices of 2-D points (k, 2)."""
    n = pts.shape[0]
    if n < 3:
        return pts.copy()
    order = np.argsort(pts[:, 0] + 1e-9 * pts[:, 1])  # x, then y (ties are rare and harmless)
    hull = np.empty((2 * n, 2))
    k = 0
    for sweep in range(2):
        start = k
        for idx in range(n):
            p = pts[order[idx] if sweep == 0 else order[n - 1 - idx]]
            while k >= start + 2:
                ax, ay = hull[k - 2, 0], hull[k - 2, 1]
                bx, by = hull[k - 1, 0], hull[k - 1, 1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0.0:
                    break
                k -= 1
            hull[k, 0], hull[k, 1] = p[0], p[1]
            k += 1
        k -= 1  # the last point of a sweep is the first of the next
    return hull[:k].copy()


@njit(cache=True)
def fit_along(points, axis, basis, radii):
    """The smallest-volume capsule along `axis` containing every point (N, 3), over `radii`
    radius steps from the thinnest (the points' enclosing circle across the axis, by 32
    Bădoiu–Clarkson iterations: any centre is conservative, the radius being the farthest
    point's distance) to the sphere around them. Returns (volume, a (3), b (3), radius)."""
    n = points.shape[0]
    t = np.empty(n)
    u = np.empty((n, 2))
    for i in range(n):
        t[i] = points[i, 0] * axis[0] + points[i, 1] * axis[1] + points[i, 2] * axis[2]
        for k in range(2):
            u[i, k] = (
                points[i, 0] * basis[k, 0] + points[i, 1] * basis[k, 1] + points[i, 2] * basis[k, 2]
            )
    cx = 0.5 * (u[:, 0].min() + u[:, 0].max())
    cy = 0.5 * (u[:, 1].min() + u[:, 1].max())
    best_x, best_y, best_d2 = cx, cy, math.inf
    for it in range(1, 33):
        far, far_d2 = 0, -1.0
        for i in range(n):
            d2 = (u[i, 0] - cx) ** 2 + (u[i, 1] - cy) ** 2
            if d2 > far_d2:
                far, far_d2 = i, d2
        if far_d2 < best_d2:
            best_x, best_y, best_d2 = cx, cy, far_d2
        cx += (u[far, 0] - cx) / (it + 1)
        cy += (u[far, 1] - cy) / (it + 1)
    d = np.sqrt((u[:, 0] - best_x) ** 2 + (u[:, 1] - best_y) ** 2)
    r0 = math.sqrt(best_d2)
    r1 = math.hypot(r0, 0.5 * (t.max() - t.min())) + 1e-12
    out = np.empty(8)
    out[0] = math.inf
    for step in range(radii):
        r = r0 + (r1 - r0) * step / (radii - 1)
        lo, hi = math.inf, -math.inf  # the segment must reach from lo to hi
        for i in range(n):
            reach = math.sqrt(max(r * r - d[i] * d[i], 0.0))
            lo = min(lo, t[i] + reach)
            hi = max(hi, t[i] - reach)
        if lo > hi:  # the caps overlap: any point of [hi, lo] serves; take the middle
            lo = hi = 0.5 * (lo + hi)
        volume = math.pi * r * r * (hi - lo) + 4.0 / 3.0 * math.pi * r**3
        if volume < out[0]:
            out[0], out[7] = volume, r
            for k in range(3):
                offset = best_x * basis[0, k] + best_y * basis[1, k]
                out[1 + k] = offset + lo * axis[k]
                out[4 + k] = offset + hi * axis[k]
    return out


# ---------------------------------------------------------------- the narrow phase: GJK on hulls


@njit(cache=True)
def _triangle(ax, ay, az, bx, by, bz, cx, cy, cz):
    """The point of the triangle abc nearest the origin (Ericson §5.1.5) and which of a, b, c
    (bits 1, 2, 4) span the feature it lies on."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    d1 = -(abx * ax + aby * ay + abz * az)
    d2 = -(acx * ax + acy * ay + acz * az)
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 1
    d3 = -(abx * bx + aby * by + abz * bz)
    d4 = -(acx * bx + acy * by + acz * bz)
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz, 2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3) if d1 - d3 > 0.0 else 0.0
        return ax + v * abx, ay + v * aby, az + v * abz, 3
    d5 = -(abx * cx + aby * cy + abz * cz)
    d6 = -(acx * cx + acy * cy + acz * cz)
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz, 4
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6) if d2 - d6 > 0.0 else 0.0
        return ax + w * acx, ay + w * acy, az + w * acz, 5
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den > 0.0 else 0.0
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz), 6
    total = va + vb + vc
    if total <= 1e-300:  # degenerate (a sliver): the nearest of its edges' ends
        da = ax * ax + ay * ay + az * az
        db = bx * bx + by * by + bz * bz
        dc = cx * cx + cy * cy + cz * cz
        if da <= db and da <= dc:
            return ax, ay, az, 1
        return (bx, by, bz, 2) if db <= dc else (cx, cy, cz, 4)
    v, w = vb / total, vc / total
    return ax + v * abx + w * acx, ay + v * aby + w * acy, az + v * abz + w * acz, 7


@njit(cache=True)
def _keep(S, n, mask):
    """Keep the rows k < n of S whose bit k is set in mask, in front; their count."""
    m = 0
    for k in range(n):
        if mask & (1 << k):
            S[5 + m, 0], S[5 + m, 1], S[5 + m, 2] = S[k, 0], S[k, 1], S[k, 2]
            m += 1
    for k in range(m):
        S[k, 0], S[k, 1], S[k, 2] = S[5 + k, 0], S[5 + k, 1], S[5 + k, 2]
    return m


@njit(cache=True)
def closest_on_simplex(S, n):
    """The point nearest the origin of the hull of S[:n] (1 ≤ n ≤ 4; S is (9, 3), rows 5–8
    scratch); S is cut down to the vertices spanning that point's feature.
    Returns (x, y, z, kept, inside): inside where the origin is in a full tetrahedron."""
    if n == 1:
        return S[0, 0], S[0, 1], S[0, 2], 1, False
    if n == 2:
        ax, ay, az = S[0, 0], S[0, 1], S[0, 2]
        ex, ey, ez = S[1, 0] - ax, S[1, 1] - ay, S[1, 2] - az
        ee = ex * ex + ey * ey + ez * ez
        t = -(ax * ex + ay * ey + az * ez) / ee if ee > 1e-300 else 0.0
        if t <= 0.0:
            return ax, ay, az, 1, False
        if t >= 1.0:
            S[0, 0], S[0, 1], S[0, 2] = S[1, 0], S[1, 1], S[1, 2]
            return S[0, 0], S[0, 1], S[0, 2], 1, False
        return ax + t * ex, ay + t * ey, az + t * ez, 2, False
    if n == 3:
        x, y, z, mask = _triangle(
            S[0, 0], S[0, 1], S[0, 2], S[1, 0], S[1, 1], S[1, 2], S[2, 0], S[2, 1], S[2, 2]
        )
        return x, y, z, _keep(S, 3, mask), False
    # A tetrahedron: the origin is inside unless it is beyond one of the faces; the nearest
    # point is then on one of the faces it is beyond.
    best, bx, by, bz, bmask = math.inf, 0.0, 0.0, 0.0, 0
    outside = False
    for f in range(4):
        # face (i, j, k), opposite vertex o
        if f == 0:
            i, j, k, o = 0, 1, 2, 3
        elif f == 1:
            i, j, k, o = 0, 2, 3, 1
        elif f == 2:
            i, j, k, o = 0, 3, 1, 2
        else:
            i, j, k, o = 1, 3, 2, 0
        ux, uy, uz = S[j, 0] - S[i, 0], S[j, 1] - S[i, 1], S[j, 2] - S[i, 2]
        wx, wy, wz = S[k, 0] - S[i, 0], S[k, 1] - S[i, 1], S[k, 2] - S[i, 2]
        nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        sp = -(S[i, 0] * nx + S[i, 1] * ny + S[i, 2] * nz)
        so = (S[o, 0] - S[i, 0]) * nx + (S[o, 1] - S[i, 1]) * ny + (S[o, 2] - S[i, 2]) * nz
        flat = abs(so) <= 1e-14 * (abs(nx) + abs(ny) + abs(nz)) * (
            abs(S[o, 0] - S[i, 0]) + abs(S[o, 1] - S[i, 1]) + abs(S[o, 2] - S[i, 2])
        )
        if sp * so < 0.0 or flat:
            outside = True
            x, y, z, mask = _triangle(
                S[i, 0], S[i, 1], S[i, 2], S[j, 0], S[j, 1], S[j, 2], S[k, 0], S[k, 1], S[k, 2]
            )
            d = x * x + y * y + z * z
            if d < best:
                best, bx, by, bz = d, x, y, z
                bmask = 0
                for bit, row in ((1, i), (2, j), (4, k)):
                    if mask & bit:
                        bmask |= 1 << row
    if not outside:
        return 0.0, 0.0, 0.0, 4, True
    return bx, by, bz, _keep(S, 4, bmask), False


@njit(cache=True)
def _support_piece(verts, start, stop, f, dx, dy, dz):
    """The vertex of verts[start:stop] (in the frame f, 3 × 4) farthest along the base-frame
    direction d, in the base frame."""
    lx = f[0, 0] * dx + f[1, 0] * dy + f[2, 0] * dz
    ly = f[0, 1] * dx + f[1, 1] * dy + f[2, 1] * dz
    lz = f[0, 2] * dx + f[1, 2] * dy + f[2, 2] * dz
    best, at = -math.inf, start
    for v in range(start, stop):
        s = lx * verts[v, 0] + ly * verts[v, 1] + lz * verts[v, 2]
        if s > best:
            best, at = s, v
    x, y, z = verts[at, 0], verts[at, 1], verts[at, 2]
    return (
        f[0, 0] * x + f[0, 1] * y + f[0, 2] * z + f[0, 3],
        f[1, 0] * x + f[1, 1] * y + f[1, 2] * z + f[1, 3],
        f[2, 0] * x + f[2, 1] * y + f[2, 2] * z + f[2, 3],
    )


@njit(cache=True)
def _support_obstacle(obs, j, dx, dy, dz):
    """The point of obstacle j (its core: a sphere's centre) farthest along d, base frame."""
    lx = obs[j, 4] * dx + obs[j, 7] * dy + obs[j, 10] * dz
    ly = obs[j, 5] * dx + obs[j, 8] * dy + obs[j, 11] * dz
    lz = obs[j, 6] * dx + obs[j, 9] * dy + obs[j, 12] * dz
    kind = int(obs[j, 0])
    if kind == SPHERE:
        return obs[j, 1], obs[j, 2], obs[j, 3]
    if kind == BOX:
        px = obs[j, 13] if lx >= 0.0 else -obs[j, 13]
        py = obs[j, 14] if ly >= 0.0 else -obs[j, 14]
        pz = obs[j, 15] if lz >= 0.0 else -obs[j, 15]
    else:
        radial = math.sqrt(lx * lx + ly * ly)
        px = obs[j, 13] * lx / radial if radial > 0.0 else 0.0
        py = obs[j, 13] * ly / radial if radial > 0.0 else 0.0
        pz = obs[j, 14] if lz >= 0.0 else -obs[j, 14]
    return (
        obs[j, 1] + obs[j, 4] * px + obs[j, 5] * py + obs[j, 6] * pz,
        obs[j, 2] + obs[j, 7] * px + obs[j, 8] * py + obs[j, 9] * pz,
        obs[j, 3] + obs[j, 10] * px + obs[j, 11] * py + obs[j, 12] * pz,
    )


@njit(cache=True)
def pieces_touch(verts, vstart, frames, cap_body, i, k, obs, j, reach, gx, gy, gz, S):
    """Whether hull piece i comes within `reach` of hull piece k (j < 0) or of obstacle j's core
    (k unused): GJK on their Minkowski difference (Gilbert–Johnson–Keerthi), deciding as soon
    as either is proved — a point of the difference nearer than `reach` (contact) or a
    separating direction with a gap over it (free). Undecided after `_GJK_STEPS`: contact.
    g: a guess at the direction from the other to piece i (their bounds' nearest points)."""
    fa = frames[cap_body[i]]
    a0, a1 = vstart[i], vstart[i + 1]
    fb = frames[cap_body[k]] if j < 0 else frames[0]
    b0, b1 = (vstart[k], vstart[k + 1]) if j < 0 else (0, 0)
    r2 = reach * reach
    vx, vy, vz = gx, gy, gz
    S[0, 0], S[0, 1], S[0, 2] = gx, gy, gz
    n = 0  # the guess is no point of the difference: the first step only tests it and starts
    for _ in range(_GJK_STEPS):
        vv = vx * vx + vy * vy + vz * vz
        if n > 0 and vv < r2:
            return True
        if vv <= 1e-300:
            vx, vy, vz, vv = 1.0, 0.0, 0.0, 1.0
        ax, ay, az = _support_piece(verts, a0, a1, fa, -vx, -vy, -vz)
        if j < 0:
            bx, by, bz = _support_piece(verts, b0, b1, fb, vx, vy, vz)
        else:
            bx, by, bz = _support_obstacle(obs, j, vx, vy, vz)
        wx, wy, wz = ax - bx, ay - by, az - bz
        vw = vx * wx + vy * wy + vz * wz
        if vw > 0.0 and vw * vw >= r2 * vv:
            return False  # every point of the difference is farther than reach along v
        if n == 0:
            vx, vy, vz = wx, wy, wz
            S[0, 0], S[0, 1], S[0, 2] = wx, wy, wz
            n = 1
            continue
        if vv - vw <= 1e-12 * vv:
            return True  # converged within reach's rounding of it: call it contact
        S[n, 0], S[n, 1], S[n, 2] = wx, wy, wz
        n += 1
        vx, vy, vz, n, inside = closest_on_simplex(S, n)
        if inside:
            return True
    return True


@njit(cache=True)
def point_hull_distance(p, points, chosen, count, S):
    """An upper bound (within 1e-9 relative) on the distance from p to the hull of
    points[chosen[:count]]: GJK run to convergence."""
    at = chosen[0]
    vx, vy, vz = points[at, 0] - p[0], points[at, 1] - p[1], points[at, 2] - p[2]
    S[0, 0], S[0, 1], S[0, 2] = vx, vy, vz
    n = 1
    for _ in range(64):
        vv = vx * vx + vy * vy + vz * vz
        if vv <= 1e-24:
            return 0.0
        best, at = -math.inf, chosen[0]
        for c in range(count):
            q = chosen[c]
            s = -(vx * points[q, 0] + vy * points[q, 1] + vz * points[q, 2])
            if s > best:
                best, at = s, q
        wx, wy, wz = points[at, 0] - p[0], points[at, 1] - p[1], points[at, 2] - p[2]
        vw = vx * wx + vy * wy + vz * wz
        if vv - vw <= 1e-18 * vv + 1e-24:
            break
        S[n, 0], S[n, 1], S[n, 2] = wx, wy, wz
        n += 1
        vx, vy, vz, n, inside = closest_on_simplex(S, n)
        if inside:
            return 0.0
    return math.sqrt(vx * vx + vy * vy + vz * vz)


@njit(cache=True)
def reduce_points(points, tolerance, most):
    """A few of the points whose hull, grown by the returned radius (≤ `tolerance` unless `most`
    points could not reach it), contains the hull of them all: greedily the farthest point from
    the hull of those chosen so far, from the extremes along x, y and z.
    Returns (chosen, radius)."""
    n = points.shape[0]
    chosen = np.empty(max(most, 6), dtype=np.int64)
    count = 0
    for axis in range(3):
        for sign in (-1.0, 1.0):
            at = int(np.argmax(sign * points[:, axis]))
            seen = False
            for c in range(count):
                seen = seen or chosen[c] == at
            if not seen:
                chosen[count] = at
                count += 1
    alive = np.ones(n, dtype=np.bool_)
    for c in range(count):
        alive[chosen[c]] = False
    S = np.empty((9, 3))
    dropped = 0.0
    while True:
        far, far_d = -1, -1.0
        for i in range(n):
            if alive[i]:
                d = point_hull_distance(points[i], points, chosen, count, S)
                if d <= tolerance:
                    alive[i] = False  # its distance only shrinks as the hull grows
                    dropped = max(dropped, d)
                elif d > far_d:
                    far, far_d = i, d
        if far < 0:
            return chosen[:count].copy(), dropped
        if count >= most:
            return chosen[:count].copy(), max(dropped, far_d)
        chosen[count] = far
        count += 1
        alive[far] = False
