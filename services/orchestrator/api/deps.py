"""Dependencies of the routes, as `Annotated` aliases: the gateway, the job store, the loop, the
API options, the bearer-token check of mutating routes and validated path ids."""

from __future__ import annotations

import hmac
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.orchestrator.api.errors import ApiError
from services.orchestrator.api.schemas import ID_PATTERN, PLOT_NAME_PATTERN
from services.orchestrator.gateway import Gateway
from services.orchestrator.jobstore import JobStore


@dataclass
class ApiOptions:
    """What the routes need from the settings (read once, in `create_app`)."""

    robots: tuple[str, ...] = ("arm0",)
    api_token: str | None = None
    max_body_bytes: int = 4 * 1024 * 1024
    max_epochs: int = 100_000
    max_train_points: int = 2_000_000
    extra: dict[str, Any] = field(default_factory=dict)


def get_gateway(request: Request) -> Gateway:
    return request.app.state.gateway


def get_store(request: Request) -> JobStore:
    return request.app.state.store


def get_options(request: Request) -> ApiOptions:
    return request.app.state.options


def get_loop(request: Request) -> Any:
    """H3's control loop (`last_detection(robot)`, `latency_summary()`), or None without one."""
    return request.app.state.loop


GatewayDep = Annotated[Gateway, Depends(get_gateway)]
StoreDep = Annotated[JobStore, Depends(get_store)]
OptionsDep = Annotated[ApiOptions, Depends(get_options)]
LoopDep = Annotated[Any, Depends(get_loop)]

_bearer = HTTPBearer(auto_error=False, description="Required on POST and DELETE routes when PINNBOT_API_TOKEN is set")


def require_token(
    options: OptionsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """With a token configured, the request must carry `Authorization: Bearer <token>`."""
    if not options.api_token:
        return
    given = credentials.credentials if credentials is not None and credentials.scheme.lower() == "bearer" else ""
    if not hmac.compare_digest(given.encode(), options.api_token.encode()):
        raise ApiError(
            401,
            "missing or wrong bearer token (Authorization: Bearer <PINNBOT_API_TOKEN>)",
            field="authorization",
            headers={"WWW-Authenticate": "Bearer"},
        )


Authorized = Depends(require_token)
"""Put in a mutating route's `dependencies=[...]`."""

JobIdPath = Annotated[str, Path(min_length=1, max_length=64, pattern=ID_PATTERN, description="A job id from POST /train")]
ModelIdPath = Annotated[str, Path(min_length=1, max_length=64, pattern=ID_PATTERN, description="A model id from GET /models")]
ObjectIdPath = Annotated[str, Path(min_length=1, max_length=64, pattern=ID_PATTERN)]
PlotNamePath = Annotated[str, Path(min_length=5, max_length=68, pattern=PLOT_NAME_PATTERN, description="e.g. loss.png")]
RobotIdPath = Annotated[
    str,
    Path(min_length=1, max_length=64, pattern=ID_PATTERN, description="e.g. arm0",
         openapi_examples={"default robot": {"value": "arm0"}}),
]


def known_robot(robot_id: RobotIdPath, options: OptionsDep) -> str:
    if robot_id not in options.robots:
        raise ApiError(404, f"unknown robot_id {robot_id!r} (known: {', '.join(options.robots)})", field="robot_id")
    return robot_id


KnownRobot = Annotated[str, Depends(known_robot)]
