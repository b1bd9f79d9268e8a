"""Settings of the perception service (env prefix `PINNBOT_PERCEPTION_`)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.common.messages import Identifier
from services.common.settings import ServiceSettings
from services.perception.locator import ColourRange

HueRange = Annotated[list[Annotated[int, Field(ge=0, le=179)]], Field(min_length=2, max_length=2)]


class PerceptionSettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="PINNBOT_PERCEPTION_", extra="ignore", populate_by_name=True)

    robot_id: Identifier = "arm0"
    hue_ranges: Annotated[list[HueRange], Field(min_length=1, max_length=8)] = [[0, 10], [170, 179]]
    """OpenCV hue bounds (0..179) of the object colour, JSON in the environment; red wraps, so two."""
    saturation_min: int = Field(120, ge=0, le=255)
    value_min: int = Field(60, ge=0, le=255)
    min_area_px: float = Field(4.0, ge=1, le=1e7)
    """Blobs smaller than this (pixels) are noise, not objects."""

    @field_validator("hue_ranges")
    @classmethod
    def _ordered(cls, value: list[list[int]]) -> list[list[int]]:
        for i, (lo, hi) in enumerate(value):
            if lo > hi:
                raise ValueError(f"hue_ranges[{i}]: low {lo} is above high {hi}")
        return value

    def colour_range(self) -> ColourRange:
        return ColourRange(
            hue_ranges=tuple((lo, hi) for lo, hi in self.hue_ranges),
            saturation_min=self.saturation_min,
            value_min=self.value_min,
        )
