"""Settings of the orchestrator, the control loop (env prefix `PINNBOT_ORCHESTRATOR_`)."""

from __future__ import annotations

from typing import Annotated

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from services.common.settings import ServiceSettings, env_alias, split_commas


def _alias(name: str) -> AliasChoices:
    return env_alias("PINNBOT_ORCHESTRATOR_", name)


class OrchestratorSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PINNBOT_ORCHESTRATOR_", extra="ignore", populate_by_name=True)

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

    _split_list = field_validator("robots", "link_lengths", mode="before")(split_commas)

    @field_validator("link_lengths")
    @classmethod
    def _two_links(cls, value: list[float]) -> list[float]:
        if len(value) != 2 or not all(v > 0 for v in value):
            raise ValueError("link_lengths must be two positive lengths (m)")
        return value
