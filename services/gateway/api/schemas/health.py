"""Bodies of health, readiness and errors."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"


class ReadinessPublic(BaseModel):
    ready: bool
    missing: list[str] = Field(
        description="What keeps the stack from being ready; empty when ready"
    )
    services: dict[str, bool] = {}
    degraded: list[str] = Field(
        [], description="What the stack runs short of while ready (a pinn replica gone)"
    )
    replicas: dict[str, list[str]] = Field(
        {}, description="service → the instances alive (pinn's replicas)"
    )


class ErrorPublic(BaseModel):
    detail: str | list[dict]
    field: str | None = None
    message: str | None = None
