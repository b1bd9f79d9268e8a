"""The end-effector camera: where it looks, its pinhole intrinsics, and rendering with TinyRenderer.

Image convention (shared with perception's camera model): row-major rgb8, row 0 at the top. The
camera looks straight down; its x axis (along link 2) points to the top of the image (−v) and its
y axis (to the left of link 2) to the left of the image (−u). So a table point at camera-frame
(x, y) and depth Z shows at

    u = cx − fx·y/Z,   v = cy − fy·x/Z

with (u, v) pixel-index coordinates (the centre of pixel column i is u = i) and fx = fy =
(H/2)/tan(fov/2) for the vertical field of view `fov`. TinyRenderer samples each pixel at its
corner and flips its rows, so its principal point is cx = W/2, cy = H/2 − 1, not the image centre
((W − 1)/2, (H − 1)/2); fitted on rendered discs (residual 0.05 px), and the header says so.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from services.common.messages import CameraIntrinsics

DEFAULT_LIGHT = {
    # Flat, bright light from above and no specular highlight, so that colours stay saturated and
    # a disc's colour is the same wherever it is in the image (SceneAppearance's defaults).
    "lightDirection": [0.0, 0.0, 1.0],
    "lightAmbientCoeff": 0.7,
    "lightDiffuseCoeff": 0.3,
    "lightSpecularCoeff": 0.0,
}
NEAR_M = 0.01
"""Render near plane: closer than the tool's bottom (CAMERA_CLEARANCE) is clipped."""


@dataclass(frozen=True)
class CameraSpec:
    width: int = 128
    height: int = 128
    fov_deg: float = 60.0
    depth: float = 0.3
    """Camera eye above the table (m)."""

    def intrinsics(self) -> CameraIntrinsics:
        f = (self.height / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)
        return CameraIntrinsics(
            width=self.width,
            height_px=self.height,
            fx=f,
            fy=f,
            cx=self.width / 2.0,
            cy=self.height / 2.0 - 1.0,
            depth=self.depth,
        )


class Camera:
    """Renders what the camera link sees; needs the world's BulletClient."""

    def __init__(self, client, spec: CameraSpec) -> None:
        self.client = client
        self.spec = spec
        self.far = spec.depth + 1.0
        self.projection = client.computeProjectionMatrixFOV(
            fov=spec.fov_deg, aspect=spec.width / spec.height, nearVal=NEAR_M, farVal=self.far
        )
        self.renderer = client.ER_TINY_RENDERER
        self.flags = client.ER_NO_SEGMENTATION_MASK

    def view_matrix(self, eye: np.ndarray, rotation: np.ndarray) -> tuple[float, ...]:
        """Looking down the camera frame's −z axis, with its x axis up in the image."""
        forward = -rotation[:, 2]
        up = rotation[:, 0]
        return self.client.computeViewMatrix(
            cameraEyePosition=eye.tolist(),
            cameraTargetPosition=(eye + forward).tolist(),
            cameraUpVector=up.tolist(),
        )

    def render(
        self, eye: np.ndarray, rotation: np.ndarray, light: dict | None = None
    ) -> tuple[np.ndarray, float, float]:
        """(rgb H×W×3 uint8, render_started, render_finished) — stamps are `time.time()`.
        `light`: getCameraImage's light arguments (`services.sim_robot.scene.light_kwargs`)."""
        started = time.time()
        _, _, rgba, _, _ = self.client.getCameraImage(
            self.spec.width,
            self.spec.height,
            viewMatrix=self.view_matrix(eye, rotation),
            projectionMatrix=self.projection,
            renderer=self.renderer,
            flags=self.flags,
            shadow=0,
            **(light or DEFAULT_LIGHT),
        )
        rgb = np.ascontiguousarray(
            np.asarray(rgba, dtype=np.uint8).reshape(self.spec.height, self.spec.width, 4)[:, :, :3]
        )
        return rgb, started, time.time()
