"""Dependencies of the routes, as `Annotated` aliases: the bus client, the job store, the
gateway's settings, the bearer-token check of mutating routes and validated path ids."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.gateway.api.errors import ApiError
from services.gateway.api.schemas import ID_PATTERN, PLOT_NAME_PATTERN
from services.gateway.bus_client import BusClient
from services.gateway.config import GatewaySettings
from services.gateway.jobstore import JobStore


# `async def`, though they only read app.state: FastAPI runs a plain `def` dependency in its
# thread pool, a hand-off and a wake-up each way per dependency and request.
async def get_bus(request: Request) -> BusClient:
    return request.app.state.bus


async def get_store(request: Request) -> JobStore:
    return request.app.state.store


async def get_settings(request: Request) -> GatewaySettings:
    return request.app.state.settings


BusDep = Annotated[BusClient, Depends(get_bus)]
StoreDep = Annotated[JobStore, Depends(get_store)]
SettingsDep = Annotated[GatewaySettings, Depends(get_settings)]

_bearer = HTTPBearer(
    auto_error=False, description="Required on POST and DELETE routes when PINNBOT_API_TOKEN is set"
)


async def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """With a token configured, the request must carry `Authorization: Bearer <token>`."""
    token = settings.token
    if not token:
        return
    given = (
        credentials.credentials
        if credentials is not None and credentials.scheme.lower() == "bearer"
        else ""
    )
    if not hmac.compare_digest(given.encode(), token.encode()):
        raise ApiError(
            401,
            "missing or wrong bearer token (Authorization: Bearer <PINNBOT_API_TOKEN>)",
            field="authorization",
            headers={"WWW-Authenticate": "Bearer"},
        )


Authorized = Depends(require_token)
"""Put in a mutating route's `dependencies=[...]`."""

JobIdPath = Annotated[
    str,
    Path(min_length=1, max_length=64, pattern=ID_PATTERN, description="A job id from POST /train"),
]
ModelIdPath = Annotated[
    str,
    Path(
        min_length=1, max_length=64, pattern=ID_PATTERN, description="A model id from GET /models"
    ),
]
ObjectIdPath = Annotated[str, Path(min_length=1, max_length=64, pattern=ID_PATTERN)]
PlotNamePath = Annotated[
    str, Path(min_length=5, max_length=68, pattern=PLOT_NAME_PATTERN, description="e.g. loss.png")
]
RobotIdPath = Annotated[
    str,
    Path(
        min_length=1,
        max_length=64,
        pattern=ID_PATTERN,
        description="e.g. arm0",
        openapi_examples={"default robot": {"value": "arm0"}},
    ),
]


def known_robot(robot_id: RobotIdPath, settings: SettingsDep, bus: BusDep) -> str:
    # A robot beyond PINNBOT_GATEWAY_ROBOTS is known once its sim_robot describes itself.
    if robot_id not in settings.robots and bus.description(robot_id) is None:
        raise ApiError(
            404,
            f"unknown robot_id {robot_id!r} (known: {', '.join(settings.robots)})",
            field="robot_id",
        )
    return robot_id


KnownRobot = Annotated[str, Depends(known_robot)]
