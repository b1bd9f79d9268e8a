"""The collision checker's narrow phase: GJK (Gilbert–Johnson–Keerthi) on the Minkowski
difference of two convex hull pieces, or of a hull piece and an obstacle's core.

Support functions of point sets, boxes, cylinders and sphere centres; `pieces_touch` answers
only "within reach?" and stops as soon as it has a proof either way; it calls contact whenever it
cannot prove the gap (degenerate or undecided), never the reverse. `point_hull_distance` runs the
same iteration to convergence for the model's fitting (`collision_fit.reduce_points`). Apart
from `collision_kernel` because it is a solver of its own (simplices, supports), called by the
checks there only where a capsule already touches.
"""

from __future__ import annotations

import math

from numba import njit

from services.kinematics import collision_scene
from services.kinematics.collision_scene import BOX, SPHERE
from services.kinematics.kernel_cache import drop_stale_cache

# Its kernels read `collision_scene`'s obstacle kinds: cached against that file too.
drop_stale_cache(__file__, collision_scene.__file__)

_GJK_STEPS = 48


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
