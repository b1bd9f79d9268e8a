"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from services.gateway.api.deps import BusDep
from services.gateway.api.schemas import HealthPublic, ReadinessPublic

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthPublic, summary="200 while the process lives")
async def read_health() -> HealthPublic:
    return HealthPublic()


@router.get(
    "/readyz",
    response_model=ReadinessPublic,
    responses={
        503: {"model": ReadinessPublic, "description": "Not ready; `missing` names what is missing"}
    },
    summary="200 when Zenoh is connected, every service is alive and a model is deployed",
)
def read_readiness(bus: BusDep) -> JSONResponse:
    missing = bus.readiness()
    body = ReadinessPublic(
        ready=not missing,
        missing=missing,
        services=bus.services_alive(),
        degraded=bus.degraded(),
        replicas={"pinn": bus.pinn_replicas()},
    )
    return JSONResponse(status_code=200 if not missing else 503, content=body.model_dump())
