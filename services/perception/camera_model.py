"""Pinhole back-projection of a pixel to metric (x, y) in the camera frame, on the table plane.

The camera looks straight down at the table from `depth` metres. Its frame's x axis runs along the
arm's last link (heading θ1 + θ2) and shows as up in the image (−v); its y axis, to the left of the
link, shows as left in the image (−u). With (u, v) in pixel-index coordinates (the centre of pixel
column i is u = i) and the principal point (cx, cy) of the header's intrinsics:

    x = −(v − cy)·depth/fy,   y = −(u − cx)·depth/fx

`Planar2R.camera_to_world(relative, q)` (paper eq. 9–10) takes this (x, y) to the world.

A camera that views the table obliquely (a spatial arm's; `CameraIntrinsics.table_normal`) gives
the same (x, y) for the point where a pixel's ray meets the table: the ray through (x, y, −depth)
in the camera frame. Perspective then makes the near half of a flat object look larger than its
far half, and its image centroid lies nearer the camera than its centre does (1.2 mm for a 4 cm
disc seen 45° off the vertical from 0.17 m): `outline_centroid` takes the centroid on the table.
"""

from __future__ import annotations

import numpy as np

from services.common.messages import CameraIntrinsics


def back_project(pixel, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Camera-frame (x, y) in metres of pixel(s) (u, v), shape (..., 2) in and out."""
    uv = np.asarray(pixel, dtype=float)
    u, v = uv[..., 0], uv[..., 1]
    z = intrinsics.depth
    return np.stack(
        [-(v - intrinsics.cy) * z / intrinsics.fy, -(u - intrinsics.cx) * z / intrinsics.fx],
        axis=-1,
    )


STRAIGHT_DOWN_COS = float(np.cos(np.radians(1.0)))
"""A camera within 1° of looking straight down has no perspective bias worth the outline's cost."""


def outline_centroid(outline, intrinsics: CameraIntrinsics) -> np.ndarray | None:
    """Camera-frame (x, y) of the table point under the area centroid of a flat outline (K, 2)
    pixels (u, v), as the table sees it: every vertex's ray met with the table plane
    (`table_normal`), the polygon's centroid taken there and seen back along its ray. None where
    it does not apply: the camera looks straight down (the image centroid is then the table's),
    the outline is degenerate, or a vertex's ray misses the table."""
    normal = intrinsics.table_normal
    if normal is None or normal[2] >= STRAIGHT_DOWN_COS:
        return None
    n = np.asarray(normal, dtype=float)
    n /= np.linalg.norm(n)
    uv = np.asarray(outline, dtype=float).reshape(-1, 2)
    if len(uv) < 3:
        return None
    rays = np.column_stack(
        [-(uv[:, 1] - intrinsics.cy) / intrinsics.fy, -(uv[:, 0] - intrinsics.cx) / intrinsics.fx]
        + [-np.ones(len(uv))]
    )
    plane = -intrinsics.depth * n[2]  # n·X of the table's points: the axis meets it at depth
    towards = rays @ n
    if not np.all(towards < -1e-9):
        return None
    points = rays * (plane / towards)[:, None]
    e1 = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a, b = points @ e1, points @ e2
    a1, b1 = np.roll(a, -1), np.roll(b, -1)
    cross = a * b1 - a1 * b
    area = cross.sum() / 2.0
    if abs(area) < 1e-12:
        return None
    ca, cb = ((a + a1) * cross).sum() / (6 * area), ((b + b1) * cross).sum() / (6 * area)
    centre = ca * e1 + cb * e2 + plane * n
    return centre[:2] * (intrinsics.depth / -centre[2])


def project(position, intrinsics: CameraIntrinsics) -> np.ndarray:
    """The inverse: pixel (u, v) of camera-frame table point(s) (x, y)."""
    xy = np.asarray(position, dtype=float)
    x, y = xy[..., 0], xy[..., 1]
    z = intrinsics.depth
    return np.stack(
        [intrinsics.cx - intrinsics.fx * y / z, intrinsics.cy - intrinsics.fy * x / z], axis=-1
    )
