"""One IK request to its answer (no Zenoh): the request's checks, the model it asks for, the solve.

`answer(request, served, instance)` is what the pinn node's IK queryables run: a planar model
answers (x, y) `targets` / `relative_targets`, a spatial one `poses`
(`services.pinn.spatial.pose_ik`); the other kind of target, a malformed combination or the
solver's own refusal raise `BadRequest` naming the field (the node answers `ok: false` and counts
the drop); an unknown `model_id` or no model deployed answer `ok: false` saying so.
"""

from __future__ import annotations

import time

import numpy as np

from services.common.messages import IKRequest, IKResponse
from services.pinn import family


class BadRequest(ValueError):
    def __init__(self, message: str, field: str = "body", status: int = 422) -> None:
        super().__init__(message)
        self.field = field
        self.status = status


def model_for(request: IKRequest, served) -> tuple[str | None, object | None, IKResponse | None]:
    """(model id, its solver, None) or (.., None, the refusal) for the request's model."""
    if request.model_id is not None:
        model_id = request.model_id
        try:
            return model_id, served.solver(model_id), None
        except (KeyError, FileNotFoundError, ValueError):
            return (
                model_id,
                None,
                IKResponse(ok=False, error=f"unknown model_id {model_id!r}", model_id=model_id),
            )
    model_id = served.deployed(request.robot)
    if model_id is None:
        return (
            None,
            None,
            IKResponse(ok=False, error=f"no model deployed for robot {request.robot!r}"),
        )
    return model_id, served.solver(model_id), None


WRONG_KIND = {
    family.PLANAR: ("is for a spatial arm: give poses, not (x, y) targets", "poses"),
    family.SPATIAL: ("is for the planar 2R arm: give (x, y) targets, not poses", "targets"),
}
"""What a request for one kind of arm is told when its model is of the other: (message, field)."""


def _model_of_kind(
    request: IKRequest, served, kind: str
) -> tuple[str | None, object | None, IKResponse | None]:
    model_id, solver, refusal = model_for(request, served)
    if refusal is None and solver.kind != kind:
        message, field = WRONG_KIND[kind]
        raise BadRequest(f"model {model_id} {message}", field)
    return model_id, solver, refusal


def answer(request: IKRequest, served, instance: str, cells=None) -> IKResponse:
    """The answer to one request (`served`: a `services.pinn.serving.ServedModels`; `cells`: a
    `services.pinn.cells.Cells`, for `avoid_collisions`); BadRequest for a malformed one."""
    started = time.perf_counter()
    if request.poses is not None:
        return _answer_poses(request, served, instance, started, cells)
    if request.targets is not None and request.relative_targets is not None:
        raise BadRequest("give either targets or relative_targets, not both", "targets")
    if request.targets is None and request.relative_targets is None:
        raise BadRequest("targets or relative_targets is required", "targets")
    if request.avoid_collisions:
        raise BadRequest(
            "avoid_collisions is for spatial arms' poses (the planar 2R moves above the table)",
            "avoid_collisions",
        )
    if request.solutions > 1:
        raise BadRequest(
            "several solutions are for spatial arms' poses (the planar 2R answers its elbow "
            "branch nearest the current joints)",
            "solutions",
        )
    current = None
    if request.joint_positions is not None:
        if len(request.joint_positions) != 2:
            raise BadRequest(
                f"the planar 2R arm has 2 joints, got {len(request.joint_positions)}",
                "joint_positions",
            )
        current = np.asarray(request.joint_positions, dtype=float)
    if request.relative_targets is not None and current is None:
        raise BadRequest(
            "relative_targets need the joint_positions they were seen from", "joint_positions"
        )

    model_id, solver, refusal = _model_of_kind(request, served, family.PLANAR)
    if refusal is not None:
        return refusal

    try:
        # No lock: a solve only reads the solver's weights, and a small request must not
        # wait behind a big batch on the other thread.
        if request.relative_targets is not None:
            result = solver.solve_relative(
                np.asarray(request.relative_targets, dtype=float), current
            )
        else:
            result = solver.solve(np.asarray(request.targets, dtype=float), current)
    except ValueError as exc:  # the solver's own checks ("targets: ...", "current: ...")
        where = str(exc).split(":", 1)[0]
        field = {"current": "joint_positions", "relative": "relative_targets"}.get(where, "targets")
        raise BadRequest(str(exc), field) from exc
    return IKResponse.model_construct(
        ok=True,
        error="",
        model_id=model_id,
        joint_positions=np.asarray(result.joint_positions, dtype=float).tolist(),
        reachable=np.asarray(result.reachable, dtype=bool).tolist(),
        position_error_m=np.asarray(result.position_error_m, dtype=float).tolist(),
        raw_position_error_m=np.asarray(result.raw_position_error_m, dtype=float).tolist(),
        world_targets=np.asarray(result.world_targets, dtype=float).tolist(),
        elapsed_ms=(time.perf_counter() - started) * 1e3,
        replica=instance,
    )


def _answer_poses(request: IKRequest, served, instance: str, started: float, cells) -> IKResponse:
    from services.pinn.spatial.pose_ik import PoseRequestError, solve_poses

    if request.targets is not None or request.relative_targets is not None:
        raise BadRequest("give poses, or targets / relative_targets, not both", "poses")
    model_id, solver, refusal = _model_of_kind(request, served, family.SPATIAL)
    if refusal is not None:
        return refusal
    is_free = reach_free = None
    if request.check_path and not (request.avoid_collisions and request.joint_positions):
        raise BadRequest(
            "check_path checks the way from joint_positions: give them, with avoid_collisions",
            "check_path",
        )
    if request.avoid_collisions:
        if cells is None:
            raise BadRequest("this pinn keeps no collision cells", "avoid_collisions")
        try:
            arm = cells.arm_for(request.robot, solver.model.chain, cells.described(request.robot))
            is_free = cells.is_free(request.robot, arm)
            if request.check_path and len(request.joint_positions) == solver.ik.dof:
                reach_free = cells.path_check(request.robot, arm, request.joint_positions)
        except ValueError as exc:
            raise BadRequest(
                str(exc).removeprefix("avoid_collisions: "), "avoid_collisions"
            ) from exc
    try:
        result = solve_poses(
            solver,
            request.poses,
            request.joint_positions,
            aim=request.aim,
            solutions=request.solutions,
            cost=request.cost,
            is_free=is_free,
            reach_free=reach_free,
        )
    except PoseRequestError as exc:
        raise BadRequest(str(exc), exc.field) from exc
    several = {}
    if result.solutions is not None:
        several = {
            "solutions": [b.q.tolist() for b in result.solutions],
            "solution_position_error_m": [b.position_error.tolist() for b in result.solutions],
            "solution_orientation_error_rad": [
                b.orientation_error.tolist() for b in result.solutions
            ],
            "reason": result.reasons,
        }
    return IKResponse.model_construct(
        **several,
        ok=True,
        error="",
        model_id=model_id,
        joint_positions=result.joint_positions.tolist(),
        reachable=result.solved.tolist(),
        position_error_m=result.position_error_m.tolist(),
        orientation_error_rad=result.orientation_error_rad.tolist(),
        raw_position_error_m=[],
        world_targets=[list(p.position) for p in request.poses],
        elapsed_ms=(time.perf_counter() - started) * 1e3,
        replica=instance,
    )
