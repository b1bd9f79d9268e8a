"""A robot's state (sim ground truth and the loop's last detection), its scene, its loop latency."""

from __future__ import annotations

import math

from fastapi import APIRouter, Response

from services.common.messages import Detection, PlaceObjectRequest
from services.orchestrator.api.deps import Authorized, GatewayDep, KnownRobot, LoopDep, ObjectIdPath
from services.orchestrator.api.errors import responses
from services.orchestrator.api.schemas import (
    ObjectPlaceRequest,
    RobotLatencyPublic,
    RobotStatePublic,
    SceneObjectPublic,
    StageLatency,
)

router = APIRouter(prefix="/robots", tags=["robots"])


def _last_detection(loop, robot_id: str) -> Detection | None:
    if loop is None or not hasattr(loop, "last_detection"):
        return None
    detection = loop.last_detection(robot_id)
    if detection is None or isinstance(detection, Detection):
        return detection
    return Detection.model_validate(detection if isinstance(detection, dict) else detection.model_dump())


@router.get("/{robot_id}/state", response_model=RobotStatePublic, responses=responses(404, 422, 502, 503))
def read_robot_state(robot_id: KnownRobot, gateway: GatewayDep, loop: LoopDep) -> RobotStatePublic:
    scene = gateway.scene_state(robot_id)
    return RobotStatePublic(
        robot_id=robot_id,
        joint_positions=scene.joint_positions,
        end_effector=scene.end_effector,
        objects=[SceneObjectPublic(object_id=o.object_id, position=o.position) for o in scene.objects],
        link_lengths=scene.link_lengths,
        last_detection=_last_detection(loop, robot_id),
    )


@router.post(
    "/{robot_id}/objects",
    status_code=201,
    response_model=SceneObjectPublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 409, 413, 422, 502, 503),
    summary="Place an object on the simulated table (world x, y in m)",
)
def create_robot_object(robot_id: KnownRobot, body: ObjectPlaceRequest, gateway: GatewayDep, response: Response) -> SceneObjectPublic:
    placed = gateway.place_object(robot_id, PlaceObjectRequest(position=body.position, object_id=body.object_id))
    response.headers["Location"] = f"/robots/{robot_id}/objects/{placed.object_id}"
    return SceneObjectPublic(object_id=placed.object_id, position=placed.position)


@router.delete(
    "/{robot_id}/objects/{object_id}",
    response_model=SceneObjectPublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 422, 502, 503),
    summary="Remove an object from the simulated table; answers the removed object",
)
def delete_robot_object(robot_id: KnownRobot, object_id: ObjectIdPath, gateway: GatewayDep) -> SceneObjectPublic:
    removed = gateway.remove_object(robot_id, object_id)
    return SceneObjectPublic(object_id=removed.object_id, position=removed.position)


def _ms_or_none(value: object) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


@router.get(
    "/{robot_id}/latency",
    response_model=RobotLatencyPublic,
    responses=responses(404, 422),
    summary="Per-stage latency of the control loop (ms): p50, p99 and sample count",
)
def read_robot_latency(robot_id: KnownRobot, loop: LoopDep) -> RobotLatencyPublic:
    summary = {}
    if loop is not None and hasattr(loop, "latency_summary"):
        summary = loop.latency_summary() or {}
    stages = {
        str(stage): StageLatency(p50=_ms_or_none(s.get("p50")), p99=_ms_or_none(s.get("p99")), count=int(s.get("count", 0)))
        for stage, s in summary.items()
    }
    return RobotLatencyPublic(robot_id=robot_id, stages=stages)
