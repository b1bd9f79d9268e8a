"""A console test's cell: real sim_robots (PyBullet DIRECT) of a planar and a spatial arm on the
test's router, the loop's state played by the test, and a reader of a robot's top-view stream."""

from __future__ import annotations

import json
import threading
import time
from contextlib import contextmanager
from typing import Self

import httpx

from services.common import keys
from services.common.codec import encode
from services.common.messages import LoopState
from tests.conftest import wait_until
from tests.sim_robot.test_node import node_running


class PlayedLoop:
    """The orchestrator's `loop/state` answer of each robot, with the blocked points the test
    sets (the real loop's blocked case needs a spatial arm's IK among obstacles: that is
    tests/orchestrator/test_loop.py; here it is what the console shows of it)."""

    def __init__(self, session, robots: list[str]) -> None:
        self.blocked: dict[str, list[list[float]]] = {robot: [] for robot in robots}
        self._queryables = [
            session.declare_queryable(
                keys.loop(robot, "state"),
                lambda query, robot=robot: query.reply(query.key_expr, encode(self.state(robot))),
            )
            for robot in robots
        ]

    def state(self, robot: str) -> LoopState:
        points = [list(p) for p in self.blocked[robot]]
        return LoopState(robot=robot, stamp=time.time(), unreachable=points, blocked=points)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        for queryable in self._queryables:
            queryable.undeclare()


@contextmanager
def cell(client_settings, session):
    """A planar arm0 and a spatial (iiwa) arm1, each a real sim_robot node (PyBullet DIRECT) on
    the test's router, and their loop's state played."""
    with (
        node_running(client_settings, instance="s0", camera_rate_hz=5.0),
        node_running(
            client_settings, robot_id="arm1", arm="kuka_iiwa", instance="s1", camera_rate_hz=5.0
        ),
        PlayedLoop(session, ["arm0", "arm1"]) as loop,
    ):
        yield loop


class SceneEvents:
    """The `scene` events of one robot's top-view stream, read on a thread while the test acts,
    each with when it arrived (monotonic s)."""

    def __init__(self, base_url: str, robot: str) -> None:
        self.base_url, self.robot = base_url, robot
        self.scenes: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)

    def _read(self) -> None:
        with (
            httpx.Client(base_url=self.base_url, timeout=10) as client,
            client.stream("GET", f"/robots/{self.robot}/events") as stream,
        ):
            event = None
            for line in stream.iter_lines():
                if self._stop.is_set():
                    return
                if line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: ") and event == "scene":
                    self.scenes.append((time.monotonic(), json.loads(line[6:])))

    def first(self, predicate, after: float, timeout: float = 10.0) -> tuple[float, dict]:
        """The first scene that arrived after `after` and satisfies `predicate`."""
        return wait_until(
            lambda: next(
                ((t, s) for t, s in list(self.scenes) if t > after and predicate(s)), None
            ),
            timeout=timeout,
            what=f"a scene of {self.robot} as expected",
        )

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
