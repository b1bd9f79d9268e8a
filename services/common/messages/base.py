"""The bounded types every message is built from (finite numbers, points, joints, identifiers,
arm names) and the `Message` base."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

FINITE = Field(allow_inf_nan=False)
"""A float that must be finite, checked inside pydantic-core (error `finite_number`, "Input should
be a finite number"): no Python call per number, which a Python validator cost on every float of
every message (a 7-joint JointState parses 11–23 % faster, a loop IKRequest 0–10 %)."""

FiniteFloat = Annotated[float, FINITE]
Point2 = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
Joints = Annotated[list[FiniteFloat], Field(min_length=1, max_length=16)]
Identifier = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
Point3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Quaternion = Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]
NAMED_ARMS = ("planar2r", "kuka_iiwa", "franka_panda")
"""The arms known by name: the paper's planar 2R (built from its link lengths) and the spatial
arms bundled with PyBullet (their URDF)."""
ArmName = Annotated[str, Field(pattern=r"^(planar2r|kuka_iiwa|franka_panda|urdf-[0-9a-f]{12})$")]
"""A named arm, or a user's arm from its URDF by its key (`urdf-<hex>`, `services.kinematics.arms`)."""
SpatialArmName = Annotated[str, Field(pattern=r"^(kuka_iiwa|franka_panda|urdf-[0-9a-f]{12})$")]
BUNDLED_SPATIAL = ("kuka_iiwa", "franka_panda")
MAX_URDF_CHARS = 4_000_000
"""A URDF's text on the bus or in a request (a xacro-expanded industrial arm is ~100 kB)."""

MAX_BATCH = 65_536


def unit_quaternion(q: list[float] | None) -> list[float] | None:
    """A quaternion (x, y, z, w) of (nearly) unit norm, normalised; None stays None."""
    if q is None:
        return q
    norm = math.sqrt(sum(v * v for v in q))
    if not 0.5 < norm < 2.0:
        raise ValueError(f"must be a unit quaternion (x, y, z, w), its norm is {norm:.3g}")
    return [v / norm for v in q]


class Message(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=False)
