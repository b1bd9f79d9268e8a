"""The model registry of the pinn service: list, hot deploy, plots."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from services.gateway.api.deps import Authorized, BusDep, ModelIdPath, PlotNamePath, SettingsDep
from services.gateway.api.errors import ApiError, responses
from services.gateway.api.schemas import ID_PATTERN, ModelListPublic, ModelPublic
from services.gateway.bus_query import RemoteError

router = APIRouter(prefix="/models", tags=["models"])

_MEDIA = {"png": "image/png", "svg": "image/svg+xml"}


def _public(models) -> ModelListPublic:
    return ModelListPublic(
        models=[ModelPublic.model_validate(m.model_dump()) for m in models.models],
        deployed=models.deployed,
    )


@router.get(
    "",
    response_model=ModelListPublic,
    responses=responses(502, 503),
    summary="The registry and what is deployed",
)
def list_models(bus: BusDep) -> ModelListPublic:
    return _public(bus.list_models())


@router.post(
    "/{model_id}/deploy",
    response_model=ModelListPublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 409, 422, 502, 503),
    summary="Serve this model for a robot's /infer answers and loop, without a restart; 409 if it does not fit the robot's description",
)
def deploy_model(
    model_id: ModelIdPath,
    bus: BusDep,
    settings: SettingsDep,
    robot_id: Annotated[str, Query(min_length=1, max_length=64, pattern=ID_PATTERN)] = "arm0",
) -> ModelListPublic:
    if robot_id not in settings.robots:
        raise ApiError(
            422,
            f"unknown robot_id {robot_id!r} (known: {', '.join(settings.robots)})",
            field="robot_id",
        )
    try:
        return _public(bus.deploy_model(model_id, robot_id))
    except RemoteError as exc:
        if exc.status == 404:
            raise ApiError(404, f"unknown model_id {model_id!r}", field="model_id") from exc
        raise


@router.get(
    "/{model_id}/plots/{name}",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}, "image/svg+xml": {}}, "description": "The plot"},
        **responses(404, 422, 502, 503),
    },
    summary="A plot of a model (training curves, line tracking, workspace errors)",
)
def read_model_plot(model_id: ModelIdPath, name: PlotNamePath, bus: BusDep) -> Response:
    try:
        image = bus.model_plot(model_id, name)
    except RemoteError as exc:
        if exc.status == 404:
            raise ApiError(404, f"no plot {name!r} for model {model_id!r}", field="name") from exc
        raise
    return Response(content=image, media_type=_MEDIA[name.rsplit(".", 1)[-1]])
