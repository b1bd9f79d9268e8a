"""Inverse kinematics over HTTP: one target or a batch, answered by the pinn service."""

from __future__ import annotations

import re
import time
from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response

from services.common.messages import IKRequest
from services.gateway.api.deps import Authorized, BusDep, SettingsDep
from services.gateway.api.errors import ApiError, field_error, responses
from services.gateway.api.schemas import InferBatchResponse, InferRequest, InferResponse

router = APIRouter(prefix="/infer", tags=["infer"])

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


def get_metrics(request: Request):
    return request.app.state.metrics


@router.post(
    "",
    response_model=InferResponse | InferBatchResponse,
    dependencies=[Authorized],
    responses=responses(401, 404, 413, 422, 502, 503),
    summary="Joint positions reaching a target (world or camera frame, or a spatial arm's tool pose), or a batch",
)
def create_inference(
    body: InferRequest,
    bus: BusDep,
    settings: SettingsDep,
    metrics: Annotated[object, Depends(get_metrics)],
) -> InferResponse | Response:
    if body.robot_id not in settings.robots:
        raise field_error(
            "robot_id", f"unknown robot {body.robot_id!r} (known: {', '.join(settings.robots)})"
        )
    # Built without validating again: every field comes from the validated body.
    request = IKRequest.model_construct(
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
        model_id=body.model_id,
        solutions=body.solutions,
        cost=body.cost,
        avoid_collisions=body.avoid_collisions,
        trace_id=f"http-{time.time_ns()}",
    )
    n = len(request.targets or request.relative_targets or request.poses or [])
    started = time.perf_counter()
    answer = bus.ik(request)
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
    if body.batch:
        # The answer was validated as it was decoded; for 65,536 targets, validating it again
        # here (and once more as the response model) would double the time of the call.
        batch = InferBatchResponse.model_construct(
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
        return Response(content=batch.model_dump_json(), media_type="application/json")
    return InferResponse(
        joint_positions=answer.joint_positions[0],
        reachable=answer.reachable[0],
        position_error_m=answer.position_error_m[0],
        raw_position_error_m=answer.raw_position_error_m[0]
        if answer.raw_position_error_m
        else None,
        orientation_error_rad=answer.orientation_error_rad[0]
        if answer.orientation_error_rad
        else None,
        world_target=answer.world_targets[0] if answer.world_targets else None,
        solutions=answer.solutions[0] if answer.solutions else None,
        solution_position_error_m=answer.solution_position_error_m[0]
        if answer.solution_position_error_m
        else None,
        solution_orientation_error_rad=answer.solution_orientation_error_rad[0]
        if answer.solution_orientation_error_rad
        else None,
        reason=answer.reason[0] if answer.reason else None,
        model_id=answer.model_id,
        elapsed_ms=elapsed_ms,
        solve_ms=answer.elapsed_ms,
        replica=answer.replica or None,
    )
