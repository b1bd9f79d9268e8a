"""Pinhole back-projection of a pixel to metric (x, y) in the camera frame, on the table plane.

The camera looks straight down at the table from `depth` metres. Its frame's x axis runs along the
arm's last link (heading θ1 + θ2) and shows as up in the image (−v); its y axis, to the left of the
link, shows as left in the image (−u). With (u, v) in pixel-index coordinates (the centre of pixel
column i is u = i) and the principal point (cx, cy) of the header's intrinsics:

    x = −(v − cy)·depth/fy,   y = −(u − cx)·depth/fx

`Planar2R.camera_to_world(relative, q)` (paper eq. 9–10) takes this (x, y) to the world.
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


def project(position, intrinsics: CameraIntrinsics) -> np.ndarray:
    """The inverse: pixel (u, v) of camera-frame table point(s) (x, y)."""
    xy = np.asarray(position, dtype=float)
    x, y = xy[..., 0], xy[..., 1]
    z = intrinsics.depth
    return np.stack(
        [intrinsics.cx - intrinsics.fx * y / z, intrinsics.cy - intrinsics.fy * x / z], axis=-1
    )
