"""IK for tool poses of a spatial arm, as the pinn service serves it: `Pose` messages in, joint
configurations and their errors out, through a `SpatialSolver` (PINN seeds refined by damped
least squares within the joint limits). No Zenoh here.

A few poses are solved one by one (the single-pose path: compiled, ~15 µs a pose when warm),
each first from the current joints when given (a loop's next target is a small move: the answer
must stay on the arm's current branch); more go through the vectorised batch path, where the
current joints are tried first only where they are already closer than the network's best guess.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.common.messages import Pose
from services.kinematics.rotations import quaternion_matrix
from services.kinematics.workspace import looks_down
from services.pinn.spatial.branches import Branches, FreeCheck, several

VIEW_PATH_STEPS = 8
"""Points of the way from the current joints that a look's view check tests (the last the
answer itself): at the loop's moves of a few centimetres, ~1 cm of the camera's travel apart."""
SINGLE_POSE_LIMIT = 8
"""Up to this many poses are solved one by one; more as one batch."""
MAX_POSES_SEVERAL = 4096
"""Several solutions are found pose by pose (~0.3–1 ms each): a request asking for them holds at
most this many poses, so that one request keeps the API's thread a few seconds at most."""


class PoseRequestError(ValueError):
    """A request the solver cannot take; `field` names the input."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field


class SeededOnFirstDraw:
    """`np.random.default_rng(seed)` for a request's random restarts, made when first drawn
    from: every request's restarts start from the same seed whatever came before, and the many
    requests that need no restart do not pay for the generator (~13 µs, most of a served pose's
    solve; many times that after a frame's sleep)."""

    __slots__ = ("_rng", "_seed")

    def __init__(self, seed: int) -> None:
        self._seed = seed
        self._rng: np.random.Generator | None = None

    def uniform(self, low, high, size=None):
        if self._rng is None:
            self._rng = np.random.default_rng(self._seed)
        return self._rng.uniform(low, high, size)


def pose_matrices(poses: Sequence[Pose], position_only: bool, aim: bool = False) -> np.ndarray:
    """(N, 4, 4) homogeneous poses; a full-pose model, and an aim, need every orientation."""
    out = np.empty((len(poses), 4, 4))
    out[:] = np.eye(4)  # (np.tile's copy costs ~5 µs, a served pose's solve ~15)
    for i, pose in enumerate(poses):
        out[i, :3, 3] = pose.position
        if pose.orientation is not None:
            out[i, :3, :3] = quaternion_matrix(pose.orientation)
        elif aim:
            raise PoseRequestError(
                "an aim is the orientation's z axis: give the orientation (a unit quaternion x, y, z, w)",
                f"poses.{i}.orientation",
            )
        elif not position_only:
            raise PoseRequestError(
                "this model solves full poses: give the orientation (a unit quaternion x, y, z, w)",
                f"poses.{i}.orientation",
            )
    return out


@dataclass
class PoseAnswer:
    joint_positions: np.ndarray  # (N, dof), within the joint limits
    solved: np.ndarray  # (N,) bool: within the solver's tolerance
    position_error_m: np.ndarray  # (N,)
    orientation_error_rad: np.ndarray  # (N,)
    solutions: list[Branches] | None = None
    """With `solutions` > 1 or collision checking: each pose's distinct solutions, best first."""

    @property
    def reasons(self) -> list[str]:
        """Per pose: '' when solved, else why not ('collision', 'out_of_view', 'unreachable')."""
        if self.solutions is None:
            return ["" if ok else "unreachable" for ok in self.solved]
        return [b.reason for b in self.solutions]


def camera_looks_down(solver, camera_in_tip, start=None) -> FreeCheck:
    """`(M, dof) → (M,) bool`: True where the camera mounted at `camera_in_tip` (4×4, in the tip
    link's frame) on `solver`'s arm looks down at the table from above it (`looks_down`, the
    base frame's z = 0 the table): the check of `IKRequest.look_down`. With `start` (the
    current joints) the straight joint-space way from there must keep that view at each of
    `VIEW_PATH_STEPS` points too: the arm follows about that way, and a camera that sweeps past
    the horizon on it loses the object, no target comes, and the watchdog holds the arm there."""
    mount = np.asarray(camera_in_tip, dtype=float)
    if mount.shape != (4, 4) or not np.all(np.isfinite(mount)):
        raise PoseRequestError("the robot's camera mount is not a finite 4×4 pose", "look_down")
    ik = solver.ik
    fractions = None
    if start is not None:
        start = ik.clamp(np.asarray(start, dtype=float))
        fractions = np.arange(1, VIEW_PATH_STEPS + 1)[:, None] / VIEW_PATH_STEPS

    def at(q: np.ndarray) -> np.ndarray:
        # the compiled FK: a check tests at most a few hundred configurations (`several`'s
        # rounds, each point of their way), where it is the faster (128: 78 µs, the batch 116)
        cameras = ik.fk_few(q) @ mount
        return looks_down(cameras[:, :3, 3], -cameras[:, 2, 2])  # it looks down its −z

    def looks(q: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(q)
        if fractions is None or not len(q):
            return at(q)
        way = start + fractions[None] * (q - start)[:, None]  # (M, steps, dof)
        return at(way.reshape(-1, q.shape[1])).reshape(len(q), -1).all(axis=1)

    return looks


def solve_poses(
    solver,
    poses: Sequence[Pose],
    current: Sequence[float] | None = None,
    aim: bool = False,
    *,
    solutions: int = 1,
    cost: str = "nearest",
    is_free: FreeCheck | None = None,
    reach_free: FreeCheck | None = None,
    tool_point: Sequence[float] | None = None,
    looks: FreeCheck | None = None,
) -> PoseAnswer:
    """Joints for each pose with `solver` (a `solver.SpatialSolver`); with `aim`
    only each orientation's z axis is met, the rotation about it free (`IKRequest.aim`); with
    `tool_point` only each position, of that point of the tool (`IKRequest.tool_point_m`).

    With `solutions` > 1, or `is_free` (a collision check: only free solutions count), each
    pose's distinct solutions too (`branches.several`), best first by `cost`; the answer's
    joints are then the best of them. `reach_free` also checks the way to each solution (from
    the current joints: `Cells.path_check`). `looks` (with `tool_point`: `IKRequest.look_down`)
    keeps only solutions whose camera looks down at the table; an answer that does not is
    searched past as one that collides is."""
    if aim:
        solver = solver.aiming()
    position_only = solver.model.position_only
    if tool_point is not None:
        solver, position_only = solver.pointing(tool_point), True
        poses = [pose.model_copy(update={"orientation": None}) for pose in poses]
    if solutions > 1 and len(poses) > MAX_POSES_SEVERAL:
        raise PoseRequestError(
            f"several solutions are solved for at most {MAX_POSES_SEVERAL} poses a request, "
            f"got {len(poses)}",
            "solutions",
        )
    dof = solver.ik.dof
    q_current = None
    if current is not None:
        if len(current) != dof:
            raise PoseRequestError(
                f"the {solver.model.chain.name} arm has {dof} joints, got {len(current)}",
                "joint_positions",
            )
        q_current = np.asarray(current, dtype=float)
    targets = pose_matrices(poses, position_only, aim)
    if len(targets) <= SINGLE_POSE_LIMIT:
        # One seeded random generator per request: an answer does not depend on earlier ones.
        rng = SeededOnFirstDraw(0)
        answers = [_solve_near(solver, t, q_current, rng) for t in targets]
        answer = PoseAnswer(
            np.array([a.q for a in answers]),
            np.array([a.ok for a in answers]),
            np.array([a.position_error for a in answers]),
            np.array([a.orientation_error for a in answers]),
        )
    else:
        batch = solver.solve_batch(targets, q_current, rng=np.random.default_rng(0))
        answer = PoseAnswer(batch.q, batch.ok, batch.position_error, batch.orientation_error)
    asked = np.array([pose.orientation is not None for pose in poses])
    if solver.model.position_only and not aim:
        # An arm of fewer than six joints reaches the position; an orientation asked as well is
        # met only where its residual (reported) is within the tolerance: never a false `solved`.
        answer.solved &= ~asked | (
            answer.orientation_error_rad <= solver.ik.options.tol_orientation
        )
    checks = (looks, is_free, reach_free)
    if solutions > 1 or any(check is not None for check in checks):
        _add_branches(solver, targets, asked, q_current, answer, solutions, cost, checks, aim)
    return answer


def _free(checks, q: np.ndarray) -> bool:
    return all(check is None or bool(check(q[None])[0]) for check in checks)


def _answer_as_branch(answer: PoseAnswer, i: int, tried: Branches | None = None) -> Branches:
    """Pose i's single-solution answer as its one branch (after the branches `tried`, if any)."""
    return Branches(
        answer.joint_positions[i : i + 1].copy(),
        answer.position_error_m[i : i + 1].copy(),
        answer.orientation_error_rad[i : i + 1].copy(),
        converged=1 + (tried.converged if tried else 0),
        collided=tried.collided if tried else 0,
        attempts=tried.attempts if tried else 0,
        turned_away=tried.turned_away if tried else 0,
    )


def _add_branches(solver, targets, asked, q_current, answer, k, cost, checks, aim) -> None:
    """Each pose's distinct (free) solutions into `answer`, and its joints the best of them. A
    pose whose first solution is already free and only one is asked costs one check."""
    tol = solver.ik.options.tol_orientation
    looks, is_free, reach_free = checks
    found: list[Branches] = []
    for i, target in enumerate(targets):
        answered_free = bool(answer.solved[i]) and _free(checks, answer.joint_positions[i])
        if k == 1 and answered_free:
            branches = _answer_as_branch(answer, i)
        else:
            branches = several(
                solver,
                target,
                k,
                q_current=q_current,
                cost=cost,
                is_free=is_free,
                reach_free=reach_free,
                looks=looks,
                orientation_tol=tol
                if solver.model.position_only and asked[i] and not aim
                else None,
            )
            if not branches.found and answered_free:
                # the single-solution path (more restarts) reached it where the branches did not
                branches = _answer_as_branch(answer, i, branches)
        found.append(branches)
        if branches.found:
            answer.joint_positions[i] = branches.q[0]
            answer.position_error_m[i] = branches.position_error[0]
            answer.orientation_error_rad[i] = branches.orientation_error[0]
            answer.solved[i] = True
        else:
            answer.solved[i] = False  # the closest attempt stays as the joints, not reached
    answer.solutions = found


def _solve_near(solver, target: np.ndarray, q_current: np.ndarray | None, rng: SeededOnFirstDraw):
    """One pose, starting from the current joints when given: a redundant arm has a family of
    solutions per pose, and damped least squares from where the arm is finds one near it (small
    steps of least norm), where a network head may pick another branch of the family and send
    the arm through a large joint-space motion for a small move of the tool. Only when that
    attempt fails do the network's seeds come in (`SpatialSolver.solve`)."""
    if q_current is not None:
        # the local mode's answer, then the current joints, then the global path
        return solver.solve_near(target, q_current, rng=rng)
    return solver.solve(target, None, rng=rng)
