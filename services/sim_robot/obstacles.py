"""The cell's fixed obstacles in the simulation: solid bodies the arm can touch, counted when it does.

An obstacle (`services.common.messages.Obstacle`, world frame, metres) becomes a static PyBullet
body with a collision shape and a grey visual (grey: the colour blob locator looks for the
objects' red, and must not take an obstacle for one). Unlike the objects on the table, which are
pictures for the camera, obstacles are solid: the physics steps report the arm's contacts with
them, and `ObstacleCell.count_contacts` counts each new touch (a contact that starts; one that
lasts is one touch), so that a run can show it never hit anything.
"""

from __future__ import annotations

import itertools

from services.common.messages import MAX_OBSTACLES, Obstacle, ObstacleSet
from services.sim_robot.scene import SceneError

OBSTACLE_RGBA = (0.45, 0.47, 0.5, 1.0)
"""Slate grey: far from the red (and any hue) the blob locator segments."""
MAX_HEIGHT_M = 3.0


class ObstacleCell:
    """The obstacles of a `TableWorld` (which sets `client`, `body`, `settings` and `robot_id`,
    and calls `_init_obstacles` before use)."""

    def _init_obstacles(self) -> None:
        self._obstacles: dict[str, tuple[int, Obstacle]] = {}
        self._obstacle_ids = itertools.count(1)
        self.obstacle_revision = 0
        self.arm_contacts = 0
        """Touches of an obstacle by the arm so far (a lasting contact counts once)."""
        self.last_contact: tuple[str, int] | None = None
        """(obstacle id, the arm's link index) of the latest touch."""
        self._touching: set[tuple[str, int]] = set()

    def add_obstacle(self, obstacle: Obstacle) -> Obstacle:
        """Place `obstacle` (a validated message); answers it with its id."""
        x, y, z = obstacle.position
        half = self.settings.table_half_size_m
        if abs(x) > half or abs(y) > half or not -1.0 <= z <= MAX_HEIGHT_M:
            raise SceneError(
                f"position ({x:g}, {y:g}, {z:g}) is outside the cell (|x|, |y| ≤ {half:g} m, "
                f"-1 ≤ z ≤ {MAX_HEIGHT_M:g} m)",
                "position",
            )
        obstacle_id = obstacle.obstacle_id
        if obstacle_id is None:
            obstacle_id = f"obs{next(self._obstacle_ids)}"
            while obstacle_id in self._obstacles:
                obstacle_id = f"obs{next(self._obstacle_ids)}"
        elif obstacle_id in self._obstacles:
            raise SceneError(f"obstacle_id {obstacle_id} already exists", "obstacle_id", 409)
        if len(self._obstacles) >= MAX_OBSTACLES:
            raise SceneError(
                f"the cell already holds the maximum of {MAX_OBSTACLES} obstacles", "shape", 409
            )
        placed = obstacle.model_copy(update={"obstacle_id": obstacle_id})
        c = self.client
        if placed.shape == "box":
            halves = [0.5 * v for v in placed.size]
            collision = c.createCollisionShape(c.GEOM_BOX, halfExtents=halves)
            visual = c.createVisualShape(c.GEOM_BOX, halfExtents=halves, rgbaColor=OBSTACLE_RGBA)
        elif placed.shape == "sphere":
            collision = c.createCollisionShape(c.GEOM_SPHERE, radius=placed.radius)
            visual = c.createVisualShape(
                c.GEOM_SPHERE, radius=placed.radius, rgbaColor=OBSTACLE_RGBA
            )
        else:  # cylinder, along its own z
            collision = c.createCollisionShape(
                c.GEOM_CYLINDER, radius=placed.radius, height=placed.height
            )
            visual = c.createVisualShape(
                c.GEOM_CYLINDER, radius=placed.radius, length=placed.height, rgbaColor=OBSTACLE_RGBA
            )
        body = c.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=list(placed.position),
            baseOrientation=list(placed.orientation or (0.0, 0.0, 0.0, 1.0)),
        )
        self._obstacles[obstacle_id] = (body, placed)
        self.obstacle_revision += 1
        return placed

    def remove_obstacle(self, obstacle_id: str) -> Obstacle:
        if obstacle_id not in self._obstacles:
            raise SceneError(f"unknown obstacle_id {obstacle_id}", "obstacle_id", 404)
        body, placed = self._obstacles.pop(obstacle_id)
        self.client.removeBody(body)
        self._touching = {t for t in self._touching if t[0] != obstacle_id}
        self.obstacle_revision += 1
        return placed

    def obstacle_set(self) -> ObstacleSet:
        return ObstacleSet(
            robot=self.robot_id,
            revision=self.obstacle_revision,
            obstacles=[placed.model_copy(deep=True) for _, placed in self._obstacles.values()],
        )

    def count_contacts(self) -> int:
        """After a physics step: the new touches of an obstacle by the arm (added to
        `arm_contacts`). No obstacle, no query."""
        if not self._obstacles:
            return 0
        touching = set()
        for obstacle_id, (body, _) in self._obstacles.items():
            for contact in self.client.getContactPoints(bodyA=self.body, bodyB=body):
                touching.add((obstacle_id, int(contact[3])))  # contact[3]: the arm's link
        new = touching - self._touching
        self._touching = touching
        if new:
            self.arm_contacts += len(new)
            self.last_contact = min(new)
        return len(new)
