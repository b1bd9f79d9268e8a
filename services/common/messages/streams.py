"""Stream messages of each robot: joint states, the camera image's header, detections and joint
targets."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from services.common.messages.base import ArmName, FiniteFloat, Identifier, Joints, Message, Point2


class JointState(Message):
    """sensor_msgs/JointState, plus the robot id and the end-effector position (world, m)."""

    stamp: FiniteFloat
    robot: Identifier
    name: list[str]
    position: Joints
    velocity: list[FiniteFloat] = []
    effort: list[FiniteFloat] = []
    end_effector: list[FiniteFloat] = []
    holding: bool = False
    """True while the command watchdog holds position because no target came in time."""


class CameraIntrinsics(Message):
    """Pinhole model of a camera looking at the table: straight down, or as `table_normal` says."""

    width: int = Field(gt=0, le=4096)
    height_px: int = Field(gt=0, le=4096)
    fx: FiniteFloat = Field(gt=0)
    fy: FiniteFloat = Field(gt=0)
    cx: FiniteFloat
    cy: FiniteFloat
    depth: FiniteFloat = Field(gt=0)
    """Distance from the camera to the table plane (m), along its optical axis."""
    table_normal: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)] | None = None
    """The table's upward normal in the camera frame (unit), for a camera that does not look
    straight down at it (a spatial arm's, `tool_camera`); None: straight down, (0, 0, 1)."""


class ImageHeader(Message):
    """Attachment of a camera image publication; the payload is raw `rgb8` bytes, row-major."""

    stamp: FiniteFloat
    """When the render finished."""
    render_started: FiniteFloat
    trace_id: Identifier
    robot: Identifier
    encoding: Literal["rgb8"] = "rgb8"
    intrinsics: CameraIntrinsics
    joint_position: Joints
    """The joint state the image was rendered at."""
    arm: ArmName = "planar2r"
    """Whose kinematics turn the camera frame into the world (`services.kinematics.tool_camera`)."""


class DetectedObject(Message):
    position: Point2
    """(x, y) in the camera frame, metres (x along the last link, y to its left)."""
    pixel: Point2
    """Subpixel centroid (u, v)."""
    area_px: FiniteFloat = Field(ge=0)
    partial: bool = False
    """The blob touches the image border, so its centroid is biased."""


class Detection(Message):
    """One per image; `objects` is empty when nothing is seen, largest first otherwise."""

    stamp: FiniteFloat
    """The image's stamp (render finished)."""
    render_started: FiniteFloat
    received: FiniteFloat
    """When perception got the image."""
    detected: FiniteFloat
    """When perception finished."""
    trace_id: Identifier
    robot: Identifier
    joint_position: Joints
    objects: list[DetectedObject] = []
    arm: ArmName = "planar2r"
    """Copied from the image header."""
    depth: FiniteFloat = 0.0
    """The intrinsics' depth the positions were back-projected to (m): with the camera's pose it
    fixes each object's viewing ray (0 in messages from before this field)."""


class JointTarget(Message):
    stamp: FiniteFloat
    """When it was published (by the orchestrator, or by pinn for the loop: `publish_target`)."""
    trace_id: Identifier
    robot: Identifier
    position: Joints
    model_id: str = ""
    image_stamp: FiniteFloat = 0.0
    """The stamp of the image the target came from (0 for a target not from the camera)."""
