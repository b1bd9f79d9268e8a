"""Zenoh wiring of the control loop: detections in, IK queries out, joint targets out.

The loop runs on Zenoh's own threads, with no Python thread in between: the detection callback
(declared `indirect=False`, so it runs on the thread that received the sample) decodes the
detection, lets the core decide (`ControlLoop.begin`) and sends the IK query without waiting;
pinn puts the joint target on the bus before it replies (`direct_targets`, the default), and the
reply callback (also direct) lets the core account for it (`ControlLoop.finish`), or publish the
target itself when pinn did not.
On a two-core box every hand-over between threads costs a wake-up (0.1–0.5 ms when the machine
is busy), which is most of the loop's budget. Nothing here blocks: decoding and the core's work
take tens of microseconds, `put` does not wait (congestion control: drop).

At most `MAX_IN_FLIGHT` IK queries are outstanding; a detection that arrives beyond that is
skipped (counted as `detections_superseded`): a newer image will follow within a frame.

What the gateway shows about the loop it asks over the bus, never in process: the
`loop(robot, "latency" | "state" | "goal")` queryables, answered by
`services.orchestrator.node_queries` from a worker thread of their own (`indirect=True`), off the
threads that carry detections and IK answers.

Each robot's geometry comes from its `RobotDescription` (`keys.description(robot)`, answered by its
sim_robot): a thread asks for the descriptions it lacks every `DESCRIBE_EVERY_S` and refreshes the
known ones every `REDESCRIBE_EVERY_S` (a sim_robot may come back as another arm).

With several pinn replicas, each robot's IK queries go to its home replica
(`services.common.replicas.home` over the replicas whose liveliness tokens are present): when that
replica dies its token goes, the robot's next query goes to the next replica, and the query that
was on its way ends unanswered (one IK miss, the next frame is answered). Zenoh sees a dead
replica's link close within 10 ms to a quarter second here, so a home that has left a query
unanswered for `suspect_after_s` is passed over before that (`_querier_for`). With no replica token
seen (yet), the shared key `keys.PINN_IK` is asked, which one replica of Zenoh's choosing answers.

A robot is held while a `keys.held_by` liveliness token of it is present (the ROS 2 bridge's, one
per running trajectory goal): the core then yields (`ControlLoop.hold`). A liveliness subscriber
with history sees the tokens declared before it (a restarted orchestrator), and a holder that
dies takes its token with it, so a crashed bridge never leaves the loop held.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import threading
import time
from collections import Counter
from typing import Self

import zenoh

from services.common import keys, replicas
from services.common.codec import decode
from services.common.messages import (
    Detection,
    IKRequest,
    IKResponse,
    JointTarget,
    ObstacleSet,
    RobotDescription,
    SceneEvent,
)
from services.common.presence import Presence
from services.common.robots import know_arm
from services.common.runtime import ServiceRuntime
from services.orchestrator.config import OrchestratorSettings
from services.orchestrator.goals import GoalSettings
from services.orchestrator.latency import LatencyTracker
from services.orchestrator.loop import ControlLoop, Outcome, Pending, Step
from services.orchestrator.node_queries import LoopQueries

log = logging.getLogger(__name__)


MAX_IN_FLIGHT = 4
DESCRIBE_EVERY_S = 0.5
REDESCRIBE_EVERY_S = 5.0


class LoopNode:
    """The orchestrator's loop on the bus. Use as a context manager inside the session's."""

    def __init__(
        self, session: zenoh.Session, runtime: ServiceRuntime, settings: OrchestratorSettings
    ) -> None:
        self.session = session
        self.runtime = runtime
        self.settings = settings
        self.robots = list(settings.robots)
        self.trackers = {robot: LatencyTracker() for robot in self.robots}
        self._outcomes: dict[str, Counter[str]] = {robot: Counter() for robot in self.robots}
        self._descriptions: dict[str, RobotDescription] = {}
        self._described = threading.Event()
        self._stopping = threading.Event()
        self._describer: threading.Thread | None = None
        self.core = ControlLoop(
            self._descriptions.get,
            ik=self._ik,
            publish=self._publish,
            record=self._record,
            stale_after_s=settings.stale_detection_s,
            camera_height_m=settings.spatial_camera_height_m,
            goals=GoalSettings(
                reach_tolerance_m=settings.reach_tolerance_m,
                hold_s=settings.hold_s,
                gate_m=settings.goal_gate_m,
            ),
            direct_targets=settings.direct_targets,
            has_obstacles=lambda robot: (
                settings.avoid_collisions and self._obstacles.get(robot, 0) > 0
            ),
        )
        self._obstacles: dict[str, int] = {}
        """robot → how many obstacles its cell holds (sim_robot's `obstacles` publications)."""
        self._querier: zenoh.Querier | None = None
        """On the shared key: used while no replica is known."""
        self._replica_queriers: dict[str, zenoh.Querier] = {}
        self._homes: dict[str, str] = {}
        """robot → the instance of its home pinn replica (recomputed when a replica comes or goes)."""
        self._alive: list[str] = []
        self._unanswered: dict[str, dict[int, float]] = {}
        """instance → its queries on their way (id → `time.monotonic()` sent): a replica whose
        oldest is older than `settings.suspect_after_s` is passed over (`_querier_for`)."""
        self._query_ids = itertools.count()
        self._pinns = Presence(session, "pinn", self._on_replicas)
        self.queries = LoopQueries(
            self.core,
            self.trackers,
            runtime,
            outcomes=self._outcome_counts,
            ik_replica=self.home_replica,
        )
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber] = []
        self._queryables: list[zenoh.Queryable] = []
        self._lock = threading.Lock()
        self._in_flight = 0
        self._drained = threading.Condition(self._lock)
        self._ik_errors_logged = 0

    # ------------------------------------------------------------ lifecycle

    def _declare_ik_querier(self, key: str) -> zenoh.Querier:
        return self.session.declare_querier(
            key,
            timeout=self.settings.ik_timeout_s,
            # No consolidation: the answer is handed over as soon as it arrives.
            consolidation=zenoh.ConsolidationMode.NONE,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )

    def __enter__(self) -> Self:
        self._querier = self._declare_ik_querier(keys.PINN_IK)
        self._pinns.start()
        for robot in self.robots:
            self._publishers[robot] = self.session.declare_publisher(
                keys.joint_targets(robot), express=True, priority=zenoh.Priority.INTERACTIVE_HIGH
            )
        # Before the detections: a hold already in force is known before the first one.
        self._subscribers.append(
            self.session.liveliness().declare_subscriber(
                keys.held_by(), self._on_hold, history=True
            )
        )
        for robot in self.robots:
            handler = zenoh.handlers.Callback(self._on_detection, indirect=False)
            self._subscribers.append(
                self.session.declare_subscriber(keys.detections(robot), handler)
            )
        for robot in self.robots:
            self._subscribers.append(
                self.session.declare_subscriber(keys.scene_events(robot), self._on_scene_event)
            )
            self._subscribers.append(
                self.session.declare_subscriber(keys.obstacles(robot), self._on_obstacles)
            )
        # the sets already there (a restarted orchestrator, a cell declared before it came)
        self.session.get(
            keys.scene("*", "obstacles"),
            lambda reply: reply.ok is not None and self._on_obstacles(reply.ok),
        )
        for robot in self.robots:
            for key, callback in self.queries.routes(robot):
                self._queryables.append(self.session.declare_queryable(key, callback))
        self._describer = threading.Thread(
            target=self._describe_forever, name="describer", daemon=True
        )
        self._describer.start()
        log.info(
            "loop running for %s (IK timeout %.3f s, stale after %.3f s)",
            self.robots,
            self.settings.ik_timeout_s,
            self.settings.stale_detection_s,
        )
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stopping.set()
        if self._describer is not None:
            self._describer.join(timeout=3.0)
            self._describer = None
        for entity in (*self._queryables, *self._subscribers):
            _undeclare(entity)
        self._queryables.clear()
        self._subscribers.clear()
        self._pinns.stop()
        with self._drained:  # let the queries on their way end (answer or timeout)
            self._drained.wait_for(
                lambda: self._in_flight == 0, timeout=self.settings.ik_timeout_s + 1.0
            )
        for pub in self._publishers.values():
            _undeclare(pub)
        self._publishers.clear()
        if self._querier is not None:
            _undeclare(self._querier)
            self._querier = None
        with self._lock:
            queriers, self._replica_queriers = list(self._replica_queriers.values()), {}
        for querier in queriers:
            _undeclare(querier)

    # ------------------------------------------------------------ pinn replicas

    def _on_replicas(self, service: str, alive: list[str]) -> None:
        homes = {robot: replicas.home(robot, alive) for robot in self.robots}
        with self._lock:
            self._alive = list(alive)
            self._homes = {
                robot: instance for robot, instance in homes.items() if instance is not None
            }
        log.info("IK homes: %s", self._homes or "none (the shared key)")

    def home_replica(self, robot: str) -> str | None:
        with self._lock:
            return self._homes.get(robot)

    def _querier_for(self, robot: str) -> tuple[zenoh.Querier | None, str | None]:
        """(the querier on the robot's replica, its instance), else the shared key's (None).

        The replica is the robot's home, unless the home has left a query unanswered for longer
        than `settings.suspect_after_s`: then the robot's next choice among the others. A replica
        that died is known to be gone only once Zenoh has seen its link close (its liveliness
        token goes), which took from 10 ms to a quarter second here; every query sent to it
        meanwhile is lost, where a frame's answer is due within milliseconds. A merely slow home
        is passed over the same way, for as long as it is behind."""
        now = time.monotonic()
        with self._lock:
            instance = self._homes.get(robot)
            if instance is None:
                return self._querier, None
            oldest = min(self._unanswered.get(instance, {}).values(), default=now)
            if now - oldest > self.settings.suspect_after_s:
                fallback = replicas.home(robot, [i for i in self._alive if i != instance])
                if fallback is not None:
                    instance = fallback
            querier = self._replica_queriers.get(instance)
        if querier is None:
            querier = self._declare_ik_querier(keys.pinn_replica(instance, keys.PINN_IK))
            with self._lock:
                # Two threads may have declared one at once: keep the first, drop the other.
                kept = self._replica_queriers.setdefault(instance, querier)
            if kept is not querier:
                _undeclare(querier)
            querier = kept
        return querier, instance

    # ------------------------------------------------------------ descriptions (a thread of its own)

    def _describe_forever(self) -> None:
        last_refresh = 0.0
        while not self._stopping.is_set():
            missing = [r for r in self.robots if r not in self._descriptions]
            refresh = time.monotonic() - last_refresh >= REDESCRIBE_EVERY_S
            for robot in self.robots if refresh else missing:
                description = self._ask_description(robot)
                if description is not None:
                    if self._descriptions.get(robot) != description:
                        log.info(
                            "robot %s: %s %s",
                            robot,
                            description.arm,
                            description.link_lengths or "",
                        )
                    self._descriptions[robot] = description
            if refresh:
                last_refresh = time.monotonic()
            if all(r in self._descriptions for r in self.robots):
                self._described.set()
            self._stopping.wait(DESCRIBE_EVERY_S)

    def _ask_description(self, robot: str) -> RobotDescription | None:
        try:
            for reply in self.session.get(keys.description(robot), timeout=1.0):
                if reply.ok is not None:
                    description = decode(
                        RobotDescription, reply.ok.payload, "description", self.runtime.drops
                    )
                    if description is not None:
                        know_arm(description)
                    return description
        except ValueError as exc:  # a URDF arm's description that does not add up: not driven
            self.runtime.drops.drop("description", f"robot {robot}: {exc}")
        except Exception as exc:  # noqa: BLE001 - a closing session, an absent robot
            log.debug("description of %s: %s", robot, exc)
        return None

    def wait_described(self, timeout: float) -> bool:
        """Every robot's description is known (for tests and tools)."""
        return self._described.wait(timeout)

    # ------------------------------------------------------------ callbacks (Zenoh threads; never block)

    def _on_detection(self, sample: zenoh.Sample) -> None:
        try:
            received = time.time()
            detection = decode(Detection, sample.payload, "detections", self.runtime.drops)
            if detection is None:
                return
            if detection.robot not in self._publishers:
                self.runtime.drops.drop(
                    "detections", f"robot: {detection.robot!r} is not one of {self.robots}"
                )
                return
            self.runtime.count("detections")
            pending = self.core.begin(detection, received)
            if isinstance(pending, Step):
                self._account(detection.robot, pending)
                return
            self._send(pending)
        except Exception:  # a callback never raises
            log.exception("detection callback failed")
            self.runtime.count("loop_errors")

    def _on_scene_event(self, sample: zenoh.Sample) -> None:
        event = decode(SceneEvent, sample.payload, "scene_events", self.runtime.drops)
        if event is None or event.robot not in self._publishers:
            return
        if event.event == "removed":
            self.core.object_removed(event.robot, (event.position[0], event.position[1]))

    def _on_hold(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        parsed = keys.parse_held_by(key)
        if parsed is None or parsed[0] not in self._publishers:
            return
        robot, holder = parsed
        if sample.kind == zenoh.SampleKind.PUT:
            self.core.hold(robot, key, holder)
        else:
            self.core.release(robot, key)
        self.runtime.count("holds" if sample.kind == zenoh.SampleKind.PUT else "releases")
        log.info(
            "robot %s: %s", robot, f"held by {holder}" if self.core.held_by(robot) else "the loop's"
        )

    def _on_obstacles(self, sample) -> None:
        current = decode(ObstacleSet, sample.payload, "obstacles", self.runtime.drops)
        if current is not None and current.robot in self._publishers:
            self._obstacles[current.robot] = len(current.obstacles)

    def _send(self, pending: Pending) -> None:
        querier, instance = (
            self._querier_for(pending.detection.robot)
            if self._querier is not None
            else (None, None)
        )
        query_id = next(self._query_ids)
        with self._lock:
            if querier is None or self._in_flight >= MAX_IN_FLIGHT:
                self.runtime.count("detections_superseded")
                return
            self._in_flight += 1
            if instance is not None:
                self._unanswered.setdefault(instance, {})[query_id] = time.monotonic()
        done = threading.Lock()  # first reply or the end of the query, whichever comes first

        def finish(answer: IKResponse | None) -> None:
            if done.acquire(blocking=False):
                if instance is not None:
                    with self._lock:
                        self._unanswered.get(instance, {}).pop(query_id, None)
                try:
                    self._account(pending.detection.robot, self.core.finish(pending, answer))
                except Exception:
                    log.exception("IK reply handling failed")
                    self.runtime.count("loop_errors")

        def on_reply(reply: zenoh.Reply) -> None:
            finish(self._parse_reply(reply))

        def on_end() -> None:
            finish(None)  # no answer came before the query ended (timeout, no queryable)
            with self._drained:
                self._in_flight -= 1
                self._drained.notify_all()

        try:
            querier.get(
                zenoh.handlers.Callback(on_reply, on_end, indirect=False),
                payload=pending.request.model_dump_json(exclude_none=True).encode(),
            )
        except Exception:
            with self._drained:
                self._in_flight -= 1
                if instance is not None:  # never sent: it must not mark the replica behind
                    self._unanswered.get(instance, {}).pop(query_id, None)
                self._drained.notify_all()
            raise

    def _account(self, robot: str, step: Step) -> None:
        self.runtime.count(f"loop_{step.outcome.value}")
        if step.outcome is Outcome.PUBLISHED:  # by this process or, asked to, by pinn
            self.runtime.count("joint_targets")
        with self._lock:
            self._outcomes[robot][step.outcome.value] += 1
        if step.outcome is Outcome.INVALID:
            self.runtime.drops.drop("detections", step.reason)
        elif step.outcome in (Outcome.IK_ERROR, Outcome.IK_UNAVAILABLE):
            self._ik_errors_logged += 1
            if self._ik_errors_logged == 1 or self._ik_errors_logged % 100 == 0:
                log.warning(
                    "no joint target (%s, %d so far): %s",
                    step.outcome.value,
                    self._ik_errors_logged,
                    step.reason,
                )

    def _outcome_counts(self, robot: str) -> dict[str, int]:
        """A copy of the robot's outcome counters (for `LoopState`)."""
        with self._lock:
            return dict(self._outcomes[robot])

    # ------------------------------------------------------------ the loop's ports

    def _record(self, robot: str, stage: str, ms: float) -> None:
        self.trackers[robot].record(stage, ms)
        self.runtime.record_latency(stage, ms)

    def _parse_reply(self, reply: zenoh.Reply) -> IKResponse | None:
        """The answer of a reply; None when the reply is Zenoh's own timeout (no answer in time)."""
        if reply.ok is not None:
            try:
                return IKResponse.model_validate_json(reply.ok.payload.to_bytes())
            except Exception as exc:  # noqa: BLE001
                self.runtime.count("ik_bad_replies")
                return IKResponse(ok=False, error=f"unreadable IK answer: {exc}")
        error = reply.err.payload.to_bytes()
        if error == b"Timeout":  # Zenoh's reply when the queryable did not answer in time
            return None
        return IKResponse(ok=False, error=f"IK error reply: {error[:200]!r}")

    def _ik(self, request: IKRequest) -> IKResponse | None:
        """The blocking form (`ControlLoop.handle`), for callers outside the Zenoh callbacks."""
        querier = self._querier_for(request.robot)[0] if self._querier is not None else None
        if querier is None:
            return None
        for reply in querier.get(payload=request.model_dump_json(exclude_none=True).encode()):
            return self._parse_reply(reply)
        return None

    def _publish(self, target: JointTarget) -> None:
        publisher = self._publishers[target.robot]
        publisher.put(target.model_dump_json().encode())


def _undeclare(entity: object) -> None:
    with contextlib.suppress(Exception):  # the session may already be closing
        entity.undeclare()
