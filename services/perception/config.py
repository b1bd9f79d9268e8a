"""Settings of the perception service (env prefix `PINNBOT_PERCEPTION_`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from services.common.messages import Identifier, ObjectShape
from services.common.settings import ServiceSettings, env_alias
from services.perception.locator import ColourRange

HueRange = Annotated[list[Annotated[int, Field(ge=0, le=179)]], Field(min_length=2, max_length=2)]


class PerceptionSettings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix="PINNBOT_PERCEPTION_", extra="ignore", populate_by_name=True
    )

    robot_id: Identifier = "arm0"
    locator: Literal["blob", "cnn"] = "blob"
    """`blob`: the colour threshold below; `cnn`: the learned locator stored under
    `<data_dir>/locators/` (`python -m services.perception train` makes it)."""
    target_shape: ObjectShape = "sphere"
    """The shape the CNN is trained to find (the other shapes are distractors)."""
    data_dir: Path = Field(
        Path("out/data"),
        validation_alias=env_alias("PINNBOT_PERCEPTION_", "data_dir", "PINNBOT_DATA_DIR"),
    )
    """Where the stored locators are (`<data_dir>/locators/`), as the PINN models are."""
    locator_dir: Path | None = None
    """Another folder of stored locators than `<data_dir>/locators/` (e.g. a trained one shared by
    stacks with their own data dirs: tests, benchmarks)."""
    cnn_threshold: float | None = Field(None, gt=0, lt=1)
    """The CNN's presence score at which it reports the target; unset: the stored locator's own
    (set by the training on held-out images of each scene kind, for at most 0.5 % false
    reports in each)."""
    cnn_runtime: Literal["onnxruntime", "torch"] = "onnxruntime"
    """onnxruntime ran the network 2-3× faster than torch on this CPU (bench.perception)."""
    object_radius_m: float = Field(0.02, gt=0.002, le=0.2)
    """The objects' radius (sim_robot's `object_radius_m`): the CNN's nominal area and partial flag,
    and the blob locator's largest object (a blob above `locator.OVERSIZE_AREA` times its area
    seen from the camera's depth is not one, e.g. a link of the arm in the object's colour)."""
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

    def locators(self) -> Path:
        """The folder the CNN locators are stored in."""
        return self.locator_dir if self.locator_dir is not None else self.data_dir / "locators"
