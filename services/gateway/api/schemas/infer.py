"""Bodies of `POST /infer`: the forms of target, the single and the batch answer."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from services.common.messages import MAX_BATCH, Joints, Point2, Point3, SolutionCost
from services.gateway.api.schemas.common import Id, StrictBody
from services.gateway.api.schemas.training import PoseIn

TARGET_FORMS = ("target", "relative_target", "targets", "relative_targets", "pose", "poses")


class InferRequest(StrictBody):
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
    tool_point_m: Point3 | None = Field(
        None,
        description="Spatial poses only: the poses' positions are of this point fixed in the "
        "tip link's frame (m), e.g. a fingertip or a point on a camera's axis, and their "
        "orientations are not asked (what an arm of 4 joints can meet)",
    )
    look_down: bool = Field(
        False,
        description="With `tool_point_m` on the camera's optical axis: only solutions whose "
        "camera (the robot's described mount) looks down at the table from above it, at least "
        "30° below the horizontal (`reason` `out_of_view` when none does)",
    )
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

    @field_validator("tool_point_m")
    @classmethod
    def _tool_point_needs_poses(cls, point, info: ValidationInfo):
        if point is not None and info.data.get("pose") is None and info.data.get("poses") is None:
            raise ValueError("a tool point is reached at a pose's position: give pose or poses")
        if point is not None and info.data.get("aim"):
            raise ValueError("a tool point is a position: give it or aim, not both")
        return point

    @field_validator("look_down")
    @classmethod
    def _look_down_needs_a_tool_point(cls, look_down: bool, info: ValidationInfo) -> bool:
        if look_down and info.data.get("tool_point_m") is None:
            raise ValueError("a look is a point on the camera's axis: give tool_point_m with it")
        return look_down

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
