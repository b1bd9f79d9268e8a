"""The robots (their descriptions and models); a robot's state (sim ground truth and the loop's
last detection), its scene, its loop latency."""

from __future__ import annotations

import logging
import math
from typing import Annotated

from fastapi import APIRouter, Query, Response

from services.common.messages import Obstacle, PlaceObjectRequest
from services.gateway.api.deps import Authorized, BusDep, KnownRobot, ObjectIdPath
from services.gateway.api.errors import ApiError, responses
from services.gateway.api.schemas import (
    GoalChooseRequest,
    ObjectPlaceRequest,
    ObstacleIn,
    ObstacleListPublic,
    RobotLatencyPublic,
    RobotListPublic,
    RobotPublic,
    RobotStatePublic,
    SceneObjectPublic,
    StageLatency,
)
from services.gateway.bus_query import RemoteError, ServiceUnavailable

log = logging.getLogger(__name__)

router = APIRouter(prefix="/robots", tags=["robots"])


@router.get(
    "",
    response_model=RobotListPublic,
    summary="The robots served and described, each with its description and model",
)
def list_robots(bus: BusDep) -> RobotListPublic:
    """Every robot of PINNBOT_GATEWAY_ROBOTS and every one whose sim_robot describes itself; the
    model fields are null while pinn does not answer."""
    try:
        models = bus.list_models()
    except (ServiceUnavailable, RemoteError) as exc:
        log.debug("models for GET /robots: %s", exc)
        models = None
    return RobotListPublic(
        robots=[
            RobotPublic(
                robot_id=fit.robot,
                description=fit.description,
                model_id=fit.model_id,
                problem=fit.problem,
                model_fits=None
                if models is None or fit.model_id is None or fit.description is None
                else fit.problem is None,
            )
            for fit in bus.fleet(models)
        ]
    )


@router.get(
    "/{robot_id}",
    response_model=RobotPublic,
    responses=responses(404, 422),
    summary="One robot: its description (a user's arm with its URDF and chain) and its model",
)
def read_robot(robot_id: KnownRobot, bus: BusDep) -> RobotPublic:
    for robot in list_robots(bus).robots:
        if robot.robot_id == robot_id:
            return robot
    raise ApiError(404, f"robot {robot_id!r} has not described itself", field="robot_id")


@router.get(
    "/{robot_id}/state",
    response_model=RobotStatePublic,
    responses=responses(404, 422, 502, 503),
)
def read_robot_state(robot_id: KnownRobot, bus: BusDep) -> RobotStatePublic:
    """The scene comes from sim_robot (its errors are the route's); the loop's part from the
    orchestrator, and is left empty (`loop_available: false`) while the loop does not answer."""
    scene = bus.scene_state(robot_id, cached=True)
    try:
        loop = bus.loop_state(robot_id, cached=True)
    except (ServiceUnavailable, RemoteError) as exc:
        log.debug("loop state of %s: %s", robot_id, exc)
        loop = None
    return RobotStatePublic(
        robot_id=robot_id,
        joint_positions=scene.joint_positions,
        end_effector=scene.end_effector,
        objects=[SceneObjectPublic(**o.model_dump()) for o in scene.objects],
        link_lengths=scene.link_lengths,
        obstacles=scene.obstacles,
        arm_contacts=scene.arm_contacts,
        last_detection=loop.last_detection if loop else None,
        last_target=loop.last_target if loop else None,
        last_world_target=loop.last_world_target if loop else None,
        outcomes=loop.outcomes if loop else {},
        goal=loop.goal if loop else None,
        done=loop.done if loop else [],
        unreachable=loop.unreachable if loop else [],
        blocked=loop.blocked if loop else [],
        ik_replica=loop.ik_replica if loop else None,
        held_by=loop.held_by if loop else None,
        loop_available=loop is not None,
    )


@router.post(
    "/{robot_id}/objects",
    status_code=201,
    response_model=SceneObjectPublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 409, 413, 422, 502, 503),
    summary="Place an object on the simulated table (world x, y in m)",
)
def create_robot_object(
    robot_id: KnownRobot, body: ObjectPlaceRequest, bus: BusDep, response: Response
) -> SceneObjectPublic:
    placed = bus.place_object(robot_id, PlaceObjectRequest(**body.model_dump()))
    response.headers["Location"] = f"/robots/{robot_id}/objects/{placed.object_id}"
    return SceneObjectPublic(**placed.model_dump())


@router.delete(
    "/{robot_id}/objects/{object_id}",
    response_model=SceneObjectPublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 422, 502, 503),
    summary="Remove an object from the simulated table; answers the removed object",
)
def delete_robot_object(
    robot_id: KnownRobot, object_id: ObjectIdPath, bus: BusDep
) -> SceneObjectPublic:
    removed = bus.remove_object(robot_id, object_id)
    return SceneObjectPublic(**removed.model_dump())


@router.get(
    "/{robot_id}/obstacles",
    response_model=ObstacleListPublic,
    responses=responses(404, 422, 502, 503),
    summary="The cell's obstacles, which IK asked to avoid collisions keeps the arm off",
)
def list_robot_obstacles(robot_id: KnownRobot, bus: BusDep) -> ObstacleListPublic:
    current = bus.obstacles(robot_id)
    return ObstacleListPublic(
        robot_id=robot_id, revision=current.revision, obstacles=current.obstacles
    )


@router.post(
    "/{robot_id}/obstacles",
    status_code=201,
    response_model=Obstacle,
    dependencies=[Authorized],
    responses=responses(401, 404, 409, 413, 422, 502, 503),
    summary="Declare a fixed obstacle (box, sphere or cylinder, world frame, m); answers it with its obstacle_id",
)
def create_robot_obstacle(
    robot_id: KnownRobot, body: ObstacleIn, bus: BusDep, response: Response
) -> Obstacle:
    placed = bus.add_obstacle(robot_id, Obstacle(**body.model_dump()))
    response.headers["Location"] = f"/robots/{robot_id}/obstacles/{placed.obstacle_id}"
    return placed


@router.delete(
    "/{robot_id}/obstacles/{obstacle_id}",
    response_model=Obstacle,
    dependencies=[Authorized],
    responses=responses(401, 404, 422, 502, 503),
    summary="Remove an obstacle; answers the removed one",
)
def delete_robot_obstacle(robot_id: KnownRobot, obstacle_id: ObjectIdPath, bus: BusDep) -> Obstacle:
    return bus.remove_obstacle(robot_id, obstacle_id)


def _ms_or_none(value: object) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


@router.get(
    "/{robot_id}/latency",
    response_model=RobotLatencyPublic,
    responses=responses(404, 422, 502, 503),
    summary="Per-stage latency of the control loop (ms): p50, p99 and sample count, optionally over the last window_s seconds",
)
def read_robot_latency(
    robot_id: KnownRobot,
    bus: BusDep,
    window_s: Annotated[
        float | None, Query(gt=0, le=3600, description="Only the last window_s seconds (s)")
    ] = None,
) -> RobotLatencyPublic:
    latency = bus.loop_latency(robot_id, window_s)
    stages = {
        stage: StageLatency(p50=_ms_or_none(s.p50), p99=_ms_or_none(s.p99), count=s.count)
        for stage, s in latency.stages.items()
    }
    return RobotLatencyPublic(robot_id=robot_id, window_s=latency.window_s, stages=stages)


@router.post(
    "/{robot_id}/goal",
    response_model=RobotStatePublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 422, 502, 503),
    summary="Go for this object next (instead of the nearest first); answers the robot's state with the new goal",
)
def create_robot_goal(
    robot_id: KnownRobot, body: GoalChooseRequest, bus: BusDep
) -> RobotStatePublic:
    scene = bus.scene_state(robot_id)
    placed = next((o for o in scene.objects if o.object_id == body.object_id), None)
    if placed is None:
        raise ApiError(
            404, f"no object {body.object_id!r} on {robot_id}'s table", field="object_id"
        )
    bus.loop_goal(robot_id, list(placed.position), placed.object_id)
    return read_robot_state(robot_id, bus)


@router.delete(
    "/{robot_id}/goal",
    response_model=RobotStatePublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 422, 502, 503),
    summary="Drop the chosen goal: back to the nearest object first",
)
def delete_robot_goal(robot_id: KnownRobot, bus: BusDep) -> RobotStatePublic:
    bus.loop_goal(robot_id, None, None)
    return read_robot_state(robot_id, bus)
