"""Robot Framework keywords for several robots: which robots the gateway knows (`GET /robots`), their
descriptions, their link lengths, and the paper's line scaled to an arm's reach.

    Library    FleetKeywords.py    base_url=${BASE_URL}    api_token=${API_TOKEN}

A library of its own beside `PinnbotLibrary.py` (which drives one robot's train → deploy → reach):
`rpa/fleet.robot` runs that flow for every robot listed, and `rpa/pipeline.robot` takes its link
lengths from the robot's description when none are given.
"""

from __future__ import annotations

from typing import Any

import httpx
from robot.api import logger
from robot.api.deco import keyword, library

PAPER_REACH_M = 0.9
"""The paper's arm (0.5 + 0.4 m), whose workspace the default line was drawn in."""


@library(scope="GLOBAL", auto_keywords=False)
class FleetKeywords:
    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8080",
        api_token: str | None = None,
        request_timeout: float = 10.0,
    ) -> None:
        headers = {"Accept": "application/json"}
        if api_token:
            headers["Authorization"] = f"Bearer {api_token}"
        self._client = httpx.Client(
            base_url=base_url.rstrip("/"), headers=headers, timeout=request_timeout
        )

    def _robots(self) -> list[dict]:
        try:
            response = self._client.get("/robots")
        except httpx.HTTPError as exc:
            raise AssertionError(f"GET /robots: {type(exc).__name__}: {exc}") from None
        if response.status_code != 200:
            raise AssertionError(
                f"GET /robots answered {response.status_code}: {response.text[:500]}"
            )
        return list(response.json().get("robots") or [])

    @keyword("Robot Ids")
    def robot_ids(self, arm: str | None = None) -> list[str]:
        """The ids `GET /robots` lists (those the gateway serves and those that describe
        themselves); with ``arm``, only the robots whose description names that arm."""
        robots = self._robots()
        ids = [
            r["robot_id"]
            for r in robots
            if arm is None or (r.get("description") or {}).get("arm") == arm
        ]
        logger.info(f"robots{f' ({arm})' if arm else ''}: {', '.join(ids) or 'none'}")
        return ids

    @keyword("Robot Description")
    def robot_description(self, robot_id: str) -> dict:
        """The description of ``robot_id`` from `GET /robots`; fails if it has none (yet)."""
        for r in self._robots():
            if r["robot_id"] == robot_id:
                if not r.get("description"):
                    raise AssertionError(
                        f"robot {robot_id} has not described itself (is its sim_robot running?)"
                    )
                return r["description"]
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

    def close(self) -> None:
        self._client.close()
