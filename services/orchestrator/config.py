"""Settings of the orchestrator (env prefix `PINNBOT_ORCHESTRATOR_`).

The gateway fields live here too, so that one settings object configures the whole process.
`api_token` and `data_dir` also read the names shared with the other services
(`PINNBOT_API_TOKEN`, `PINNBOT_DATA_DIR`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, Field, SecretStr, field_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from services.common.settings import ServiceSettings


def _alias(name: str, *shared: str) -> AliasChoices:
    return AliasChoices(name, f"PINNBOT_ORCHESTRATOR_{name.upper()}", *shared)


class OrchestratorSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PINNBOT_ORCHESTRATOR_", extra="ignore", populate_by_name=True)

    # ---------------------------------------------------------------- the loop
    robots: Annotated[list[str], NoDecode] = Field(default_factory=lambda: ["arm0"], validation_alias=_alias("robots"))
    """The robots whose detections the loop turns into joint targets (comma-separated in env)."""
    link_lengths: Annotated[list[float], NoDecode] = Field(
        default_factory=lambda: [0.5, 0.4], validation_alias=_alias("link_lengths")
    )
    """Geometry of the robots' arm, for the camera → world conversion (eq. 9–10)."""
    ik_timeout_s: float = Field(0.25, gt=0, le=30, validation_alias=_alias("ik_timeout_s"))
    """How long the loop waits for the pinn service's IK answer before skipping the detection."""
    stale_detection_s: float = Field(0.5, gt=0, le=60, validation_alias=_alias("stale_detection_s"))
    """A detection whose image is older than this is not acted on: the arm has moved since."""
    spatial_camera_height_m: float = Field(0.35, gt=0.05, le=1.5, validation_alias=_alias("spatial_camera_height_m"))
    """Spatial arms: how high above an object the loop puts the camera eye (looking down)."""

    # ---------------------------------------------------------------- the gateway
    http_host: str = Field("127.0.0.1", validation_alias=_alias("http_host"))
    http_port: int = Field(8080, ge=0, le=65535, validation_alias=_alias("http_port"))
    api_token: SecretStr | None = Field(None, validation_alias=_alias("api_token", "PINNBOT_API_TOKEN"))
    max_body_bytes: int = Field(4 * 1024 * 1024, gt=0, validation_alias=_alias("max_body_bytes"))
    data_dir: Path = Field(Path("out/data"), validation_alias=_alias("data_dir", "PINNBOT_DATA_DIR"))
    # Gateway limits and timeouts (H4; read by services/orchestrator/api).
    max_epochs: int = Field(100_000, ge=1, le=100_000, validation_alias=_alias("max_epochs"))
    """`POST /train` refuses more epochs than this (the schemathesis run sets 5)."""
    max_train_points: int = Field(2_000_000, ge=4, le=3_000_000, validation_alias=_alias("max_train_points"))
    """`POST /train` refuses a dataset whose n_train + n_eval + n_collocation exceeds this."""
    infer_timeout_s: float = Field(5.0, gt=0, le=120, validation_alias=_alias("infer_timeout_s"))
    """How long `POST /infer` waits for the pinn service (plus 50 µs per batch target)."""
    gateway_timeout_s: float = Field(3.0, gt=0, le=60, validation_alias=_alias("gateway_timeout_s"))
    """How long the gateway waits for the pinn and sim services on jobs, models and the scene."""
    job_grace_s: float = Field(30.0, ge=0, le=3600, validation_alias=_alias("job_grace_s"))
    """A job is failed once the pinn service has been unreachable this long."""
    job_poll_s: float = Field(2.0, gt=0, le=600, validation_alias=_alias("job_poll_s"))
    """How often the gateway asks pinn about unfinished jobs (catches vanished workers, lost updates)."""
    ready_debounce_s: float = Field(3.0, ge=0, le=60, validation_alias=_alias("ready_debounce_s"))
    """A liveliness token gone for less than this still counts as present for /readyz."""

    @field_validator("robots", "link_lengths", mode="before")
    @classmethod
    def _split_list(cls, value: object) -> object:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @field_validator("link_lengths")
    @classmethod
    def _two_links(cls, value: list[float]) -> list[float]:
        if len(value) != 2 or not all(v > 0 for v in value):
            raise ValueError("link_lengths must be two positive lengths (m)")
        return value
