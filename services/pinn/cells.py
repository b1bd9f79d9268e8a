"""Each robot's cell as the IK sees it: its obstacles and the collision checker built for its arm.

sim_robot publishes a robot's whole `ObstacleSet` at start and on every change; the pinn node
hands each to `Cells.update` (and asks once at start for the sets already there). A request
with `avoid_collisions` gets `Cells.is_free(robot, arm)`: a `(M, dof) → (M,) bool` check of the
arm against itself, the table and the robot's obstacles (`services.kinematics.collision`).

The arm's collision model (its capsules and the self-collision matrix, sampled) takes seconds to
build, so it is built once per arm and kept; `prepare` builds it ahead, off the request path, for
a robot the node starts serving. The checker with the obstacles is cheap and rebuilt whenever the
set changes. Obstacles are in the world frame; the arm's base stands at its description's
`base_position` (turned by nothing), so they are moved into the base frame here. No Zenoh here.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

import numpy as np

from services.common.messages import ObstacleSet
from services.kinematics import arms

if TYPE_CHECKING:  # imported on first use: the checker's kernels load numba
    from services.kinematics.collision import CollisionChecker, CollisionModel, Scene

log = logging.getLogger(__name__)


def scene_of(obstacles: ObstacleSet | None, base_position=(0.0, 0.0, 0.0)) -> Scene:
    """The collision scene of a robot's obstacles (world frame) in its base frame."""
    from services.kinematics.collision_scene import Obstacle, Scene

    base = np.asarray(base_position, dtype=float)
    if obstacles is None:
        return Scene(table_z=float(-base[2]))
    return Scene(
        obstacles=tuple(
            Obstacle.from_dict(
                o.obstacle_id or f"obstacle{i}",
                {**o.model_dump(), "position": (np.asarray(o.position) - base).tolist()},
            )
            for i, o in enumerate(obstacles.obstacles)
        ),
        table_z=float(-base[2]),
    )


class Cells:
    """Obstacles by robot, collision models by arm, checkers by (robot, arm, revision)."""

    def __init__(self, describe=None, path_clearance_m: float = 0.0) -> None:
        """`describe(robot) -> RobotDescription | None`: the node's descriptions;
        `path_clearance_m`: the clearance from the table and obstacles that `path_check` keeps."""
        self._describe = describe
        self.path_clearance_m = float(path_clearance_m)
        self._lock = threading.Lock()
        self._obstacles: dict[str, ObstacleSet] = {}
        self._updates: dict[str, int] = {}
        """Per robot, how many sets were taken: what a cached checker is keyed on (a restarted
        sim starts its revisions again)."""
        self._models: dict[str, CollisionModel] = {}
        self._building: dict[str, threading.Event] = {}
        self._checkers: dict[tuple[str, str, float], tuple[object, CollisionChecker]] = {}

    def update(self, obstacles: ObstacleSet) -> None:
        """The robot's obstacles are now these (the latest publication wins)."""
        with self._lock:
            self._obstacles[obstacles.robot] = obstacles
            self._updates[obstacles.robot] = self._updates.get(obstacles.robot, 0) + 1
        log.info(
            "robot %s: %d obstacle(s), revision %d",
            obstacles.robot,
            len(obstacles.obstacles),
            obstacles.revision,
        )

    def described(self, robot: str):
        """`robot`'s description, if the node has one."""
        return self._describe(robot) if self._describe is not None else None

    def obstacles(self, robot: str) -> ObstacleSet | None:
        with self._lock:
            return self._obstacles.get(robot)

    def model(self, arm: str) -> CollisionModel:
        """The collision model of `arm` (an `arms` key), built on first use (seconds) and kept;
        a caller that finds it being built waits for that build."""
        with self._lock:
            model = self._models.get(arm)
            if model is not None:
                return model
            pending = self._building.get(arm)
            mine = pending is None
            if mine:
                pending = self._building[arm] = threading.Event()
        if not mine:
            pending.wait()
            with self._lock:
                model = self._models.get(arm)
            if model is not None:
                return model
            return self.model(arm)  # that build failed: try it here, and raise its error
        from services.kinematics.collision import CollisionModel

        try:
            model = CollisionModel.for_arm(arms.get(arm))
            with self._lock:
                self._models[arm] = model
            log.info(
                "collision model of %s: %d bodies, %d link pairs checked",
                arm,
                len(model.bodies),
                len(model.enabled_pairs),
            )
            return model
        finally:
            with self._lock:
                self._building.pop(arm, None)
            pending.set()

    def prepare(self, arm: str) -> None:
        """Build `arm`'s collision model in the background, if it is not built yet."""
        with self._lock:
            if arm in self._models or arm in self._building:
                return

        def build() -> None:
            try:
                self.model(arm)
            except Exception as exc:  # noqa: BLE001 - a request for it will say why
                log.warning("collision model of %s could not be built: %s", arm, exc)

        threading.Thread(target=build, name=f"collision-{arm}", daemon=True).start()

    def checker(self, robot: str, arm: str, margin: float = 0.0) -> CollisionChecker:
        """The checker for `robot` driven as `arm`: self, table and the robot's obstacles, kept
        `margin` (m) away from the last two."""
        description = self.described(robot)
        base = tuple(description.base_position) if description is not None else (0.0, 0.0, 0.0)
        with self._lock:
            obstacles = self._obstacles.get(robot)
            key = (self._updates.get(robot, 0), base)
            cached = self._checkers.get((robot, arm, margin))
            if cached is not None and cached[0] == key:
                return cached[1]
        from services.kinematics.collision import CollisionChecker

        checker = CollisionChecker(self.model(arm), scene_of(obstacles, base), margin)
        with self._lock:
            self._checkers[(robot, arm, margin)] = (key, checker)
        return checker

    def arm_for(self, robot: str, chain, description=None) -> str:
        """The arm (an `arms` key) whose geometry `robot` has when driven through `chain` (the
        served model's): its description's arm when that is the chain's, else the bundled arm
        the chain is; ValueError naming `avoid_collisions` when neither."""
        if description is not None and arms.is_spatial(description.arm):
            try:
                described = arms.get(description.arm).chain
            except ValueError:
                described = None
            if described is not None and described.joint_names == chain.joint_names:
                return description.arm
        if chain.name in arms.BUNDLED:
            return chain.name
        raise ValueError(
            f"avoid_collisions: robot {robot!r} has not described an arm with this model's chain "
            "(its collision geometry comes from the description's URDF)"
        )

    def is_free(self, robot: str, arm: str):
        """`(M, dof) → (M,) bool`: True where `arm`, as `robot`, touches nothing."""
        return self.checker(robot, arm).free_batch

    def path_check(self, robot: str, arm: str, q_start):
        """`(M, dof) → (M,) bool`: True where the straight joint-space segment from `q_start`
        to each configuration is free (`CollisionChecker.path_free`, at a step tied to the
        links' size). From a start that itself touches something every way would count as
        blocked: the arm could not move at all, so only the ends are checked then.

        The way keeps `path_clearance_m` from the table and obstacles: the arm's controller
        follows the straight segment only approximately (a computed-torque PID toward targets
        that come as the camera sees), so the checked way needs room for the real one."""
        checker = self.checker(robot, arm, self.path_clearance_m)
        start = np.asarray(q_start, dtype=float)
        if not checker.free(start):
            return checker.free_batch
        return lambda q: np.array([checker.path_free(start, qi) for qi in q], dtype=bool)
