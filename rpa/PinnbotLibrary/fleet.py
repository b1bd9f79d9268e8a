"""Keywords for several robots: which robots the gateway knows (`GET /robots`), their
descriptions, their link lengths, and the paper's line scaled to an arm's reach.

`rpa/fleet.robot` runs the train → deploy → reach flow for every robot listed, and
`rpa/pipeline.robot` takes its link lengths from the robot's description when none are given.
"""

from __future__ import annotations

from typing import Any

from pinnbot_client import Robot
from robot.api import logger
from robot.api.deco import keyword

from .context import Component

PAPER_REACH_M = 0.9
"""The paper's arm (0.5 + 0.4 m), whose workspace the default line was drawn in."""


class FleetKeywords(Component):
    def _robots(self) -> list[Robot]:
        with self._gateway.errors():
            return self._api.robots()

    @keyword("Robot Ids")
    def robot_ids(self, arm: str | None = None) -> list[str]:
        """The ids `GET /robots` lists (those the gateway serves and those that describe
        themselves); with ``arm``, only the robots whose description names that arm."""
        ids = [r.robot_id for r in self._robots() if arm is None or r.arm == arm]
        logger.info(f"robots{f' ({arm})' if arm else ''}: {', '.join(ids) or 'none'}")
        return ids

    @keyword("Robot Description")
    def robot_description(self, robot_id: str) -> dict:
        """The description of ``robot_id`` from `GET /robots`; fails if it has none (yet)."""
        for r in self._robots():
            if r.robot_id == robot_id:
                if not r.description:
                    raise AssertionError(
                        f"robot {robot_id} has not described itself (is its sim_robot running?)"
                    )
                return r.description
        raise AssertionError(f"GET /robots does not list robot {robot_id}")

    @keyword("Link Lengths Of Robot")
    def link_lengths_of_robot(self, robot_id: str, l1: Any = None, l2: Any = None) -> list[float]:
        """[l1, l2] (m): the given ones, or (when empty) the robot's own from its description."""
        if l1 not in (None, "") and l2 not in (None, ""):
            return [float(l1), float(l2)]
        description = self.robot_description(robot_id)
        if description.get("arm") != "planar2r":
            raise AssertionError(
                f"robot {robot_id} is a {description.get('arm')}: no link lengths to train a planar model for"
            )
        lengths = [float(v) for v in description["link_lengths"]]
        logger.info(f"robot {robot_id}: link lengths {lengths} m from its description")
        return lengths

    @keyword("Line Within Reach")
    def line_within_reach(
        self,
        l1: float,
        l2: float,
        slope: float = 0.5,
        intercept: float = 0.2,
        x_min: float = -0.3,
        x_max: float = 0.6,
    ) -> dict:
        """The line y = ``slope``·x + ``intercept`` on [``x_min``, ``x_max``] (drawn for the paper's
        0.9 m arm) scaled to an arm of reach ``l1`` + ``l2``: the same line in that arm's workspace.
        Returns ``{slope, intercept, x_min, x_max}``."""
        scale = (float(l1) + float(l2)) / PAPER_REACH_M
        line = {
            "slope": float(slope),
            "intercept": float(intercept) * scale,
            "x_min": float(x_min) * scale,
            "x_max": float(x_max) * scale,
        }
        logger.info(f"line for an arm of {float(l1) + float(l2):g} m reach: {line}")
        return line
