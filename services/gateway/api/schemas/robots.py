"""Bodies of the robot routes: objects, obstacles, state, descriptions, goals, latency."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from services.common.messages import (
    DEFAULT_OBJECT_COLOR,
    Color,
    Detection,
    GoalStatus,
    JointTarget,
    ObjectShape,
    Obstacle,
    Point2,
    RobotDescription,
)
from services.gateway.api.schemas.common import Id, StrictBody


class ObjectPlaceRequest(StrictBody):
    position: Point2
    """World (x, y) on the table, metres."""
    object_id: Id | None = None
    shape: ObjectShape = Field(
        "sphere",
        description="sphere, cube or cylinder; perception's target is PINNBOT_PERCEPTION_TARGET_SHAPE",
    )
    color: Color = Field(DEFAULT_OBJECT_COLOR, description="[r, g, b], each 0..1")


class SceneObjectPublic(BaseModel):
    object_id: str
    position: list[float]
    shape: ObjectShape = "sphere"
    color: list[float] = DEFAULT_OBJECT_COLOR


class ObstacleIn(Obstacle):
    """A fixed obstacle of the robot's cell, world frame (the arm's base frame, the table top at
    z = 0), metres: `{"shape": "box", "position": [x, y, z], "size": [sx, sy, sz]}` (full
    extents), `{"shape": "sphere", ..., "radius": r}` or `{"shape": "cylinder", ..., "radius": r,
    "height": h}` (along its own z), each with an optional `orientation` (x, y, z, w)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"shape": "box", "position": [0.45, 0.0, 0.15], "size": [0.1, 0.3, 0.3]},
                {"shape": "sphere", "position": [0.3, 0.3, 0.4], "radius": 0.08},
            ]
        },
    )


class ObstacleListPublic(BaseModel):
    robot_id: str
    revision: int = Field(description="Grows by one with every change of the cell's obstacles")
    obstacles: list[Obstacle]


class RobotStatePublic(BaseModel):
    robot_id: str
    joint_positions: list[float]
    end_effector: list[float]
    objects: list[SceneObjectPublic] = Field(
        default=[], description="Sim ground truth, world frame (m)"
    )
    link_lengths: list[float] = []
    obstacles: list[Obstacle] = Field(default=[], description="The cell's obstacles")
    arm_contacts: int = Field(
        0, description="Touches of an obstacle by the arm since the simulation started"
    )
    last_detection: Detection | None = None
    last_target: JointTarget | None = Field(
        None, description="The loop's last joint target for this robot"
    )
    last_world_target: list[float] | None = Field(
        None, description="The world (x, y) the loop last acted on (m)"
    )
    outcomes: dict[str, int] = Field(
        default={}, description="How many detections ended in each outcome of the loop"
    )
    goal: GoalStatus | None = Field(
        None, description="The object the loop goes for (world, m), and whether it holds it yet"
    )
    done: list[list[float]] = Field(
        default=[], description="Where the loop reached and held an object"
    )
    unreachable: list[list[float]] = Field(
        default=[], description="Objects the IK called unreachable, skipped"
    )
    blocked: list[list[float]] = Field(
        default=[],
        description="Of unreachable, those where every solution or the way there collides",
    )
    ik_replica: str | None = Field(
        None, description="The pinn replica the loop asks for this robot's IK"
    )
    held_by: str | None = Field(
        None,
        description="Who drives the robot instead of the loop (`ros_trajectory`: a ROS 2 "
        "FollowJointTrajectory goal runs; the loop skips its detections as `held`); null: the loop",
    )
    loop_available: bool = Field(
        True, description="False when the loop did not answer: the loop fields are then empty"
    )


class RobotPublic(BaseModel):
    robot_id: str
    description: RobotDescription | None = Field(
        None, description="What its sim_robot says it is; null until it answered"
    )
    model_id: str | None = Field(None, description="The model deployed for it")
    model_fits: bool | None = Field(
        None, description="Whether that model fits its description; null when unknown"
    )
    problem: str | None = Field(None, description="Why it lacks a fitting model, when it does")


class RobotListPublic(BaseModel):
    robots: list[RobotPublic]


class GoalChooseRequest(StrictBody):
    object_id: Id = Field(
        description="An object on the robot's table (GET /robots/{robot_id}/state)"
    )


class StageLatency(BaseModel):
    p50: float | None = Field(description="ms; null before any sample")
    p99: float | None
    count: int


class RobotLatencyPublic(BaseModel):
    robot_id: str
    window_s: float | None = Field(
        None, description="Over the last window_s seconds; null: every sample the loop keeps"
    )
    stages: dict[str, StageLatency] = Field(
        description="Per-stage latency of the loop (ms), recent samples"
    )
