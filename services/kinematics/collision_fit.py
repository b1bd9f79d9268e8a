"""The collision model's fitting kernels: the capsules and hull pieces that bound each link,
computed once per arm when the model is built (`collision_geometry`), never per check.

Cross-sections of convex hulls (`plane_section`, `hull_2d`), the smallest-volume capsule along an
axis (`fit_along`), and a few points whose grown hull contains the hull of them all
(`reduce_points`, by `collision_gjk.point_hull_distance`). Apart from `collision_kernel` because
they serve the model's construction, not the checks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from services.kinematics import collision_gjk, collision_scene
from services.kinematics.collision_gjk import point_hull_distance
from services.kinematics.kernel_cache import drop_stale_cache

# `reduce_points` compiles in `collision_gjk` (and what that reads): cached against those files.
drop_stale_cache(__file__, collision_gjk.__file__, collision_scene.__file__)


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
