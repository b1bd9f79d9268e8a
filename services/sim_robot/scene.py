"""What the table carries and how it is lit, for the camera: object shapes, table textures, light.

Every shape sits in the table so that what rises above it is low (half `object_radius_m` r at
most) and its outline where it meets the table is centred on its (x, y): the camera then sees it
on the table plane at `depth`, where the back-projection puts it (a tall object's top is nearer
the camera and shows displaced outwards, a bias of millimetres off the optical axis).

    sphere    radius 1.25 r, centre 0.75 r below the table: a dome of outline radius r, 0.5 r high
    cube      edge 1.6 r, its top face 0.5 r above the table, sides along the world axes
    cylinder  radius 0.5 r, length 3 r, lying along world y, its axis on the table: a bar 3r × r

A standing cylinder would look from straight above like the sphere's outline, told apart only by
shading that ambient light removes; lying, its outline differs from every other shape's.

Textures are procedural (seeded) images on the table's top face. TinyRenderer ignores
`changeTexture`, so each texture is a file loaded once and switched by its id.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence

import cv2
import numpy as np

from services.common.messages import (
    DEFAULT_OBJECT_COLOR,
    ObjectShape,
    SceneAppearance,
    SceneObject,
    TableTexture,
)

TEXTURE_PX = 1024
"""Texels of a table texture's side; one texel spans about 5 mm of table, 1.8 px at the default
camera (measured: PyBullet maps a box face's UVs past its size)."""


def object_visual(
    client, shape: ObjectShape, radius: float, color: Sequence[float]
) -> tuple[int, list[float], list[float]]:
    """(visual shape id, base position offset [dx, dy, z], orientation quaternion) of one shape."""
    rgba = [float(color[0]), float(color[1]), float(color[2]), 1.0]
    if shape == "sphere":
        visual = client.createVisualShape(client.GEOM_SPHERE, radius=1.25 * radius, rgbaColor=rgba)
        return visual, [0.0, 0.0, -0.75 * radius], [0.0, 0.0, 0.0, 1.0]
    if shape == "cube":
        half = 0.8 * radius
        visual = client.createVisualShape(
            client.GEOM_BOX, halfExtents=[half, half, half], rgbaColor=rgba
        )
        return visual, [0.0, 0.0, 0.5 * radius - half], [0.0, 0.0, 0.0, 1.0]
    if shape == "cylinder":
        visual = client.createVisualShape(
            client.GEOM_CYLINDER, radius=0.5 * radius, length=3.0 * radius, rgbaColor=rgba
        )
        # The cylinder's axis is its z: turned 90° about x it lies along world y.
        return visual, [0.0, 0.0, 0.0], list(client.getQuaternionFromEuler([np.pi / 2, 0.0, 0.0]))
    raise ValueError(f"shape: unknown shape {shape!r}")


def texture_colours(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The two colours (rgb, 0..1) a non-plain texture of `seed` is made of."""
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 1.0, 3), rng.uniform(0.0, 1.0, 3)


def texture_image(kind: TableTexture, seed: int, size: int = TEXTURE_PX) -> np.ndarray:
    """A size×size×3 uint8 texture; `plain` is the table's grey."""
    base = np.full((size, size, 3), (199, 199, 194), np.uint8)
    if kind == "plain":
        return base
    rng = np.random.default_rng(seed)
    a, b = ((c * 255).astype(np.uint8) for c in texture_colours(seed))
    rng.uniform(0.0, 1.0, 6)  # the colours' draws: the pattern's come after them
    yy, xx = np.mgrid[0:size, 0:size]
    if kind == "checker":
        cell = int(rng.integers(2, 16))
        mask = ((yy // cell + xx // cell) % 2).astype(bool)
    elif kind == "stripes":
        period = rng.uniform(3.0, 24.0)
        angle = rng.uniform(0, np.pi)
        mask = np.sin((xx * np.cos(angle) + yy * np.sin(angle)) * 2 * np.pi / period) > 0
    elif kind == "noise":
        coarse = rng.uniform(0, 1, (size // int(rng.integers(2, 12)),) * 2).astype(np.float32)
        smooth = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_LINEAR)
        t = smooth[..., None]
        return (a * (1 - t) + b * t).astype(np.uint8)
    elif kind == "wood":
        rings = (
            np.sin((xx + 12 * np.sin(yy / rng.uniform(16, 60))) / rng.uniform(1.5, 6.0)) * 0.5 + 0.5
        )
        t = rings[..., None]
        return (a * (1 - t) + b * t).astype(np.uint8)
    else:
        raise ValueError(f"table_texture: unknown texture {kind!r}")
    return np.where(mask[..., None], a, b).astype(np.uint8)


class TextureBank:
    """Table textures loaded into one BulletClient, by (kind, seed); each file loaded once."""

    def __init__(self, client) -> None:
        self.client = client
        self._ids: dict[tuple[str, int], int] = {}
        self._dir = tempfile.TemporaryDirectory(prefix="pinnbot_tex_")

    def texture_id(self, kind: TableTexture, seed: int) -> int:
        key = (kind, int(seed))
        if key not in self._ids:
            self._ids[key] = self.load(texture_image(kind, seed))
        return self._ids[key]

    def load(self, image: np.ndarray) -> int:
        path = os.path.join(self._dir.name, f"t{len(self._ids)}_{id(image)}.png")
        # Uncompressed: a 1024² texture compresses for 0.1 s and loads no faster for it.
        cv2.imwrite(
            path,
            cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_PNG_COMPRESSION, 0],
        )
        try:
            return self.client.loadTexture(path)
        finally:
            os.unlink(path)

    def close(self) -> None:
        self._dir.cleanup()


def light_kwargs(appearance: SceneAppearance) -> dict:
    """getCameraImage's light arguments; no specular highlight, no shadows."""
    return {
        "lightDirection": list(appearance.light_direction),
        "lightAmbientCoeff": appearance.light_ambient,
        "lightDiffuseCoeff": appearance.light_intensity,
        "lightSpecularCoeff": 0.0,
    }


class SceneError(ValueError):
    """A scene request that cannot be honoured; `field` names the offending input, `status` is HTTP-like."""

    def __init__(self, message: str, field: str, status: int = 422) -> None:
        super().__init__(message)
        self.field = field
        self.status = status


class TableScene:
    """The objects on the table and its appearance, as a part of `TableWorld` (which sets
    `client`, `settings`, `table_id`, `_objects`, `_object_ids`, `_visuals`, `_textures`,
    `appearance` and `_light`)."""

    def _check_placement(self, x: float, y: float) -> None:
        """Raise SceneError when (x, y) is no place for an object (beyond the table's reach checks)."""

    def place_object(
        self,
        position: Sequence[float],
        object_id: str | None = None,
        shape: ObjectShape = "sphere",
        color: Sequence[float] = DEFAULT_OBJECT_COLOR,
    ) -> SceneObject:
        """Put an object (`services.sim_robot.scene`: a red sphere by default) on the table at
        world (x, y); answers it with its id."""
        x, y = (float(v) for v in position)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise SceneError("position must be finite", "position")
        half = self.settings.table_half_size_m
        if abs(x) > half or abs(y) > half:
            raise SceneError(
                f"position ({x:g}, {y:g}) is off the table (|x|, |y| ≤ {half:g} m)", "position"
            )
        self._check_placement(x, y)
        if object_id is None:
            object_id = f"obj{next(self._object_ids)}"
            while object_id in self._objects:
                object_id = f"obj{next(self._object_ids)}"
        elif object_id in self._objects:
            raise SceneError(f"object_id {object_id} already exists", "object_id", status=409)
        if len(self._objects) >= self.settings.max_objects:
            limit = self.settings.max_objects
            raise SceneError(
                f"the scene already holds the maximum of {limit} objects", "position", status=409
            )
        placed = SceneObject(object_id=object_id, position=[x, y], shape=shape, color=list(color))
        visual, offset, orientation = self._visual(placed.shape, placed.color)
        body = self.client.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=visual,
            basePosition=[x + offset[0], y + offset[1], offset[2]],
            baseOrientation=orientation,
        )
        self._objects[object_id] = (body, placed)
        return placed

    def _visual(
        self, shape: ObjectShape, color: Sequence[float]
    ) -> tuple[int, list[float], list[float]]:
        """One visual shape per (shape, colour), shared by the objects that have them."""
        key = (shape, tuple(float(c) for c in color))
        if key not in self._visuals:
            self._visuals[key] = object_visual(
                self.client, shape, self.settings.object_radius_m, color
            )
        return self._visuals[key]

    def remove_object(self, object_id: str) -> SceneObject:
        if object_id not in self._objects:
            raise SceneError(f"unknown object_id {object_id}", "object_id", status=404)
        body, placed = self._objects.pop(object_id)
        self.client.removeBody(body)
        return placed

    def objects(self) -> list[SceneObject]:
        return [placed.model_copy(deep=True) for _, placed in self._objects.values()]

    def set_appearance(self, appearance: SceneAppearance) -> SceneAppearance:
        """Light the scene and texture the table as `appearance` says; answers it."""
        texture = self._textures.texture_id(appearance.table_texture, appearance.texture_seed)
        # A texture is multiplied by the colour: white, so that the texture's own colours show.
        self.client.changeVisualShape(
            self.table_id, -1, textureUniqueId=texture, rgbaColor=[1.0, 1.0, 1.0, 1.0]
        )
        self.appearance = appearance.model_copy(deep=True)
        self._light = light_kwargs(self.appearance)
        return self.appearance
