"""Keywords: the arm and its table: positions, routes, objects, waiting until one is reached."""

from __future__ import annotations

import json
import math
import time
from datetime import timedelta
from typing import Any

from robot.api import logger
from robot.api.deco import keyword

from .client import GatewayError
from .context import Component
from .geometry import (
    distance,
    mm,
    object_position,
    parse_point,
    positions_along_line,
    route_from,
    seconds,
)

POLL_INTERVAL_S = 0.05
"""How often `Wait Until Arm Reaches Object` reads the arm's state (20 Hz)."""


class RobotKeywords(Component):
    @keyword("Positions Along Line")
    def positions_along_line_keyword(
        self,
        count: int,
        slope: float = 0.5,
        intercept: float = 0.2,
        x_min: float = -0.3,
        x_max: float = 0.6,
        margin: float = 0.0,
    ) -> list:
        """``count`` equidistant positions [x, y] on the line y = ``slope``·x + ``intercept``.

        From ``x_min`` + ``margin`` to ``x_max`` − ``margin`` (m), ends included.
        """
        return positions_along_line(count, slope, intercept, x_min, x_max, margin)

    @keyword("Route From End Effector")
    def route_from_end_effector(
        self, positions: list, max_step: float = 0.12, robot_id: str = "arm0"
    ) -> list:
        """The ``positions`` in visiting order from where the end effector is now, with waypoints.

        The loop acts only on objects its end-effector camera sees, so consecutive objects must
        be close: the route starts at the end of ``positions`` nearer to the end effector and puts
        equidistant waypoints wherever two stops are more than ``max_step`` (m) apart (keep it
        below the half-width of the camera's view on the table). Returns the list of [x, y];
        waypoints are marked as such in the summary.
        """
        state = self.robot_state(robot_id)
        start = parse_point(state.get("end_effector"), "end_effector")
        route = route_from(start, positions, max_step)
        for point, is_waypoint in route:
            if is_waypoint:
                self._run.route_waypoints.add(tuple(point))
        logger.info(
            f"route from the end effector at ({start[0]:.3f}, {start[1]:.3f}): "
            + ", ".join(f"({p[0]:.3f}, {p[1]:.3f}){'*' if w else ''}" for p, w in route)
            + " (* waypoint)"
        )
        return [point for point, _ in route]

    @keyword("Robot State")
    def robot_state(self, robot_id: str = "arm0") -> dict:
        """`GET /robots/{robot_id}/state`: joint positions, end effector, objects, last detection."""
        with self._gateway.errors():
            return self._api.robot_state(robot_id)

    @keyword("Place Object")
    def place_object(self, position: Any, robot_id: str = "arm0") -> str:
        """Places an object at ``position`` (world x, y in m: a list or ``x, y``); returns its id."""
        point = parse_point(position)
        with self._gateway.errors():
            object_id = self._api.place_object(point, robot_id=robot_id).object_id
        self._run.objects[object_id] = point
        if tuple(point) in self._run.route_waypoints:
            self._run.waypoint_objects.add(object_id)
        logger.info(f"object {object_id} placed at ({point[0]:.4f}, {point[1]:.4f}) m")
        return object_id

    @keyword("Remove Object")
    def remove_object(self, object_id: str, robot_id: str = "arm0") -> None:
        """Removes a placed object (`DELETE /robots/{robot_id}/objects/{object_id}`)."""
        with self._gateway.errors():
            self._api.remove_object(object_id, robot_id=robot_id)
        logger.info(f"object {object_id} removed")

    @keyword("Wait Until Arm Reaches Object")
    def wait_until_arm_reaches_object(
        self,
        object_id: str,
        tolerance: float = 0.002,
        timeout: timedelta = timedelta(seconds=30),
        hold: timedelta = timedelta(0),
        robot_id: str = "arm0",
    ) -> float:
        """Polls the arm's state until its end effector is within ``tolerance`` (m) of the object.

        The end effector must stay within tolerance for ``hold`` (0: the first reading within
        counts). Returns the final distance (m). Fails after ``timeout`` with the closest distance
        seen. The outcome (reached or not, the final distance, the time it took, the path) is
        recorded for `Write Summary`.
        """
        target = self._run.objects.get(object_id)
        started = time.monotonic()
        deadline = started + seconds(timeout)
        hold_s = seconds(hold)
        path: list[list[float]] = []
        record = {
            "object_id": object_id,
            "position": target,
            "waypoint": object_id in self._run.waypoint_objects,
            "reached": False,
            "final_error_m": None,
            "closest_m": None,
            "seconds": None,
            "path": path,
        }
        self._run.placements.append(record)
        within_since: float | None = None
        closest = math.inf
        error = math.inf
        ee: list[float] = []
        state: dict = {}
        while True:
            try:
                state = self.robot_state(robot_id)
            except GatewayError as exc:  # a service restarting: keep waiting until the timeout
                if time.monotonic() > deadline:
                    record.update(
                        final_error_m=error if math.isfinite(error) else None,
                        closest_m=closest if math.isfinite(closest) else None,
                        seconds=time.monotonic() - started,
                    )
                    raise AssertionError(
                        f"arm did not reach object {object_id}: no state after {seconds(timeout):g} s: {exc}"
                    ) from None
                time.sleep(POLL_INTERVAL_S)
                continue
            if target is None:
                target = object_position(state, object_id)
                record["position"] = target
            ee = [float(v) for v in state.get("end_effector") or []]
            now = time.monotonic()
            if len(ee) == 2 and target is not None:
                if not path or distance(path[-1], ee) > 1e-4:
                    path.append([round(ee[0], 5), round(ee[1], 5)])
                error = distance(ee, target)
                closest = min(closest, error)
                if error <= tolerance:
                    within_since = within_since if within_since is not None else now
                    if now - within_since >= hold_s:
                        record.update(
                            reached=True,
                            final_error_m=error,
                            closest_m=closest,
                            seconds=now - started,
                        )
                        logger.info(
                            f"object {object_id} reached in {now - started:.2f} s: end effector "
                            f"{error * 1e3:.2f} mm from it (tolerance {tolerance * 1e3:.2f} mm)"
                        )
                        return error
                else:
                    within_since = None
            if now > deadline:
                record.update(
                    final_error_m=error if math.isfinite(error) else None,
                    closest_m=closest if math.isfinite(closest) else None,
                    seconds=now - started,
                )
                where = "unknown" if target is None else f"({target[0]:.4f}, {target[1]:.4f})"
                raise AssertionError(
                    f"arm did not reach object {object_id} at {where} within {tolerance * 1e3:.2f} mm in {seconds(timeout):g} s: "
                    f"end effector {ee}, {mm(error)} away (closest {mm(closest)}); last detection "
                    f"{json.dumps(state.get('last_detection'))[:300]}"
                )
            time.sleep(POLL_INTERVAL_S)

    @keyword("All Placed Objects Should Be Reached")
    def all_placed_objects_should_be_reached(self, minimum: int = 1) -> int:
        """Fails unless at least ``minimum`` objects were placed in this run and every one was reached.

        Returns how many were reached.
        """
        placed = len(self._run.placements)
        reached = sum(1 for p in self._run.placements if p["reached"])
        missed = [p["object_id"] for p in self._run.placements if not p["reached"]]
        if placed < minimum or missed:
            raise AssertionError(
                f"all placed objects should be reached (at least {minimum}): placed {placed}, "
                f"reached {reached}" + (f", missed {missed}" if missed else "")
            )
        return reached
