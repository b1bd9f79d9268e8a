"""Settings of the pinn service (env prefix `PINNBOT_PINN_`; `data_dir` also `PINNBOT_DATA_DIR`)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field
from pydantic_settings import SettingsConfigDict

from services.common.messages import ArmName
from services.common.settings import ServiceSettings, env_alias


def _alias(name: str, *shared: str) -> AliasChoices:
    return env_alias("PINNBOT_PINN_", name, *shared)


class PinnSettings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix="PINNBOT_PINN_", extra="ignore", populate_by_name=True
    )

    data_dir: Path = Field(
        Path("out/data"), validation_alias=_alias("data_dir", "PINNBOT_DATA_DIR")
    )
    """The model registry lives in `<data_dir>/models/`."""

    default_robot: str = Field("arm0")
    arm: ArmName = Field("planar2r", validation_alias=_alias("arm", "PINNBOT_ARM"))
    """The default robot's arm (shared with sim_robot as `PINNBOT_ARM`): what the bootstrap model
    is trained for."""
    ros2_compute_ik_host: Literal["bridge", "pinn"] = Field(
        "bridge",
        validation_alias=_alias("ros2_compute_ik_host", "PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST"),
    )
    """The ROS 2 bridge's `compute_ik_host`, read here too: `pinn` makes the replica holding
    the bootstrap lease serve `/compute_ik` itself (`services.pinn.ros_compute_ik`, one hop
    fewer than through the bridge), with the bridge's ROS names (`PINNBOT_ROS2_BRIDGE_*`)."""
    bootstrap: bool = Field(True)
    """Train and deploy a default model for `default_robot` when none is deployed at start."""
    bootstrap_epochs: int = Field(100, ge=1, le=100_000)
    bootstrap_n_train: int = Field(1000, ge=2, le=1_000_000)
    """The default model is small and quick: the hybrid solver refines its answers anyway."""
    bootstrap_spatial_s: float = Field(60.0, gt=0, le=3600)
    """Training time of a spatial arm's default model (its answers are refined by DLS anyway)."""
    bootstrap_polish: str = Field("lbfgs", pattern="^(auto|lm|lbfgs|none)$")
    fleet_poll_s: float = Field(2.0, gt=0, le=600)
    """How often pinn asks the sim_robots for their descriptions (deploy checks, per-robot bootstrap)."""

    inference_threads: int = Field(1, ge=1, le=64)
    """torch intra-op threads for IK answers (2 cores shared by five processes)."""
    train_threads: int = Field(1, ge=1, le=64)
    train_nice: int = Field(10, ge=0, le=19)
    """Niceness of the training worker, so that the real-time loop keeps its core while a job runs."""
    cancel_grace_s: float = Field(3.0, gt=0, le=60)
    """How long a cancelled worker may take to stop between epochs before it is killed."""
    max_jobs_kept: int = Field(1000, ge=1)
    """Finished jobs remembered for `status`/`list`; the oldest finished are forgotten first."""
    inline_api_bytes: int = Field(0, ge=0, le=65_536)
    """`ik_api` requests (JSON) up to this size are answered on the Zenoh thread that received
    them, as the loop's are; bigger ones and binary batches on the API thread. 0 (the default):
    every request on the API thread. Off by default: answered inline, a planar request's joints
    differed in the last bits from the same request's on the API thread (the JSON and Arrow
    paths then no longer agree bit for bit; cause not found), and no gain was measurable here."""
    rehearse_loop: bool = Field(True)
    """On each detection of a robot the loop is asking about, rehearse its last loop query (the
    IK query follows the detection within a millisecond and meets warm caches:
    `services.pinn.warm`, where the gain is measured)."""
    rehearse_max_solve_ms: float = Field(0.5, gt=0, le=100)
    """Loop requests whose solve took longer than this are not rehearsed."""
    path_clearance_m: float = Field(0.01, ge=0, le=0.2)
    """With `check_path` (the loop's guarded requests): how far the straight joint-space way to a
    solution stays from the table and the cell's obstacles. The arm's controller follows that way
    only approximately; `avoid_collisions` alone keeps no clearance (a solution is free or not)."""
