"""Bodies of the model routes."""

from __future__ import annotations

from pydantic import BaseModel, Field

from services.common.messages import ModelInfo


class ModelPublic(ModelInfo):
    """A registry entry as the gateway shows it: the bus message as it is."""


class ModelListPublic(BaseModel):
    models: list[ModelPublic]
    deployed: dict[str, str] = Field(
        default={}, description="robot id → the model that serves /infer and the loop"
    )
