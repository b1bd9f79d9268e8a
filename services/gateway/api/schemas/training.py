"""Bodies of the training routes (`POST /train`, the jobs)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

from services.common.messages import (
    LineDataset,
    LocatorTrainConfig,
    Planar2RSpec,
    Pose,
    SpatialTraining,
    TrainConfig,
    UrdfSpec,
    WorkspaceDataset,
    robot_kind,
)
from services.gateway.api.schemas.common import Id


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
