"""What the gateway asks the loop over the bus, never in process, answered from the node's state.

- `loop(robot, "latency")`: the per-stage latency (`LoopLatencyQuery` → `LoopLatency`, over the
  last `window_s` seconds if asked);
- `loop(robot, "state")`: the last detection, target, goal, outcome counters and who holds the
  robot in the loop's stead, if anyone (`LoopState`);
- `loop(robot, "goal")`: takes a chosen goal (`GoalRequest`), answers the state after it.

`LoopNode` declares them with its other entities; Zenoh answers them from a worker thread of
their own (`indirect=True`), off the threads that carry detections and IK answers. A bad query is
answered with an error naming the field (422) and counted as dropped (`loop_<verb>`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable

import zenoh
from pydantic import ValidationError

from services.common import keys
from services.common.codec import encode, to_bytes, validation_summary
from services.common.messages import (
    GoalRequest,
    GoalStatus,
    LoopLatency,
    LoopLatencyQuery,
    LoopState,
    StageLatency,
)
from services.common.runtime import ServiceRuntime
from services.orchestrator.latency import LatencyTracker
from services.orchestrator.loop import ControlLoop

log = logging.getLogger(__name__)


class LoopQueries:
    """The queryables' callbacks, by key (`routes`), over the node's core, latency trackers,
    outcome counters (`outcomes`: a copy of a robot's) and IK homes (`ik_replica`)."""

    def __init__(
        self,
        core: ControlLoop,
        trackers: dict[str, LatencyTracker],
        runtime: ServiceRuntime,
        *,
        outcomes: Callable[[str], dict[str, int]],
        ik_replica: Callable[[str], str | None],
    ) -> None:
        self.core = core
        self.trackers = trackers
        self.runtime = runtime
        self._outcomes = outcomes
        self._ik_replica = ik_replica

    def routes(self, robot: str) -> list[tuple[str, Callable[[zenoh.Query], None]]]:
        """(key, callback) of each queryable of `robot`."""
        answers: tuple[tuple[str, Callable[[str, bytes], bytes]], ...] = (
            ("latency", self._latency_answer),
            ("state", self._state_answer),
            ("goal", self._goal_answer),
        )
        return [
            (keys.loop(robot, verb), self._queryable(robot, verb, answer))
            for verb, answer in answers
        ]

    def latency(self, robot: str, window_s: float | None = None) -> LoopLatency:
        summary = self.trackers[robot].summary(window_s)
        return LoopLatency(
            robot=robot,
            stamp=time.time(),
            window_s=window_s,
            stages={stage: StageLatency(**values) for stage, values in summary.items()},
        )

    def state(self, robot: str) -> LoopState:
        world = self.core.last_world_target(robot)
        goals = self.core.goals(robot)
        outcomes = self._outcomes(robot)
        goal = goals.goal
        return LoopState(
            robot=robot,
            stamp=time.time(),
            last_detection=self.core.last_detection(robot),
            last_target=self.core.last_target(robot),
            last_world_target=list(world) if world is not None else None,
            outcomes=outcomes,
            goal=None
            if goal is None
            else GoalStatus(
                position=list(goal.position),
                status=goal.status,
                since=goal.since,
                requested=goal.requested,
                object_id=goal.object_id,
            ),
            done=[list(p) for p in goals.done],
            unreachable=[list(p) for p in goals.unreachable],
            blocked=[list(p) for p in goals.blocked],
            reached=goals.reached,
            skipped=goals.skipped,
            ik_replica=self._ik_replica(robot),
            held_by=self.core.held_by(robot),
        )

    def _goal_answer(self, robot: str, raw: bytes) -> bytes:
        request = GoalRequest.model_validate_json(raw or b"{}")
        position = None if request.position is None else (request.position[0], request.position[1])
        self.core.request_goal(robot, position, request.object_id)
        log.info(
            "goal of %s: %s",
            robot,
            "nearest first" if position is None else f"{request.object_id or ''} at {position}",
        )
        return encode(self.state(robot))

    def _latency_answer(self, robot: str, raw: bytes) -> bytes:
        query = LoopLatencyQuery.model_validate_json(raw) if raw.strip() else LoopLatencyQuery()
        return encode(self.latency(robot, query.window_s))

    def _state_answer(self, robot: str, raw: bytes) -> bytes:
        return encode(self.state(robot))

    def _queryable(
        self, robot: str, verb: str, answer: Callable[[str, bytes], bytes]
    ) -> Callable[[zenoh.Query], None]:
        """A queryable callback: a bad query is answered with an error naming the field, and counted."""

        def callback(query: zenoh.Query) -> None:
            try:
                raw = to_bytes(query.payload) if query.payload is not None else b""
                query.reply(query.key_expr, answer(robot, raw))
            except ValidationError as exc:
                reason = validation_summary(exc)
                self.runtime.drops.drop(f"loop_{verb}", reason)
                _reply_err(query, reason, 422)
            except Exception as exc:  # a callback never raises
                log.exception("loop/%s query failed", verb)
                _reply_err(query, f"internal error: {type(exc).__name__}", 500)

        return callback


def _reply_err(query: zenoh.Query, message: str, status: int) -> None:
    with contextlib.suppress(Exception):  # the query may have timed out meanwhile
        query.reply_err(json.dumps({"error": message, "status": status}).encode())
