"""IK on the bus: a pose, the request (targets, poses, several solutions, collision checks) and its
answer."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from services.common.messages.base import (
    MAX_BATCH,
    FiniteFloat,
    Identifier,
    Joints,
    Message,
    Point2,
    Point3,
    Quaternion,
    unit_quaternion,
)


class Pose(Message):
    """A tool pose for a spatial arm (geometry_msgs/Pose): world position (m) and orientation as
    a unit quaternion (x, y, z, w). Without `orientation` only the position is solved for."""

    position: Point3
    orientation: Quaternion | None = None

    @field_validator("orientation")
    @classmethod
    def _unit(cls, q: list[float] | None) -> list[float] | None:
        return unit_quaternion(q)


SolutionCost = Literal["nearest", "farthest_from_limits", "manipulability"]


class IKRequest(Message):
    """World targets, or camera-frame targets seen from `joint_positions` (paper eq. 9–10), for
    the planar arm; `poses` for a spatial arm."""

    robot: Identifier = "arm0"
    targets: Annotated[list[Point2], Field(min_length=1, max_length=MAX_BATCH)] | None = None
    relative_targets: Annotated[list[Point2], Field(min_length=1, max_length=MAX_BATCH)] | None = (
        None
    )
    poses: Annotated[list[Pose], Field(min_length=1, max_length=MAX_BATCH)] | None = None
    joint_positions: Joints | None = None
    """The current pose: the frame of relative targets, and the elbow branch (planar) or the
    solution (spatial) to stay near."""
    aim: bool = False
    """The poses' orientations are aims: the tool's z axis along the pose's z axis, the rotation
    about it free (5 constraints, what an arm of 5 joints can meet: a tool camera looking straight
    down at a point). `orientation_error_rad` is then the angle between the two axes."""
    tool_point_m: Point3 | None = None
    """Spatial arms: the poses' positions are of this point fixed in the tip link's frame (m),
    not of the tip's origin, and their orientations are not asked: a position of 3 constraints
    (the loop's for an arm that cannot aim its camera: the point on its optical axis at the view
    distance, set on the object, makes the camera look at it from that distance)."""
    look_down: bool = False
    """With `tool_point_m` on the camera's optical axis (the loop's look): only solutions whose
    camera (the robot's described mount) looks down at the table from above it count
    (`workspace.looks_down`, as a look plan counts a view). Such a point leaves an arm of four
    joints one to spare, and an exact answer may face the camera to the horizon or put it under
    the table; a pose whose every solution does is not reachable (`reason` `out_of_view`). With
    `joint_positions` the straight joint-space way from there must keep the view too (the arm
    follows about that way, and a camera sweeping past the horizon loses the object)."""
    model_id: Identifier | None = None
    solutions: int = Field(1, ge=1, le=16)
    """Up to this many distinct exact solutions per target (`IKResponse.solutions`), best first by
    `cost`; `joint_positions` of the answer is the best (the planar 2R has two: its elbows)."""
    cost: SolutionCost = "nearest"
    """How solutions are ranked: `nearest` to `joint_positions` (the mid-limit pose without
    them), `farthest_from_limits`, or `manipulability` (highest first)."""
    avoid_collisions: bool = False
    """Spatial arms: only solutions where the arm touches neither itself, the table nor the
    robot's obstacles; a pose whose every solution collides is not reachable (`reason`
    `collision`)."""
    check_path: bool = False
    """With `avoid_collisions`: the straight joint-space way from `joint_positions` to each
    solution must be free too (what the loop asks before it moves the arm)."""
    trace_id: str = ""
    publish_target: bool = False
    """The loop's: pinn puts the answer's joint target on `keys.joint_targets(robot)` itself,
    before it replies, when the loop would act on it (`services.common.loop_targets`): one hop
    and one wake-up fewer than the orchestrator publishing it from the reply. Needs `trace_id`,
    `image_stamp` and a single target or pose; honoured on `keys.PINN_IK` only."""
    image_stamp: FiniteFloat = 0.0
    """With `publish_target`: the stamp of the image the request comes from (the target's
    `image_stamp`; pinn publishes no target older than one it already published)."""

    @model_validator(mode="after")
    def _tool_point(self) -> IKRequest:
        if self.tool_point_m is not None:
            if not self.poses:
                raise ValueError("tool_point_m: a point of the tool is asked for spatial poses")
            if self.aim:
                raise ValueError("tool_point_m: a tool point's position is not an aim")
            if sum(v * v for v in self.tool_point_m) > 4.0:
                raise ValueError("tool_point_m: at most 2 m from the tip")
        elif self.look_down:
            raise ValueError("look_down: a look is a point on the camera's axis: give tool_point_m")
        return self

    @model_validator(mode="after")
    def _publishable(self) -> IKRequest:
        if self.publish_target:
            if not self.trace_id:
                raise ValueError("trace_id: publish_target needs the detection's trace id")
            if not self.image_stamp > 0:
                raise ValueError("image_stamp: publish_target needs the image's stamp (> 0)")
            count = len(self.targets or self.relative_targets or self.poses or [])
            if count != 1:
                raise ValueError(
                    f"publish_target: the loop's request has one target or pose, got {count}"
                )
        return self


class IKResponse(Message):
    ok: bool = True
    error: str = ""
    model_id: str = ""
    joint_positions: list[list[float]] = []
    reachable: list[bool] = []
    position_error_m: list[float] = []
    """Error of the served (refined) answer against the (nearest reachable) target."""
    raw_position_error_m: list[float] = []
    """Error of the network's own answer before refinement."""
    orientation_error_rad: list[float] = []
    """Spatial arms: orientation error of the served answer (measured also for position-only)."""
    world_targets: list[list[float]] = []
    solutions: list[list[list[float]]] = []
    """With `IKRequest.solutions` > 1: per pose, its distinct solutions, best first (may be
    fewer than asked, or none when unreachable)."""
    solution_position_error_m: list[list[float]] = []
    solution_orientation_error_rad: list[list[float]] = []
    reason: list[str] = []
    """With several solutions or checks: per pose, '' when reachable, else why not
    (`unreachable`, `collision`, `out_of_view`: `IKRequest.look_down`)."""
    elapsed_ms: float = 0.0
    replica: str = ""
    """The instance of the pinn replica that answered."""
    published_stamp: FiniteFloat | None = None
    """With `IKRequest.publish_target`: when pinn put the joint target on the bus (its
    `JointTarget.stamp`, `time.time()`); None when it did not, `withheld` says why."""
    withheld: str = ""
    """With `IKRequest.publish_target` and no target published: why (`error`, `blocked`,
    `unreached`, `held`, `out_of_order`, `unpublished`: this pinn publishes no targets)."""
