"""Inverse kinematics over HTTP: one target or a batch, answered by the pinn service.

A JSON body (the default) is an `InferRequest`. A body of `Content-Type:
application/vnd.apache.arrow.stream` is a binary batch of up to 1,048,576 rows
(`services.gateway.arrow_ik`: the columns, the query parameters, the answer's columns), taken by a
route of its own on the same path (`_ArrowRoute` matches only that content type), sent to pinn
as raw arrays (`services.common.ik_wire`) in chunks over the live replicas
(`BusClient.ik_batch`) and answered in Arrow (or JSON with `Accept: application/json`). A JSON
batch asked with `Accept: application/vnd.apache.arrow.stream` is answered in Arrow too.

The JSON route is `async def`: a request of up to `INLINE_ROWS` targets (one target, the common
case) is asked, awaited and answered on the event loop (`BusClient.ik_async`), with no thread of
the pool in between and no response model validated again (the answer was validated as pinn's
`IKResponse`). Measured, an old and a new gateway on one stack taking turns every 100 calls: a
single target's p50 1.90 → 1.47 ms at load 2 (2.4 → 1.7 ms at load 5), the gateway's CPU 0.95 →
0.60 ms a call. Larger JSON batches are encoded, sent and decoded on the pool, so that the loop
keeps serving other requests meanwhile.
"""

from __future__ import annotations

import re
import time
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Depends, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from starlette.routing import Match
from starlette.types import Scope

from services.common.ik_wire import IKBatchAnswer
from services.common.messages import IKRequest, IKResponse
from services.gateway import arrow_ik
from services.gateway.api.deps import Authorized, BusDep, SettingsDep
from services.gateway.api.errors import ApiError, field_error, responses
from services.gateway.api.schemas import InferBatchResponse, InferRequest, InferResponse
from services.gateway.bus_client import BusClient
from services.gateway.config import GatewaySettings
from services.gateway.ik_client import IKRefused


class _ArrowRoute(APIRoute):
    """Matches only a request whose body is an Arrow IPC stream: any other falls through to the
    JSON route of the same path."""

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        match, child = super().matches(scope)
        if match is Match.FULL:
            content_type = next(
                (v.decode("latin-1") for k, v in scope.get("headers", ()) if k == b"content-type"),
                None,
            )
            if not arrow_ik.is_arrow(content_type):
                return Match.NONE, {}
        return match, child


router = APIRouter(prefix="/infer", tags=["infer"])

_ARROW_CONTENT = {arrow_ik.ARROW_STREAM: {"schema": {"type": "string", "format": "binary"}}}
_ARROW_DOC = {
    "requestBody": {"content": _ARROW_CONTENT},
    "responses": {
        "200": {
            "content": {
                arrow_ik.ARROW_STREAM: {
                    "schema": {"type": "string", "format": "binary"},
                }
            },
            "description": "JSON; an Arrow IPC stream (columns q0.., reachable, "
            "position_error_m, orientation_error_rad) for an Arrow body or "
            "`Accept: application/vnd.apache.arrow.stream`",
        }
    },
}

_FIELD_PREFIX = re.compile(r"^([A-Za-z_][A-Za-z0-9_.\[\]]*):\s")


def _reject(error: str) -> ApiError:
    """An IK answer with `ok: false` → the matching 4xx, naming the field when the error does."""
    lowered = error.lower()
    if "model" in lowered and (
        "unknown" in lowered or "not found" in lowered or "no such" in lowered
    ):
        return ApiError(404, error, field="model_id")
    match = _FIELD_PREFIX.match(error)
    return ApiError(422, error, field=match.group(1) if match else None)


async def get_metrics(request: Request):
    return request.app.state.metrics


INLINE_ROWS = 64
"""A JSON request of up to this many targets is asked and answered on the event loop
(`BusClient.ik_async`: its encoding and decoding take microseconds), with no hand-off to the
thread pool and back, which cost most of a single target's time over HTTP; a larger one is encoded,
sent and decoded on a thread of the pool, so that a batch of 65,536 never holds up the loop."""


@router.post(
    "",
    response_model=InferResponse | InferBatchResponse,
    dependencies=[Authorized],
    responses=responses(401, 404, 413, 422, 502, 503),
    summary="Joint positions reaching a target (world or camera frame, or a spatial arm's tool pose), or a batch",
    description="A JSON `InferRequest`; or, with `Content-Type: application/vnd.apache.arrow.stream`, "
    "an Apache Arrow IPC stream of up to 1,048,576 rows: columns `x`, `y` (planar targets) or `x`, "
    "`y`, `z` and optionally `qx`, `qy`, `qz`, `qw` (poses), optional `seed0`.. (joints to stay "
    "near, per row); query parameters `robot_id`, `model_id`, `aim`, `relative`, "
    "`joint_positions` (comma-separated). The Arrow answer has columns `q0`..`q<n-1>`, "
    "`reachable`, `position_error_m` (and `orientation_error_rad`); its schema metadata "
    "`model_id`, `count`, `elapsed_ms`, `solve_ms`, `replica`, `chunks`.",
    openapi_extra=_ARROW_DOC,
)
async def create_inference(body: InferRequest, http: Request) -> InferResponse | Response:
    # The app's state read here rather than injected: each dependency FastAPI solves costs tens
    # of microseconds per call, a tenth of a single target's time in the gateway.
    state = http.app.state
    bus: BusClient = state.bus
    settings: GatewaySettings = state.settings
    metrics = state.metrics
    if body.robot_id not in settings.robots:
        raise field_error(
            "robot_id", f"unknown robot {body.robot_id!r} (known: {', '.join(settings.robots)})"
        )
    request = _ik_request(body)
    n = len(request.targets or request.relative_targets or request.poses or [])
    inline = n <= INLINE_ROWS
    started = time.perf_counter()
    answer = await bus.ik_async(request) if inline else await run_in_threadpool(bus.ik, request)
    elapsed_ms = (time.perf_counter() - started) * 1e3
    metrics.ik_calls.inc()
    metrics.ik_targets.inc(n)
    if not answer.ok:
        metrics.ik_rejected.inc()
        raise _reject(answer.error or "the pinn service refused the request")
    if (
        len(answer.joint_positions) != n
        or len(answer.reachable) != n
        or len(answer.position_error_m) != n
    ):
        raise ApiError(
            502, f"pinn answered {len(answer.joint_positions)} solutions for {n} targets"
        )
    accept = http.headers.get("accept")
    if inline:
        return _json_answer(body, answer, n, elapsed_ms, accept)
    return await run_in_threadpool(_json_answer, body, answer, n, elapsed_ms, accept)


def _ik_request(body: InferRequest) -> IKRequest:
    # Built without validating again: every field comes from the validated body.
    return IKRequest.model_construct(
        robot=body.robot_id,
        targets=body.targets
        if body.targets is not None
        else ([body.target] if body.target is not None else None),
        relative_targets=body.relative_targets
        if body.relative_targets is not None
        else ([body.relative_target] if body.relative_target is not None else None),
        poses=body.poses
        if body.poses is not None
        else ([body.pose] if body.pose is not None else None),
        joint_positions=body.joint_positions,
        aim=body.aim,
        tool_point_m=body.tool_point_m,
        look_down=body.look_down,
        model_id=body.model_id,
        solutions=body.solutions,
        cost=body.cost,
        avoid_collisions=body.avoid_collisions,
        check_path=body.check_path,
        trace_id=f"http-{time.time_ns()}",
    )


def _json_answer(
    body: InferRequest, answer: IKResponse, n: int, elapsed_ms: float, accept: str | None
) -> Response:
    """The answer of a JSON request, as the response's bytes. Every model is built without
    validating: the answer was validated as it was decoded, and for 65,536 targets validating it
    again (and once more as the response model) would double the time of the call."""
    if body.batch and arrow_ik.wants_arrow(accept, default=False):
        orientation = answer.orientation_error_rad
        arrow = IKBatchAnswer(
            joint_positions=np.asarray(answer.joint_positions, dtype=float).reshape(n, -1),
            reachable=np.asarray(answer.reachable, dtype=bool),
            position_error_m=np.asarray(answer.position_error_m, dtype=float),
            orientation_error_rad=np.asarray(orientation, dtype=float) if orientation else None,
        )
        meta = _arrow_metadata(answer.model_id, n, elapsed_ms, answer.elapsed_ms, answer.replica, 1)
        return Response(arrow_ik.encode_answer(arrow, meta), media_type=arrow_ik.ARROW_STREAM)
    if body.batch:
        out: InferResponse | InferBatchResponse = InferBatchResponse.model_construct(
            joint_positions=answer.joint_positions,
            reachable=answer.reachable,
            position_error_m=answer.position_error_m,
            raw_position_error_m=answer.raw_position_error_m,
            orientation_error_rad=answer.orientation_error_rad,
            world_targets=answer.world_targets,
            solutions=answer.solutions,
            solution_position_error_m=answer.solution_position_error_m,
            solution_orientation_error_rad=answer.solution_orientation_error_rad,
            reason=answer.reason,
            model_id=answer.model_id,
            elapsed_ms=elapsed_ms,
            solve_ms=answer.elapsed_ms,
            replica=answer.replica or None,
            count=n,
        )
    else:
        out = InferResponse.model_construct(
            joint_positions=answer.joint_positions[0],
            reachable=answer.reachable[0],
            position_error_m=answer.position_error_m[0],
            raw_position_error_m=_first(answer.raw_position_error_m),
            orientation_error_rad=_first(answer.orientation_error_rad),
            world_target=_first(answer.world_targets),
            solutions=_first(answer.solutions),
            solution_position_error_m=_first(answer.solution_position_error_m),
            solution_orientation_error_rad=_first(answer.solution_orientation_error_rad),
            reason=_first(answer.reason),
            model_id=answer.model_id,
            elapsed_ms=elapsed_ms,
            solve_ms=answer.elapsed_ms,
            replica=answer.replica or None,
        )
    return Response(content=out.model_dump_json(), media_type="application/json")


def _first(values: list | None):
    return values[0] if values else None


def _arrow_metadata(
    model_id: str, count: int, elapsed_ms: float, solve_ms: float, replica: str, chunks: int
) -> dict[str, object]:
    return {
        "model_id": model_id,
        "count": count,
        "elapsed_ms": f"{elapsed_ms:.3f}",
        "solve_ms": f"{solve_ms:.3f}",
        "replica": replica,
        "chunks": chunks,
    }


async def create_inference_arrow(
    request: Request,
    bus: BusDep,
    settings: SettingsDep,
    metrics: Annotated[object, Depends(get_metrics)],
) -> Response:
    body = await request.body()
    return await run_in_threadpool(
        _infer_arrow, body, dict(request.query_params), request.headers.get("accept"), bus,
        settings, metrics,
    )  # fmt: skip


def _infer_arrow(
    body: bytes,
    params: dict[str, str],
    accept: str | None,
    bus: BusClient,
    settings: GatewaySettings,
    metrics,
) -> Response:
    try:
        batch = arrow_ik.decode_body(body, params)
    except arrow_ik.ArrowRefusal as exc:
        if exc.status != 422:
            raise ApiError(exc.status, exc.message, field=exc.field) from None
        message = exc.message.removeprefix(f"{exc.field}: ")
        loc = (exc.where,) if exc.field == "body" else (exc.where, exc.field)
        raise RequestValidationError(
            [{"loc": loc, "msg": message, "type": "value_error"}]
        ) from None
    if batch.robot not in settings.robots:
        raise field_error(
            "robot_id",
            f"unknown robot {batch.robot!r} (known: {', '.join(settings.robots)})",
            where="query",
        )
    batch.trace_id = f"http-{time.time_ns()}"
    started = time.perf_counter()
    try:
        result = bus.ik_batch(batch)
    except IKRefused as exc:
        metrics.ik_calls.inc()
        metrics.ik_rejected.inc()
        raise _reject(exc.response.error or "the pinn service refused the request") from None
    elapsed_ms = (time.perf_counter() - started) * 1e3
    metrics.ik_calls.inc()
    metrics.ik_targets.inc(batch.rows)
    answer = result.answer
    if answer.rows != batch.rows:
        raise ApiError(502, f"pinn answered {answer.rows} solutions for {batch.rows} targets")
    replica = ",".join(result.replicas)
    if arrow_ik.wants_arrow(accept, default=True):
        meta = _arrow_metadata(
            answer.model_id, batch.rows, elapsed_ms, answer.elapsed_ms, replica, result.chunks
        )
        return Response(arrow_ik.encode_answer(answer, meta), media_type=arrow_ik.ARROW_STREAM)
    orientation = answer.orientation_error_rad
    out = InferBatchResponse.model_construct(
        joint_positions=answer.joint_positions.tolist(),
        reachable=answer.reachable.tolist(),
        position_error_m=answer.position_error_m.tolist(),
        raw_position_error_m=[],
        orientation_error_rad=[] if orientation is None else orientation.tolist(),
        world_targets=[],
        solutions=[],
        solution_position_error_m=[],
        solution_orientation_error_rad=[],
        reason=[],
        model_id=answer.model_id,
        elapsed_ms=elapsed_ms,
        solve_ms=answer.elapsed_ms,
        replica=replica or None,
        count=batch.rows,
    )
    return Response(content=out.model_dump_json(), media_type="application/json")


router.add_api_route(
    "",
    create_inference_arrow,
    methods=["POST"],
    dependencies=[Authorized],
    include_in_schema=False,  # documented with the JSON route: the same path and method
    route_class_override=_ArrowRoute,
)
# The Arrow route first: it matches only an Arrow body, every other request goes on to JSON's.
router.routes.insert(0, router.routes.pop())
