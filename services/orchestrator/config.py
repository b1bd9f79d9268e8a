"""Settings of the orchestrator, the control loop (env prefix `PINNBOT_ORCHESTRATOR_`)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from services.common.settings import ServiceSettings, split_commas


class OrchestratorSettings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix="PINNBOT_ORCHESTRATOR_", extra="ignore", populate_by_name=True
    )

    robots: Annotated[list[str], NoDecode] = Field(default_factory=lambda: ["arm0"])
    """The robots whose detections the loop turns into joint targets (comma-separated in env)."""
    ik_timeout_s: float = Field(0.25, gt=0, le=30)
    """How long the loop waits for the pinn service's IK answer before skipping the detection."""
    stale_detection_s: float = Field(0.5, gt=0, le=60)
    """A detection whose image is older than this is not acted on: the arm has moved since."""
    spatial_camera_height_m: float = Field(0.35, gt=0.05, le=1.5)
    """Spatial arms: how high above an object the loop puts the camera eye (looking down)."""
    reach_tolerance_m: float = Field(0.002, gt=0, le=0.1)
    """An object counts as reached once the camera's view centre stays this close to it ..."""
    hold_s: float = Field(0.25, ge=0, le=60)
    """... for this long; then the loop goes for the next object (nearest first)."""
    goal_gate_m: float = Field(0.015, gt=0, le=0.5)
    """A detection within this of the goal is the goal from frame to frame (objects closer are one)."""
    avoid_collisions: bool = True
    """In a cell with obstacles, ask for solutions that touch nothing and whose straight
    joint-space way there is free; false: ignore the cell's obstacles (the baseline
    `bench.loop_obstacles --baseline` compares against)."""

    suspect_after_s: float = Field(0.02, gt=0, le=1.0)
    """With several pinn replicas: a home replica that has left a query unanswered this long is
    passed over for the robot's next choice until it answers (a dead one is seen gone only once
    its link is seen closed; a frame's answer is due within milliseconds)."""
    direct_targets: bool = True
    """Ask pinn to publish each joint target itself, before its reply (one hop and one wake-up
    fewer between the image and the arm's target); false: the orchestrator publishes it from
    the reply (the A/B `bench.loop` compares)."""

    _split_list = field_validator("robots", mode="before")(split_commas)
