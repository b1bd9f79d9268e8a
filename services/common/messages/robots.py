"""Robot descriptions: what a model must fit to drive a robot (ROS's `robot_description`, in
brief)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator

from services.common.messages.base import (
    MAX_URDF_CHARS,
    ArmName,
    FiniteFloat,
    Identifier,
    Message,
    Point2,
    Point3,
)
from services.common.messages.streams import CameraIntrinsics


class RobotDescription(Message):
    """`description` answer of each sim_robot (ROS's `robot_description`, in brief): what a model
    must fit to drive this robot, and what the loop needs to turn its camera into the world.

    A URDF arm's description carries its URDF, tip and camera mount, from which every other
    process knows the arm (`services.kinematics.arms.register_described`): the compute host of a
    two-host set-up has no copy of the file."""

    robot: Identifier
    arm: ArmName
    link_lengths: list[FiniteFloat] = []
    """Planar arms: l1, l2 (m). Empty for a URDF arm (its geometry is its URDF, named by `arm`)."""
    joint_names: list[str]
    joint_limits: list[Point2]
    """[lower, upper] per joint (rad)."""
    base_position: Point3 = [0.0, 0.0, 0.0]
    """Where the arm's base stands in the world (m)."""
    camera: CameraIntrinsics | None = None
    """The end-effector camera's intrinsics at the arm's start pose."""
    urdf: str = Field("", max_length=MAX_URDF_CHARS)
    """A user's arm: its URDF text (after xacro); empty for the planar and the bundled arms."""
    urdf_sha256: str = ""
    tip_link: str = ""
    """The spatial arm's tip link (where the camera is mounted, the IK's end effector)."""
    camera_in_tip: list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]] = []
    """4×4, the camera frame in the tip link's frame (spatial arms)."""
    chain: dict | None = None
    """Spatial arms: the chain from the base to the tip (`services.kinematics.urdf_arm.chain_record`:
    joint names, types, axes, origins, limits), what a model's chain is compared with."""
    view_height_m: FiniteFloat = 0.0
    """Spatial arms: how high above an object the loop holds the camera (m); 0: the loop's setting."""
    view_tilt_rad: Annotated[float, Field(ge=0.0, lt=1.5)] = 0.0
    """Spatial arms: how far from straight down the camera views an object, leaning away from
    the base (rad; `tool_camera.viewing`)."""
    look_distance_m: Annotated[float, Field(ge=0.0, le=2.0)] = 0.0
    """Spatial arms that aim their camera nowhere (four joints): the loop puts the point this far
    along the optical axis on the object (`tool_camera.look_point`); 0: it does not."""
    object_reach_m: list[FiniteFloat] = []
    """Spatial arms: [nearest, farthest] distance from the base where objects may be placed (m)."""
    object_headings_rad: Annotated[list[FiniteFloat], Field(max_length=2)] = []
    """Spatial arms whose base does not turn them all round: [from, to], the arc of headings
    about the base (counter-clockwise from `from`, rad) where objects may be placed; empty: all
    round (`workspace.within_headings`)."""

    @field_validator("object_headings_rad")
    @classmethod
    def _an_arc(cls, headings: list[float]) -> list[float]:
        if len(headings) == 1:
            raise ValueError("object_headings_rad: an arc is [from, to], or empty for all round")
        return headings
