"""The scene (sim ground truth): objects, their appearance, the cell's obstacles, the scene's state
and events."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator

from services.common.messages.base import (
    FINITE,
    FiniteFloat,
    Identifier,
    Joints,
    Message,
    Point2,
    Point3,
    Quaternion,
    unit_quaternion,
)

ObjectShape = Literal["sphere", "cube", "cylinder"]
"""What an object on the table is (`services.sim_robot.scene` says how each is built)."""
UnitFloat = Annotated[float, FINITE, Field(ge=0.0, le=1.0)]
Color = Annotated[list[UnitFloat], Field(min_length=3, max_length=3)]
"""[r, g, b], each 0..1."""
DEFAULT_OBJECT_COLOR = [1.0, 0.0, 0.0]
"""Pure red: the colour perception's blob locator segments by default."""
TableTexture = Literal["plain", "checker", "stripes", "noise", "wood"]


class SceneObject(Message):
    object_id: Identifier
    position: Point2
    """World (x, y) on the table, metres."""
    shape: ObjectShape = "sphere"
    color: Color = DEFAULT_OBJECT_COLOR


class PlaceObjectRequest(Message):
    position: Point2
    object_id: Identifier | None = None
    shape: ObjectShape = "sphere"
    color: Color = DEFAULT_OBJECT_COLOR


class SceneAppearance(Message):
    """The light the camera renders with and the table's texture (scene verb `appearance`: an
    empty query answers the current one, a JSON body replaces the fields it names)."""

    light_direction: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)] = [
        0.0,
        0.0,
        1.0,
    ]
    """Towards the light, world frame (normalised by the renderer); must not be zero."""
    light_intensity: FiniteFloat = Field(0.3, ge=0.0, le=2.0)
    """Diffuse coefficient: how much the surfaces facing the light brighten."""
    light_ambient: FiniteFloat = Field(0.7, ge=0.0, le=2.0)
    """Ambient coefficient: the light every surface gets."""
    table_texture: TableTexture = "plain"
    texture_seed: int = Field(0, ge=0, le=2**31 - 1)
    """Seed of the texture's pattern (noise, wood) and colours (every pattern but plain)."""

    @field_validator("light_direction")
    @classmethod
    def _nonzero(cls, value: list[float]) -> list[float]:
        if math.hypot(*value) < 1e-6:
            raise ValueError("must not be the zero vector")
        return value


class RemoveObjectRequest(Message):
    object_id: Identifier


ObstacleShape = Literal["box", "sphere", "cylinder"]
OBSTACLE_DIMENSIONS = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "height")}
"""The dimensions each shape takes (and no other)."""
MAX_OBSTACLES = 64
"""Obstacles one robot's cell holds at most (each costs the collision check of every solution)."""
Extent = Annotated[float, FINITE, Field(gt=0.0, le=10.0)]
"""A size in metres: positive, at most 10 m."""


class Obstacle(Message):
    """A fixed obstacle of a robot's cell, in the world frame (a spatial arm's base frame, the
    table top at z = 0), metres: a `box` of full extents `size`, a `sphere` of `radius`, or a
    `cylinder` of `radius` and `height` along its own z axis; `position` is its centre,
    `orientation` (x, y, z, w) turns it (default none). IK asked to avoid collisions keeps the
    arm off it; sim_robot places it in the simulation."""

    shape: ObstacleShape
    position: Point3
    size: Annotated[list[Extent], Field(min_length=3, max_length=3)] | None = Field(
        None, validate_default=True
    )
    radius: Extent | None = Field(None, validate_default=True)
    height: Extent | None = Field(None, validate_default=True)
    orientation: Quaternion | None = None
    obstacle_id: Identifier | None = None
    """Given by the cell when it is added (`obs<n>`), unless the request names one."""

    @field_validator("size", "radius", "height")
    @classmethod
    def _dimension_of_the_shape(cls, value, info: ValidationInfo):
        shape = info.data.get("shape")
        if shape is None:  # the shape itself was refused: that error says it
            return value
        needed = info.field_name in OBSTACLE_DIMENSIONS[shape]
        if needed and value is None:
            raise ValueError(f"a {shape} needs {info.field_name}")
        if not needed and value is not None:
            raise ValueError(f"a {shape} has no {info.field_name}")
        return value

    @field_validator("orientation")
    @classmethod
    def _unit(cls, q: list[float] | None) -> list[float] | None:
        return unit_quaternion(q)


class ObstacleSet(Message):
    """A robot's obstacles (`obstacles` publication, and the scene's `obstacles` verb), whole:
    a reader takes the latest. `revision` counts the changes since the simulation started (a
    restarted one starts again at 0, with none)."""

    robot: Identifier
    revision: int = Field(0, ge=0)
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_OBSTACLES)] = []


class RemoveObstacleRequest(Message):
    obstacle_id: Identifier


class SceneState(Message):
    robot: Identifier
    joint_positions: Joints
    end_effector: Point2
    objects: list[SceneObject] = []
    link_lengths: list[FiniteFloat] = []
    appearance: SceneAppearance = SceneAppearance()
    obstacles: list[Obstacle] = []
    arm_contacts: int = 0
    """Touches of an obstacle by the arm since the simulation started (a lasting one counts once)."""


class SceneEvent(Message):
    """`scene_events` publication: the world model says an object was placed or taken away, so
    that the loop forgets it had reached something there (its camera cannot tell a new object
    placed where an old one stood from the old one)."""

    stamp: FiniteFloat
    robot: Identifier
    event: Literal["placed", "removed"]
    object_id: Identifier
    position: Point2
