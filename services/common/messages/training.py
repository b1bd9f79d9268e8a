"""Training jobs and models: what a model is for (robot specs), training configs, jobs,
deployments, locators."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Discriminator, Field, Tag, TypeAdapter, field_validator, model_serializer

from services.common.messages.base import (
    BUNDLED_SPATIAL,
    MAX_URDF_CHARS,
    FiniteFloat,
    Identifier,
    Message,
)
from services.common.messages.scene import ObjectShape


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
