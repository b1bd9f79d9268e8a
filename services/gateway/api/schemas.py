"""Request and response bodies of the HTTP gateway, named by role.

Requests reuse the bus messages' bounded types (`services/common/messages.py`) and forbid unknown
fields, so that a typo is a 422 naming it rather than a silently ignored setting. Ids in paths and
bodies match `ID_PATTERN` (letters, digits, `_`, `.`, `-`; starting with a letter or digit), so an
id can never be a path such as `..` or `/etc`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    field_validator,
    model_validator,
)

from services.common.messages import (
    DEFAULT_OBJECT_COLOR,
    MAX_BATCH,
    Color,
    Detection,
    FiniteFloat,
    GoalStatus,
    Joints,
    JointTarget,
    LineDataset,
    LocatorTrainConfig,
    ModelInfo,
    ObjectShape,
    Obstacle,
    Planar2RSpec,
    Point2,
    Pose,
    RobotDescription,
    SolutionCost,
    SpatialTraining,
    TrainConfig,
    UrdfSpec,
    WorkspaceDataset,
    robot_kind,
)

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
PLOT_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}\.(png|svg)$"

Id = Annotated[str, Field(min_length=1, max_length=64, pattern=ID_PATTERN)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ---------------------------------------------------------------- training


class Planar2RSpecIn(Planar2RSpec):
    model_config = ConfigDict(extra="forbid")


class UrdfSpecIn(UrdfSpec):
    model_config = ConfigDict(extra="forbid")


class SpatialTrainingIn(SpatialTraining):
    model_config = ConfigDict(extra="forbid")


class PoseIn(Pose):
    model_config = ConfigDict(extra="forbid")


class LineDatasetIn(LineDataset):
    model_config = ConfigDict(extra="forbid")

    @model_validator(mode="after")
    def _x_range(self) -> LineDatasetIn:
        if not self.x_min < self.x_max:
            raise ValueError(f"x_max ({self.x_max}) must be greater than x_min ({self.x_min})")
        return self


class WorkspaceDatasetIn(WorkspaceDataset):
    model_config = ConfigDict(extra="forbid")


class LocatorTrainIn(LocatorTrainConfig):
    model_config = ConfigDict(extra="forbid")


class TrainRequest(TrainConfig):
    """A training job: the `TrainConfig` of the bus, plus the robot it is for and whether to
    deploy the model when the job succeeds. With `locator` instead, a CNN object locator job
    (no PINN field then), whose `deploy` (default true) makes it the locator perception serves."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "robot": {"kind": "planar2r", "link_lengths": [0.5, 0.4]},
                    "dataset": {
                        "kind": "line",
                        "slope": 0.5,
                        "intercept": 0.2,
                        "x_min": -0.3,
                        "x_max": 0.6,
                        "n_train": 30,
                        "n_eval": 100,
                    },
                    "physics_weight": 0.6,
                    "epochs": 2000,
                    "learning_rate": 0.003,
                    "seed": 0,
                    "deploy": False,
                },
                {"locator": {"kind": "cnn", "n_images": 24000, "seconds": 540}},
            ]
        },
    )

    robot: Annotated[
        Annotated[Planar2RSpecIn, Tag("planar2r")] | Annotated[UrdfSpecIn, Tag("urdf")],
        Discriminator(robot_kind),
    ] = Planar2RSpecIn()
    spatial: SpatialTrainingIn = SpatialTrainingIn()
    dataset: Annotated[LineDatasetIn | WorkspaceDatasetIn, Field(discriminator="kind")] = (
        WorkspaceDatasetIn()
    )
    robot_id: Id = "arm0"
    deploy: bool = False
    locator: LocatorTrainIn | None = None

    def config(self) -> TrainConfig:
        return TrainConfig.model_validate(
            self.model_dump(exclude={"robot_id", "deploy", "locator"})
        )

    def pinn_fields_set(self) -> list[str]:
        """The PINN training fields the client gave (none may come with `locator`)."""
        return sorted(self.model_fields_set - {"robot_id", "deploy", "locator"})

    def deploys(self) -> bool:
        """`deploy` as given; unset: a locator job deploys (no other route makes a locator
        current), a PINN job does not (`POST /models/{id}/deploy` does)."""
        return self.deploy if "deploy" in self.model_fields_set else self.locator is not None


JobStatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]


class TrainJobPublic(BaseModel):
    job_id: str
    robot_id: str
    status: JobStatusName
    progress: float = Field(description="0..1")
    epoch: int
    loss: float | None = None
    metrics: dict[str, float] = Field(
        default={},
        description="RMSE, accuracy and position errors (m) of the trained model, as the pinn service reports them",
    )
    model_id: str | None = None
    error: str | None = None
    plots: list[str] = Field(
        default=[], description="URLs of the job's plots (`GET /models/{model_id}/plots/{name}`)"
    )
    created: float
    updated: float
    config: dict = Field(default={}, description="The training request as accepted")


class TrainJobList(BaseModel):
    jobs: list[TrainJobPublic]
    count: int


# ---------------------------------------------------------------- inference


TARGET_FORMS = ("target", "relative_target", "targets", "relative_targets", "pose", "poses")


class InferRequest(_Strict):
    """One form of target: for the planar arm `target` (world), `relative_target` (camera frame
    seen from `joint_positions`), or a batch `targets` / `relative_targets`; for a spatial arm
    `pose` or a batch `poses` (position in m, orientation a unit quaternion x, y, z, w). Batches
    hold at most 65,536."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"target": [0.5, 0.3]},
                {"targets": [[0.5, 0.3], [0.2, 0.6]]},
                {
                    "robot_id": "arm0",
                    "pose": {"position": [0.55, 0.0, 0.4], "orientation": [1, 0, 0, 0]},
                },
            ]
        },
    )

    robot_id: Id = "arm0"
    target: Point2 | None = None
    relative_target: Point2 | None = None
    targets: Annotated[list[Point2], Field(min_length=1, max_length=MAX_BATCH)] | None = None
    relative_targets: Annotated[list[Point2], Field(min_length=1, max_length=MAX_BATCH)] | None = (
        None
    )
    pose: PoseIn | None = None
    poses: Annotated[list[PoseIn], Field(min_length=1, max_length=MAX_BATCH)] | None = None
    joint_positions: Joints | None = None
    """The current pose: the frame of relative targets, and the elbow branch (planar) or the
    solution (spatial) to stay near."""
    aim: bool = False
    """Spatial poses only: meet each orientation's z axis, the rotation about it free (what an
    arm of 5 joints can do: point its tool); `orientation_error_rad` is then the axes' angle."""
    model_id: Id | None = None
    solutions: int = Field(
        1,
        ge=1,
        le=16,
        description="Up to this many distinct exact solutions per target, best first by "
        "`cost` (`joint_positions` stays the best one); the planar 2R has two, its elbows",
    )
    cost: SolutionCost = Field(
        "nearest",
        description="How several solutions are ranked: `nearest` to `joint_positions` (the "
        "mid-limit pose without them), `farthest_from_limits` or `manipulability`",
    )
    avoid_collisions: bool = Field(
        False,
        description="Spatial poses only: only solutions where the arm touches neither itself, "
        "the table nor the robot's obstacles (`reason` `collision` when every one does)",
    )
    check_path: bool = Field(
        False,
        description="With `avoid_collisions` and `joint_positions`: the straight joint-space "
        "way from `joint_positions` to each solution must be free too (what the loop asks "
        "before it moves the arm)",
    )

    @field_validator("aim")
    @classmethod
    def _aim_needs_poses(cls, aim: bool, info: ValidationInfo) -> bool:
        if aim and info.data.get("pose") is None and info.data.get("poses") is None:
            raise ValueError("an aim is a pose's tool axis: give pose or poses with it")
        return aim

    @field_validator("check_path")
    @classmethod
    def _check_path_needs_a_start(cls, check_path: bool, info: ValidationInfo) -> bool:
        if check_path and not (
            info.data.get("avoid_collisions") and info.data.get("joint_positions") is not None
        ):
            raise ValueError(
                "check_path checks the way from joint_positions: give them, with avoid_collisions"
            )
        return check_path

    @model_validator(mode="after")
    def _one_form(self) -> InferRequest:
        given = [n for n in TARGET_FORMS if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of {', '.join(TARGET_FORMS)}"
                + (f" (got {', '.join(given)})" if given else "")
            )

        if given[0].startswith("relative") and self.joint_positions is None:
            raise ValueError(f"joint_positions is required with {given[0]}")
        return self

    @property
    def batch(self) -> bool:
        return (
            self.targets is not None or self.relative_targets is not None or self.poses is not None
        )


class InferResponse(BaseModel):
    """The answer to a single target."""

    joint_positions: list[float]
    reachable: bool
    position_error_m: float = Field(
        description="Error of the served (refined) answer against the (nearest reachable) target"
    )
    raw_position_error_m: float | None = Field(
        None, description="Error of the network's own answer before refinement (planar arm)"
    )
    orientation_error_rad: float | None = Field(
        None, description="Orientation error of the served answer (spatial arms)"
    )
    world_target: list[float] | None = None
    solutions: list[list[float]] | None = Field(
        None, description="With `solutions` > 1: the distinct solutions, best first"
    )
    solution_position_error_m: list[float] | None = None
    solution_orientation_error_rad: list[float] | None = None
    reason: str | None = Field(
        None, description="With several solutions: why the pose is not reachable, if it is not"
    )
    model_id: str
    elapsed_ms: float = Field(description="Gateway round trip (Zenoh query and solve)")
    solve_ms: float | None = Field(None, description="Time the pinn service spent")
    replica: str | None = Field(None, description="The pinn replica that answered")


class InferBatchResponse(BaseModel):
    """The answer to a batch, in the order of the targets."""

    joint_positions: list[list[float]]
    reachable: list[bool]
    position_error_m: list[float]
    raw_position_error_m: list[float] = []
    orientation_error_rad: list[float] = []
    world_targets: list[list[float]] = []
    solutions: list[list[list[float]]] = []
    solution_position_error_m: list[list[float]] = []
    solution_orientation_error_rad: list[list[float]] = []
    reason: list[str] = []
    model_id: str
    elapsed_ms: float
    solve_ms: float | None = None
    replica: str | None = None
    count: int


# ---------------------------------------------------------------- models


class ModelPublic(ModelInfo):
    """A registry entry as the gateway shows it: the bus message as it is."""


class ModelListPublic(BaseModel):
    models: list[ModelPublic]
    deployed: dict[str, str] = Field(
        default={}, description="robot id → the model that serves /infer and the loop"
    )


# ---------------------------------------------------------------- robots


class ObjectPlaceRequest(_Strict):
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


class GoalChooseRequest(_Strict):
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


# ---------------------------------------------------------------- health


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"


class ReadinessPublic(BaseModel):
    ready: bool
    missing: list[str] = Field(
        description="What keeps the stack from being ready; empty when ready"
    )
    services: dict[str, bool] = {}
    degraded: list[str] = Field(
        [], description="What the stack runs short of while ready (a pinn replica gone)"
    )
    replicas: dict[str, list[str]] = Field(
        {}, description="service → the instances alive (pinn's replicas)"
    )


class ErrorPublic(BaseModel):
    detail: str | list[dict]
    field: str | None = None
    message: str | None = None


__all__ = [
    "ID_PATTERN",
    "PLOT_NAME_PATTERN",
    "ErrorPublic",
    "FiniteFloat",
    "HealthPublic",
    "InferBatchResponse",
    "InferRequest",
    "InferResponse",
    "ModelListPublic",
    "ModelPublic",
    "ObjectPlaceRequest",
    "ReadinessPublic",
    "RobotLatencyPublic",
    "RobotStatePublic",
    "SceneObjectPublic",
    "StageLatency",
    "TrainJobList",
    "TrainJobPublic",
    "TrainRequest",
]
