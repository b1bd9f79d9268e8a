"""What the arm must not touch besides itself — the obstacles and the table (`Scene`) — and what
a check reports (`Contact`), checked on construction (pure: numpy only, no numba).

Apart from `collision` because a scene is data (an obstacle set moved into the arm's frame),
built and checked without an arm's collision model or the kernels; `collision` imports `Scene`
and `Contact` for its checker.

An obstacle reaches the kernels as a row of `OBS_WIDTH` floats (`Obstacle.row`): kind (`BOX`,
`SPHERE`, `CYLINDER`), position (3), rotation row-major (9, obstacle → base frame), dims (3: box
half extents; sphere radius; cylinder radius and half height), bounding-sphere radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

BOX, SPHERE, CYLINDER = 0, 1, 2
OBS_WIDTH = 17
Shape = Literal["box", "sphere", "cylinder"]


def _finite(values, name: str, count: int) -> tuple[float, ...]:
    try:
        array = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected {count} numbers, got {values!r}") from exc
    if array.shape != (count,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected {count} finite numbers, got {values!r}")
    return tuple(float(v) for v in array)


def _positive(value, name: str) -> float:
    if value is None or not (
        isinstance(value, (int, float)) and math.isfinite(value) and value > 0
    ):
        raise ValueError(f"{name}: expected a positive number of metres, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Obstacle:
    """A box (`size`: full extents), sphere (`radius`) or cylinder (`radius`, `height`, along its
    local z) at `position`, turned by `orientation` (quaternion x, y, z, w), in the base frame
    (metres). ValueError naming the field for anything else."""

    id: str
    shape: Shape
    position: tuple[float, float, float]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    height: float | None = None
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.shape not in ("box", "sphere", "cylinder"):
            raise ValueError(f"shape: expected box, sphere or cylinder, got {self.shape!r}")
        set_(self, "position", _finite(self.position, "position", 3))
        quaternion = np.array(_finite(self.orientation, "orientation", 4))
        norm = float(np.linalg.norm(quaternion))
        if norm < 1e-9:
            raise ValueError("orientation: the quaternion is zero")
        set_(self, "orientation", tuple(float(v) for v in quaternion / norm))
        if self.shape == "box":
            size = _finite(self.size, "size", 3)
            for k, v in enumerate(size):
                _positive(v, f"size[{k}]")
            set_(self, "size", size)
        else:
            set_(self, "radius", _positive(self.radius, "radius"))
        if self.shape == "cylinder":
            set_(self, "height", _positive(self.height, "height"))

    @classmethod
    def box(cls, id: str, position, size, orientation=(0.0, 0.0, 0.0, 1.0)) -> Obstacle:
        return cls(id, "box", position, size=size, orientation=orientation)

    @classmethod
    def sphere(cls, id: str, position, radius: float) -> Obstacle:
        return cls(id, "sphere", position, radius=radius)

    @classmethod
    def cylinder(cls, id: str, position, radius: float, height: float, orientation=(0.0, 0.0, 0.0, 1.0)) -> Obstacle:  # fmt: skip
        return cls(id, "cylinder", position, radius=radius, height=height, orientation=orientation)

    @classmethod
    def from_dict(cls, id: str, data: dict) -> Obstacle:
        """From the API's form: `{"shape": "box", "position": [...], "size": [...]}` etc."""
        return cls(
            id,
            data.get("shape"),  # type: ignore[arg-type]  # checked in __post_init__
            data.get("position"),  # type: ignore[arg-type]
            size=data.get("size"),
            radius=data.get("radius"),
            height=data.get("height"),
            orientation=data.get("orientation") or (0.0, 0.0, 0.0, 1.0),
        )

    def rotation(self) -> np.ndarray:
        x, y, z, w = self.orientation
        return np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )

    def row(self) -> np.ndarray:
        """The kernels' row (`OBS_WIDTH` floats, the layout above)."""
        if self.shape == "box":
            assert self.size is not None
            kind, dims = BOX, np.array(self.size) / 2
            bound = float(np.linalg.norm(dims))
        elif self.shape == "sphere":
            assert self.radius is not None
            kind, dims, bound = SPHERE, np.array([self.radius, 0.0, 0.0]), self.radius
        else:
            assert self.radius is not None and self.height is not None
            kind, dims = CYLINDER, np.array([self.radius, self.height / 2, 0.0])
            bound = math.hypot(self.radius, self.height / 2)
        return np.concatenate(
            [[float(kind)], self.position, self.rotation().reshape(-1), dims, [bound]]
        )


@dataclass(frozen=True)
class Scene:
    """What the arm must not touch besides itself: the table plane and the obstacles."""

    obstacles: tuple[Obstacle, ...] = ()
    table: bool = True
    table_z: float = 0.0

    def __post_init__(self) -> None:
        ids = [o.id for o in self.obstacles]
        if len(set(ids)) != len(ids):
            raise ValueError(f"obstacles: ids must be unique, got {ids}")


@dataclass(frozen=True)
class Contact:
    """What touches: `link` and `other` — another link (kind "self"), "table", or an obstacle's id."""

    kind: Literal["self", "table", "obstacle"]
    link: str
    other: str
