"""One IK request to its answer (no Zenoh): the request's checks, the model it asks for, the solve.

`answer(request, served, instance)` is what the pinn node's IK queryables run: a planar model
answers (x, y) `targets` / `relative_targets`, a spatial one `poses`
(`services.pinn.spatial.pose_ik`); `answer_batch(batch, served, instance)` does the same for a
binary batch (`services.common.ik_wire`), from its arrays; the other kind of target, a malformed combination or the
solver's own refusal raise `BadRequest` naming the field (the node answers `ok: false` and counts
the drop); an unknown `model_id` or no model deployed answer `ok: false` saying so.
"""

from __future__ import annotations

import math
import time

import numpy as np

from services.common import ik_wire
from services.common.ik_wire import IKBatch, IKBatchAnswer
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

    if request.targets is not None and len(request.targets) == 1 and request.solutions == 1:
        return _answer_point(request, solver, model_id, instance, started)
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
    joint_positions = np.asarray(result.joint_positions, dtype=float)
    position_error = np.asarray(result.position_error_m, dtype=float)
    several = {}
    if request.solutions > 1:
        several, joint_positions, position_error = _both_elbows(
            request, solver, result, joint_positions, position_error, current
        )
    return IKResponse.model_construct(
        **several,
        ok=True,
        error="",
        model_id=model_id,
        joint_positions=joint_positions.tolist(),
        reachable=np.asarray(result.reachable, dtype=bool).tolist(),
        position_error_m=position_error.tolist(),
        raw_position_error_m=np.asarray(result.raw_position_error_m, dtype=float).tolist(),
        world_targets=np.asarray(result.world_targets, dtype=float).tolist(),
        elapsed_ms=(time.perf_counter() - started) * 1e3,
        replica=instance,
    )


def _answer_point(request: IKRequest, solver, model_id, instance: str, started: float):
    """One world target (the loop's question, and `/infer`'s commonest) in plain floats through
    the compiled single-target solve: no array is made on the way in or out, which after a
    frame's sleep cost more than the solve (module `services.pinn.planar.kernel`)."""
    x, y = (float(v) for v in request.targets[0])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise BadRequest("targets: must be finite numbers", "targets")
    current = None
    if request.joint_positions is not None:
        c1, c2 = (float(v) for v in request.joint_positions)
        if not (math.isfinite(c1) and math.isfinite(c2)):
            raise BadRequest("current: expected finite joint positions", "joint_positions")
        current = (c1, c2)
    q1, q2, err, raw_err, _, reachable = solver.solve_point(x, y, current)
    return IKResponse.model_construct(
        ok=True,
        error="",
        model_id=model_id,
        joint_positions=[[q1, q2]],
        reachable=[reachable],
        position_error_m=[err],
        raw_position_error_m=[raw_err],
        world_targets=[[x, y]],
        elapsed_ms=(time.perf_counter() - started) * 1e3,
        replica=instance,
    )


def _both_elbows(request: IKRequest, solver, result, joint_positions, position_error, current):
    """The planar answer's `solutions` fields, and joint_positions / errors made the best of
    them (`cost` may rank the mirror first)."""
    from services.pinn.planar.branches import both_branches

    reachable = np.asarray(result.reachable, dtype=bool)
    goals = np.asarray(result.world_targets, dtype=float)
    found = both_branches(
        solver.arm, joint_positions, goals, reachable, request.solutions, request.cost, current
    )
    for i in np.flatnonzero(reachable):
        joint_positions[i] = found.q[i][0]
        position_error[i] = found.position_error_m[i][0]
    several = {
        "solutions": found.q,
        "solution_position_error_m": found.position_error_m,
        "solution_orientation_error_rad": [],
        "reason": found.reasons,
    }
    return several, joint_positions, position_error


def _camera_mount(request: IKRequest, cells) -> list[list[float]]:
    """The camera mount (4×4 in the tip's frame) that `request.robot` described, for `look_down`."""
    description = cells.described(request.robot) if cells is not None else None
    if description is None or not description.camera_in_tip:
        raise BadRequest(
            f"robot {request.robot!r} has not described its camera: no view to keep", "look_down"
        )
    return description.camera_in_tip


def _answer_poses(request: IKRequest, served, instance: str, started: float, cells) -> IKResponse:
    from services.pinn.spatial.pose_ik import PoseRequestError, camera_looks_down, solve_poses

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
        looks = None
        if request.look_down:
            start = request.joint_positions
            if start is not None and len(start) != solver.ik.dof:
                start = None  # solve_poses refuses it, naming joint_positions
            looks = camera_looks_down(solver, _camera_mount(request, cells), start)
        result = solve_poses(
            solver,
            request.poses,
            request.joint_positions,
            aim=request.aim,
            solutions=request.solutions,
            cost=request.cost,
            is_free=is_free,
            reach_free=reach_free,
            tool_point=request.tool_point_m,
            looks=looks,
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


# ---------------------------------------------------------------- binary batches


def _batch_model(ids: IKRequest, served, kind: str):
    """`_model_of_kind` for a binary batch: the other kind of arm is told by the `z` column."""
    try:
        return _model_of_kind(ids, served, kind)
    except BadRequest as exc:
        raise BadRequest(
            f"{exc} (columns x, y for the planar arm; x, y, z and qx, qy, qz, qw for poses)", "z"
        ) from None


def answer_batch(batch: IKBatch, served, instance: str) -> IKBatchAnswer | IKResponse:
    """The answer to a binary batch (`services.common.ik_wire`): solved straight from its arrays
    (no per-element Python above `SINGLE_POSE_LIMIT` poses), or the refusal (an unknown model,
    none deployed) as an `IKResponse`; BadRequest naming the Arrow column (`x`, `qx`, `seed0`,
    ...) or query parameter (`joint_positions`, `aim`) for a malformed one."""
    started = time.perf_counter()
    # The model lookup takes the request's robot and model id only.
    ids = IKRequest.model_construct(robot=batch.robot, model_id=batch.model_id)
    if batch.kind in (ik_wire.TARGETS, ik_wire.RELATIVE):
        if batch.aim:
            raise BadRequest("an aim is a pose's tool axis: give poses (x, y, z, qx ... qw)", "aim")
        model_id, solver, refusal = _batch_model(ids, served, family.PLANAR)
        if refusal is not None:
            return refusal
        current = _batch_current(batch, 2, "the planar 2R arm")
        if batch.kind == ik_wire.RELATIVE and current is None:
            raise BadRequest(
                "relative targets need the joint positions they were seen from "
                "(seed0, seed1 columns, or joint_positions)",
                "joint_positions",
            )
        try:
            if batch.kind == ik_wire.RELATIVE:
                result = solver.solve_relative(batch.targets, current)
            else:
                result = solver.solve(batch.targets, current)
        except ValueError as exc:
            raise BadRequest(str(exc), "x") from exc
        return IKBatchAnswer(
            joint_positions=np.asarray(result.joint_positions, dtype=float),
            reachable=np.asarray(result.reachable, dtype=bool),
            position_error_m=np.asarray(result.position_error_m, dtype=float),
            model_id=model_id or "",
            replica=instance,
            elapsed_ms=(time.perf_counter() - started) * 1e3,
        )
    model_id, solver, refusal = _batch_model(ids, served, family.SPATIAL)
    if refusal is not None:
        return refusal
    answer = _solve_pose_rows(solver, batch)
    return IKBatchAnswer(
        joint_positions=answer.joint_positions,
        reachable=np.asarray(answer.solved, dtype=bool),
        position_error_m=answer.position_error_m,
        orientation_error_rad=answer.orientation_error_rad,
        model_id=model_id or "",
        replica=instance,
        elapsed_ms=(time.perf_counter() - started) * 1e3,
    )


def _batch_current(batch: IKBatch, dof: int, arm: str) -> np.ndarray | None:
    """The joints to stay near: (rows, dof) seeds, (dof,) current, or None; checked against dof."""
    if batch.seeds is not None:
        if batch.seeds.shape[1] != dof:
            given = batch.seeds.shape[1]
            column = f"seed{min(given, dof)}" if given > dof else f"seed{given}"
            raise BadRequest(
                f"{arm} has {dof} joints: give seed0..seed{dof - 1}, got {given} seed columns",
                column,
            )
        return batch.seeds
    if batch.current is not None:
        if batch.current.shape != (dof,):
            raise BadRequest(
                f"{arm} has {dof} joints, got {batch.current.shape[0]}", "joint_positions"
            )
        return batch.current
    return None


def pose_rows_matrices(rows: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses from (N, 3) positions or (N, 7) positions and quaternions (x, y, z, w),
    normalised as `messages.Pose` does (the same arithmetic, so that a pose sent as JSON and as
    a binary row solves alike); BadRequest naming `qx` for a quaternion far from unit norm."""
    n = rows.shape[0]
    out = np.zeros((n, 4, 4))
    out[:, 0, 0] = out[:, 1, 1] = out[:, 2, 2] = out[:, 3, 3] = 1.0
    out[:, :3, 3] = rows[:, :3]
    if rows.shape[1] == 7:
        norm, i = ik_wire.quaternion_norms(rows[:, 3:7])
        if i is not None:
            raise BadRequest(
                f"row {i}: qx, qy, qz, qw must be a unit quaternion (x, y, z, w), its norm is "
                f"{norm[i]:.3g}",
                "qx",
            )
        x, y, z, w = (rows[:, 3 + k] / norm for k in range(4))
        out[:, 0, 0] = 1 - 2 * (y * y + z * z)
        out[:, 0, 1] = 2 * (x * y - z * w)
        out[:, 0, 2] = 2 * (x * z + y * w)
        out[:, 1, 0] = 2 * (x * y + z * w)
        out[:, 1, 1] = 1 - 2 * (x * x + z * z)
        out[:, 1, 2] = 2 * (y * z - x * w)
        out[:, 2, 0] = 2 * (x * z - y * w)
        out[:, 2, 1] = 2 * (y * z + x * w)
        out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def _solve_pose_rows(solver, batch: IKBatch):
    """`pose_ik.solve_poses` for one solution per pose, from the batch's arrays."""
    from services.pinn.spatial import pose_ik

    has_orientation = batch.kind == ik_wire.POSES
    if batch.aim:
        if not has_orientation:
            raise BadRequest(
                "an aim is the orientation's z axis: give the qx, qy, qz, qw columns", "qx"
            )
        solver = solver.aiming()
    elif not has_orientation and not solver.model.position_only:
        raise BadRequest(
            "this model solves full poses: give the orientation columns qx, qy, qz, qw", "qx"
        )
    dof = solver.ik.dof
    current = _batch_current(batch, dof, f"the {solver.model.chain.name} arm")
    targets = pose_rows_matrices(batch.targets)
    rng = np.random.default_rng(0)
    if len(targets) <= pose_ik.SINGLE_POSE_LIMIT:
        per_row = current is not None and current.ndim == 2
        answers = [
            pose_ik._solve_near(solver, t, current[i] if per_row else current, rng)  # type: ignore[index]
            for i, t in enumerate(targets)
        ]
        answer = pose_ik.PoseAnswer(
            np.array([a.q for a in answers]),
            np.array([a.ok for a in answers]),
            np.array([a.position_error for a in answers]),
            np.array([a.orientation_error for a in answers]),
        )
    else:
        result = solver.solve_batch(targets, current, rng=rng)
        answer = pose_ik.PoseAnswer(
            result.q, result.ok, result.position_error, result.orientation_error
        )
    if solver.model.position_only and not batch.aim and has_orientation:
        answer.solved &= answer.orientation_error_rad <= solver.ik.options.tol_orientation
    return answer
