"""Pydantic models of every message on the bus. JSON on the wire, SI units.

Field names mirror ROS 2 messages where one fits (`sensor_msgs/JointState`). Every stream message
carries `stamp` (seconds, `time.time()` of the producer) and a `trace_id` that is carried from
the camera image to the joint target, so that each stage's latency can be measured.

Numbers are validated finite (`FiniteFloat`): a NaN that reaches the kinematics is a bug, so it is
rejected at the edge with a message that names the field.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationInfo,
    field_validator,
    model_serializer,
)


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


FiniteFloat = Annotated[float, AfterValidator(_finite)]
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


class Message(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=False)


# ---------------------------------------------------------------- robot streams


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
    """Pinhole model; the camera looks straight down at the table from `height` metres."""

    width: int = Field(gt=0, le=4096)
    height_px: int = Field(gt=0, le=4096)
    fx: FiniteFloat = Field(gt=0)
    fy: FiniteFloat = Field(gt=0)
    cx: FiniteFloat
    cy: FiniteFloat
    depth: FiniteFloat = Field(gt=0)
    """Distance from the camera to the table plane (m)."""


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
    """When the orchestrator published it."""
    trace_id: Identifier
    robot: Identifier
    position: Joints
    model_id: str = ""
    image_stamp: FiniteFloat = 0.0
    """The stamp of the image the target came from (0 for a target not from the camera)."""


# ---------------------------------------------------------------- scene (sim ground truth)


ObjectShape = Literal["sphere", "cube", "cylinder"]
"""What an object on the table is (`services.sim_robot.scene` says how each is built)."""
UnitFloat = Annotated[float, AfterValidator(_finite), Field(ge=0.0, le=1.0)]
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
Extent = Annotated[float, AfterValidator(_finite), Field(gt=0.0, le=10.0)]
"""A size in metres: positive, at most 10 m."""


def _unit_quaternion(q: list[float] | None) -> list[float] | None:
    """A quaternion (x, y, z, w) of (nearly) unit norm, normalised; None stays None."""
    if q is None:
        return q
    norm = math.sqrt(sum(v * v for v in q))
    if not 0.5 < norm < 2.0:
        raise ValueError(f"must be a unit quaternion (x, y, z, w), its norm is {norm:.3g}")
    return [v / norm for v in q]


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
        return _unit_quaternion(q)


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


# ---------------------------------------------------------------- IK


class Pose(Message):
    """A tool pose for a spatial arm (geometry_msgs/Pose): world position (m) and orientation as
    a unit quaternion (x, y, z, w). Without `orientation` only the position is solved for."""

    position: Point3
    orientation: Quaternion | None = None

    @field_validator("orientation")
    @classmethod
    def _unit(cls, q: list[float] | None) -> list[float] | None:
        return _unit_quaternion(q)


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
    model_id: Identifier | None = None
    solutions: int = Field(1, ge=1, le=16)
    """Spatial arms: up to this many distinct exact solutions per pose (`IKResponse.solutions`),
    best first by `cost`; `joint_positions` of the answer is the best."""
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
    """With several solutions: per pose, '' when reachable, else why not (`unreachable`,
    `collision`)."""
    elapsed_ms: float = 0.0
    replica: str = ""
    """The instance of the pinn replica that answered."""


# ---------------------------------------------------------------- training jobs and models


class Planar2RSpec(Message):
    kind: Literal["planar2r"] = "planar2r"
    link_lengths: Annotated[
        list[Annotated[FiniteFloat, Field(gt=0.01, le=10.0)]], Field(min_length=2, max_length=2)
    ] = [0.5, 0.4]


class UrdfSpec(Message):
    """A spatial arm: one PyBullet ships (`name`), or a user's from its URDF text (`urdf`, with
    `tip_link`: default the chain's single leaf); the PINN learns full-pose IK (or position only).
    A model trained for it fits every robot whose chain is the same (`services.common.robots`).
    Empty `urdf` and `tip_link` are left out when it is written (a bundled arm's spec reads as
    it did before user arms)."""

    kind: Literal["urdf"] = "urdf"
    urdf: str = Field("", max_length=MAX_URDF_CHARS)
    name: str = Field("kuka_iiwa", min_length=1, max_length=128)
    """A bundled arm's name; with `urdf`, a label (the robot's arm key or the file's name)."""
    tip_link: str = Field("", max_length=256)
    position_only: bool = False

    @field_validator("name")
    @classmethod
    def _named_or_given(cls, name: str, info) -> str:
        if not info.data.get("urdf") and name not in BUNDLED_SPATIAL:
            raise ValueError(
                f"{name!r} is not an arm PyBullet ships ({', '.join(BUNDLED_SPATIAL)}); "
                "a user's arm comes with its URDF text in `urdf`"
            )
        return name

    @model_serializer(mode="wrap")
    def _without_empty_urdf(self, handler):
        data = handler(self)
        for key in ("urdf", "tip_link"):
            if isinstance(data, dict) and not data.get(key):
                data.pop(key, None)
        return data


def robot_kind(value: object) -> str:
    # A spec without `kind` is the planar arm (the only kind before spatial arms came).
    if isinstance(value, dict):
        return value.get("kind", "planar2r")
    return getattr(value, "kind", "planar2r")


RobotSpec = Annotated[
    Annotated[Planar2RSpec, Tag("planar2r")] | Annotated[UrdfSpec, Tag("urdf")],
    Discriminator(robot_kind),
]
ROBOT_SPEC = TypeAdapter(RobotSpec)


class SpatialTraining(Message):
    """Network and schedule of a spatial PINN (`services.pinn.spatial.SpatialTrainConfig`); used
    when `robot.kind` is `urdf`, where `dataset`, `epochs`, `hidden` and `layers` do not apply."""

    hidden: int = Field(default=256, ge=8, le=1024)
    layers: int = Field(default=3, ge=1, le=8)
    heads: int = Field(default=8, ge=1, le=32)
    steps: int = Field(default=5000, ge=1, le=200_000)
    batch: int = Field(default=1024, ge=16, le=16_384)
    learning_rate: FiniteFloat = Field(default=4e-3, gt=0, le=1)
    time_budget_s: FiniteFloat | None = Field(default=None, gt=0, le=86_400)
    """Stop after this long (the learning-rate schedule shortened to fit)."""


class LineDataset(Message):
    kind: Literal["line"] = "line"
    slope: FiniteFloat = Field(default=0.5, ge=-100, le=100)
    intercept: FiniteFloat = Field(default=0.2, ge=-100, le=100)
    x_min: FiniteFloat = Field(default=-0.3, ge=-100, le=100)
    x_max: FiniteFloat = Field(default=0.6, ge=-100, le=100)
    n_train: int = Field(default=30, ge=2, le=100_000)
    n_eval: int = Field(default=100, ge=2, le=100_000)
    train_fraction: FiniteFloat = Field(default=0.6, gt=0, le=1)
    """The first part of the line (by x) that carries labels; the rest is the untrained part."""
    n_collocation: int = Field(default=128, ge=0, le=1_000_000)
    """Unlabelled points for the physics loss, drawn along and around the whole line (a band of
    ±`collocation_band` m across it, 5 % beyond each end), never at the evaluation points."""
    collocation_band: FiniteFloat = Field(default=0.02, ge=0, le=10)


class WorkspaceDataset(Message):
    kind: Literal["workspace"] = "workspace"
    n_train: int = Field(default=20_000, ge=2, le=1_000_000)
    n_eval: int = Field(default=2_000, ge=2, le=100_000)
    n_collocation: int = Field(default=0, ge=0, le=1_000_000)
    """Extra unlabelled targets for the physics loss, drawn like the training targets."""


class TrainConfig(Message):
    robot: RobotSpec = Planar2RSpec()
    dataset: Annotated[LineDataset | WorkspaceDataset, Field(discriminator="kind")] = (
        WorkspaceDataset()
    )
    physics_weight: FiniteFloat = Field(default=0.6, ge=0, le=1000)
    epochs: int = Field(default=2_000, ge=1, le=100_000)
    learning_rate: FiniteFloat = Field(default=3e-3, gt=0, le=1)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    hidden: int = Field(default=32, ge=4, le=1024)
    """Width of each hidden layer: 2 × 32 serves a 65,536 batch at ≥ 1 M/s here (3 × 64: 0.6 M/s)."""
    layers: int = Field(default=2, ge=1, le=8)
    spatial: SpatialTraining = SpatialTraining()


class LocatorTrainConfig(Message):
    """A CNN object locator to train (`POST /train` with `locator`, `python -m services.perception
    train`): render a set of `n_images` (or reuse the cached one), train for `seconds`, set the
    presence threshold on held-out images of each scene kind, store it under `<data_dir>/locators/`."""

    kind: Literal["cnn"] = "cnn"
    target_shape: ObjectShape = "sphere"
    scenario: Literal["mixed", "objects"] = "mixed"
    """`mixed`: every variety (light, textures, distractors); `objects`: the plain table and light
    with distractors (quick)."""
    n_images: int = Field(24_000, ge=64, le=50_000)
    """At most 50 000 (2.5 GB of images in memory)."""
    seed: int = Field(0, ge=0, le=2**31 - 1)
    seconds: FiniteFloat = Field(540.0, gt=0, le=3600)
    """The training's wall-clock budget (rendering and calibration come on top)."""
    epochs: int = Field(40, ge=1, le=10_000)
    batch: int = Field(32, ge=4, le=512)
    n_calibration: int = Field(400, ge=20, le=5_000)
    """Held-out images per scene kind that set the presence threshold."""
    n_check: int = Field(1_000, ge=20, le=20_000)
    """Held-out images of the training's scenario that the stored metrics come from."""


class JobSubmit(Message):
    job_id: Identifier
    robot_id: Identifier = "arm0"
    config: TrainConfig
    deploy: bool = False
    locator: LocatorTrainConfig | None = None
    """A CNN locator job instead of a PINN one (`config` is then unused); `deploy` makes it the
    current locator, which every perception with `locator=cnn` then serves."""


class LocatorNotice(Message):
    """pinn → every perception: a trained locator was made current (`<data_dir>/locators/`)."""

    locator_id: Identifier
    job_id: str = ""


class LocatorState(Message):
    """perception's `locator` queryable: what it finds objects with."""

    robot: Identifier
    kind: Literal["blob", "cnn"]
    locator_id: str | None = None
    threshold: float | None = None
    reloads: int = 0
    """Locators taken up since start (notices)."""


JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]


class JobProgress(Message):
    job_id: Identifier
    status: JobStatus
    progress: FiniteFloat = 0.0
    epoch: int = 0
    loss: float | None = None
    metrics: dict[str, float] = {}
    model_id: str | None = None
    error: str | None = None
    plots: list[str] = []
    """File names of the job's plots, in the model's folder."""
    stamp: FiniteFloat = 0.0


class JobQuery(Message):
    job_id: Identifier


class DeployRequest(Message):
    model_id: Identifier
    robot_id: Identifier = "arm0"


class DeploymentNotice(Message):
    """A pinn replica deployed `model_id` for `robot_id` (in the shared registry): every other
    replica serves it from now on."""

    robot_id: Identifier
    model_id: Identifier
    replica: str = ""


class ModelInfo(Message):
    model_id: str
    robot: RobotSpec
    config: dict = {}
    metrics: dict[str, float] = {}
    created: float = 0.0
    deployed: bool = False


class ModelList(Message):
    models: list[ModelInfo] = []
    deployed: dict[str, str] = {}
    """robot id → model id."""


# ---------------------------------------------------------------- service stats


class ServiceStats(Message):
    service: str
    instance: str
    stamp: FiniteFloat
    dropped: dict[str, int] = {}
    """Messages dropped as malformed, by key kind."""
    counters: dict[str, int] = {}
    latency_ms: dict[str, list[float]] = {}
    """Recent per-stage latency samples (ms), newest last, bounded."""


# ---------------------------------------------------------------- the loop, as the gateway reads it


class StageLatency(Message):
    p50: float
    p99: float
    count: int
    """Samples in the window (all the tracker keeps when no window was asked for)."""


class LoopLatencyQuery(Message):
    window_s: FiniteFloat | None = Field(None, gt=0, le=3600)
    """Only the samples of the last `window_s` seconds; None: every sample the loop keeps."""


class LoopLatency(Message):
    """`loop/latency` answer: the loop's per-stage latency (ms) for one robot."""

    robot: Identifier
    stamp: FiniteFloat
    window_s: float | None = None
    stages: dict[str, StageLatency] = {}


class GoalStatus(Message):
    """The object the loop goes for (world, m)."""

    position: Point2
    status: Literal["approaching", "holding", "done"]
    """Holding: within the reach tolerance, for less than the hold time so far; done: held, and
    still the goal because no other object is in view."""
    since: FiniteFloat
    requested: bool = False
    """Chosen through `loop/goal` (`POST /robots/{id}/goal`) rather than nearest first."""
    object_id: Identifier | None = None


class GoalRequest(Message):
    """`loop/goal` query: go for the object at `position` next; no position: back to nearest first."""

    position: Point2 | None = None
    object_id: Identifier | None = None


class LoopState(Message):
    """`loop/state` answer (and `loop/goal`'s): what the loop last saw and did for one robot."""

    robot: Identifier
    stamp: FiniteFloat
    last_detection: Detection | None = None
    last_target: JointTarget | None = None
    last_world_target: Point2 | None = None
    outcomes: dict[str, int] = {}
    """How many detections ended in each `Outcome` (published, no_object, stale, ...)."""
    goal: GoalStatus | None = None
    done: list[Point2] = []
    """Where the loop has reached and held an object (forgotten once the camera sees it gone)."""
    unreachable: list[Point2] = []
    """Objects the IK called unreachable, skipped."""
    blocked: list[Point2] = []
    """Of `unreachable`, those where every solution or the way there collides."""
    reached: int = 0
    skipped: int = 0
    ik_replica: str | None = None
    """The pinn replica the loop asks for this robot's IK (None: the shared key)."""
    held_by: str | None = None
    """Who drives the robot in the loop's stead (`ros_trajectory`: a ROS 2 trajectory goal,
    `keys.held_by`); meanwhile the loop skips its detections (outcome `held`). None: the loop."""


# ---------------------------------------------------------------- robot descriptions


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
    object_reach_m: list[FiniteFloat] = []
    """Spatial arms: [nearest, farthest] distance from the base where objects may be placed (m)."""


class SceneEvent(Message):
    """`scene_events` publication: the world model says an object was placed or taken away, so
    that the loop forgets it had reached something there (its camera cannot tell a new object
    placed where an old one stood from the old one)."""

    stamp: FiniteFloat
    robot: Identifier
    event: Literal["placed", "removed"]
    object_id: Identifier
    position: Point2
