"""Exact distances between the collision checker's capsule segments and everything else: other
segments, points, and the obstacles (boxes, spheres, cylinders).

Segment–segment by Ericson (Real-Time Collision Detection §5.1.9), segment–box by the
piecewise-quadratic squared distance between the segment's crossings of the box's face planes,
segment–cylinder by golden-section search on the point–cylinder distance (convex along a line;
48 steps leave an error of 1e-10 of the segment's length). The broad phase of `collision_kernel`
(is a capsule within reach of something?); apart from it because these are geometry, tested one
by one (tests/kinematics/test_collision.py), with no notion of arms, pairs or contacts.
Obstacles come as rows in `collision_scene`'s layout.
"""

from __future__ import annotations

import math

from numba import njit

from services.kinematics import collision_scene
from services.kinematics.collision_scene import BOX, SPHERE
from services.kinematics.kernel_cache import drop_stale_cache

# Its kernels read `collision_scene`'s obstacle kinds: cached against that file too.
drop_stale_cache(__file__, collision_scene.__file__)

_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)
_GOLDEN_STEPS = 48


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
