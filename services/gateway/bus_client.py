"""The gateway's bus client: every call the routes make to the other services (pinn, sim_robot,
the loop), readiness and the stats of every service. The gateway shares no process with any of
them: this is its only way in. How it asks is `services.gateway.bus_query`; the job tracker that
keeps the job store truthful is `services.gateway.job_tracker`; which services are up is a
`services.common.presence.Presence` over every service's liveliness tokens.

Calls are blocking (a Zenoh query with a timeout); the routes call them from sync handlers, which
FastAPI runs in its thread pool. `ik_async` is awaited instead, by `POST /infer` for a few targets:
no thread of the pool between the request and its answer.

pinn replicas: `POST /infer` and new training jobs go to a replica with the fewest robots at home
(`services.common.replicas.ApiTurns`, over the replicas whose liveliness tokens are present), so
that API work stays off the loop's replica when there are two; a job's status, cancel and the job
list ask every replica (only the one running a job knows it). With no replica token seen, the
shared keys are asked. `/readyz` stays 200 with fewer replicas than `pinn_replicas` alive, and
says the stack is degraded; a service whose token vanished less than `ready_debounce_s` ago still
counts as up.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Self

import zenoh

from services.common import keys, tls
from services.common.codec import DropCounter, decode
from services.common.ik_wire import IKBatch
from services.common.messages import (
    DeployRequest,
    GoalRequest,
    IKRequest,
    IKResponse,
    JobProgress,
    JobSubmit,
    LoopLatency,
    LoopLatencyQuery,
    LoopState,
    ModelList,
    Obstacle,
    ObstacleSet,
    PlaceObjectRequest,
    RemoveObjectRequest,
    RemoveObstacleRequest,
    RobotDescription,
    SceneObject,
    SceneState,
    ServiceStats,
)
from services.common.presence import Presence
from services.common.replicas import ApiTurns
from services.common.robots import know_arm, misfit
from services.gateway.bus_query import BusQueries, RemoteError, ServiceUnavailable
from services.gateway.cache import TtlCache
from services.gateway.config import GatewaySettings
from services.gateway.ik_client import IKBatchResult, IKClient
from services.gateway.job_tracker import JobTracker
from services.gateway.jobstore import JobStore

log = logging.getLogger(__name__)


TLS_CHECK_S = 60.0
"""How often `/readyz` reads the bus's certificates again for their expiry."""

DESCRIPTION_TIMEOUT_S = 0.5
"""How long the gateway waits for the sim_robots' descriptions (each answers in well under 1 ms;
a frozen one must not hold /readyz up for long)."""


@dataclass
class RobotFit:
    """One robot as the gateway sees it: its description (None until its sim_robot answered),
    the model deployed for it and, when it lacks a fitting one, why (`problem`)."""

    robot: str
    description: RobotDescription | None
    model_id: str | None
    problem: str | None


class BusClient:
    """Use as a context manager inside the session's: subscriptions are undeclared on exit."""

    def __init__(
        self,
        session: zenoh.Session,
        store: JobStore,
        settings: GatewaySettings | None = None,
        drops: DropCounter | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session = session
        self.store = store
        self.settings = settings or GatewaySettings()
        self.drops = drops or DropCounter()
        self._lock = threading.Lock()
        self.queries = BusQueries(session, self.drops)
        self.presence = Presence(session, debounce_s=self.settings.ready_debounce_s, clock=clock)
        """Every service's liveliness tokens."""
        self.jobs = JobTracker(self.queries, store, self.settings, self._api_key, clock)
        self.ik_client = IKClient(self.queries, self.settings, self.pinn_replicas, self._api_key)
        self._descriptions: dict[str, RobotDescription] = {}
        self.started_at = clock()
        self._reads: TtlCache = TtlCache(self.settings.read_cache_s)
        self._api_turns = ApiTurns(self.settings.robots)
        self._tls_checks: TtlCache = TtlCache(TLS_CHECK_S, clock)
        self._tls_logged: set[str] = set()

    # ------------------------------------------------------------ lifecycle

    def start(self) -> BusClient:
        self.presence.start()
        self.jobs.start()
        return self

    def stop(self) -> None:
        self.jobs.stop()
        self.presence.stop()
        self.queries.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------ pinn replicas

    def pinn_replicas(self) -> list[str]:
        """The instances of the pinn replicas whose liveliness tokens are present."""
        return self.presence.alive("pinn")

    def _api_key(self, key: str) -> str:
        """`key` on the replica whose turn it is for API work, or the shared key if none is known."""
        instance = self._api_turns.next(self.pinn_replicas())
        return key if instance is None else keys.pinn_replica(instance, key)

    # IK (`services.gateway.ik_client`) -------------------------------------

    def ik(self, request: IKRequest, timeout_s: float | None = None) -> IKResponse:
        return self.ik_client.solve(request, timeout_s)

    async def ik_async(self, request: IKRequest, timeout_s: float | None = None) -> IKResponse:
        return await self.ik_client.solve_async(request, timeout_s)

    def ik_batch(self, batch: IKBatch) -> IKBatchResult:
        """A binary batch solved by pinn (`IKClient.solve_batch`)."""
        return self.ik_client.solve_batch(batch)

    # jobs (`services.gateway.job_tracker`) ---------------------------------

    def submit_job(self, submit: JobSubmit) -> JobProgress:
        return self.jobs.submit(submit)

    def job_status(self, job_id: str) -> JobProgress | None:
        """What pinn says about the job; None if no pinn replica knows it."""
        return self.jobs.status(job_id)

    def cancel_job(self, job_id: str) -> JobProgress | None:
        """Cancel; pinn answers once the worker has stopped (within its grace period of seconds)."""
        return self.jobs.cancel(job_id)

    # models --------------------------------------------------------------

    def list_models(self) -> ModelList:
        raw = self.queries.query(
            "pinn", keys.pinn_models("list"), None, self.settings.bus_timeout_s
        )
        return self.queries.decode("pinn", ModelList, raw, "model_list")

    def deploy_model(self, model_id: str, robot_id: str) -> ModelList:
        raw = self.queries.query(
            "pinn",
            keys.pinn_models("deploy"),
            DeployRequest(model_id=model_id, robot_id=robot_id),
            self.settings.bus_timeout_s,
        )
        return self.queries.decode("pinn", ModelList, raw, "model_list")

    def model_plot(self, model_id: str, name: str) -> bytes:
        return self.queries.query(
            "pinn",
            keys.pinn_models("plot"),
            {"model_id": model_id, "name": name},
            self.settings.bus_timeout_s,
        )

    # scene ---------------------------------------------------------------

    def scene_state(self, robot: str, cached: bool = False) -> SceneState:
        """The scene; `cached`: at most `read_cache_s` old (the read routes), so that HTTP load
        never becomes query load on the sim."""
        if cached:
            return self._reads.get(("scene", robot), lambda: self.scene_state(robot))
        raw = self.queries.query(
            "sim_robot", keys.scene(robot, "state"), None, self.settings.bus_timeout_s
        )
        return self.queries.decode("sim_robot", SceneState, raw, "scene_state")

    def place_object(self, robot: str, request: PlaceObjectRequest) -> SceneObject:
        try:
            raw = self.queries.query(
                "sim_robot", keys.scene(robot, "place"), request, self.settings.bus_timeout_s
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self.queries.decode("sim_robot", SceneObject, raw, "scene_object")

    def remove_object(self, robot: str, object_id: str) -> SceneObject:
        try:
            raw = self.queries.query(
                "sim_robot",
                keys.scene(robot, "remove"),
                RemoveObjectRequest(object_id=object_id),
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self.queries.decode("sim_robot", SceneObject, raw, "scene_object")

    def obstacles(self, robot: str) -> ObstacleSet:
        raw = self.queries.query(
            "sim_robot", keys.scene(robot, "obstacles"), None, self.settings.bus_timeout_s
        )
        return self.queries.decode("sim_robot", ObstacleSet, raw, "obstacles")

    def add_obstacle(self, robot: str, obstacle: Obstacle) -> Obstacle:
        try:
            raw = self.queries.query(
                "sim_robot",
                keys.scene(robot, "obstacle_add"),
                obstacle,
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self.queries.decode("sim_robot", Obstacle, raw, "obstacle")

    def remove_obstacle(self, robot: str, obstacle_id: str) -> Obstacle:
        try:
            raw = self.queries.query(
                "sim_robot",
                keys.scene(robot, "obstacle_remove"),
                RemoveObstacleRequest(obstacle_id=obstacle_id),
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self.queries.decode("sim_robot", Obstacle, raw, "obstacle")

    # the loop --------------------------------------------------------------

    def loop_latency(self, robot: str, window_s: float | None = None) -> LoopLatency:
        raw = self.queries.query(
            "orchestrator",
            keys.loop(robot, "latency"),
            LoopLatencyQuery(window_s=window_s),
            self.settings.bus_timeout_s,
        )
        return self.queries.decode("orchestrator", LoopLatency, raw, "loop_latency")

    def loop_goal(
        self, robot: str, position: list[float] | None, object_id: str | None
    ) -> LoopState:
        try:
            raw = self.queries.query(
                "orchestrator",
                keys.loop(robot, "goal"),
                GoalRequest(position=position, object_id=object_id),
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("loop", robot))
        return self.queries.decode("orchestrator", LoopState, raw, "loop_state")

    def loop_state(self, robot: str, cached: bool = False) -> LoopState:
        if cached:
            return self._reads.get(("loop", robot), lambda: self.loop_state(robot))
        raw = self.queries.query(
            "orchestrator", keys.loop(robot, "state"), None, self.settings.bus_timeout_s
        )
        return self.queries.decode("orchestrator", LoopState, raw, "loop_state")

    # robot descriptions ------------------------------------------------------

    def descriptions(self, timeout_s: float = DESCRIPTION_TIMEOUT_S) -> dict[str, RobotDescription]:
        """robot → description of every sim_robot that answers now (`keys.description("*")`)."""
        out: dict[str, RobotDescription] = {}
        for ok, raw in self.queries.every_reply(keys.description("*"), None, timeout_s):
            d = decode(RobotDescription, raw, "description", self.drops) if ok else None
            if d is None:
                continue
            try:
                know_arm(d)  # a URDF arm: its top view and fit checks work from here on
            except ValueError as exc:
                self.drops.drop("description", f"robot {d.robot}: {exc}")
                continue
            out[d.robot] = d
        with self._lock:
            self._descriptions.update(out)
        return out

    def description(self, robot: str) -> RobotDescription | None:
        """The robot's description, or the last one heard while its sim_robot does not answer."""
        answered = self.descriptions().get(robot)
        if answered is not None:
            return answered
        with self._lock:
            return self._descriptions.get(robot)

    def fleet(self, models: ModelList | None) -> list[RobotFit]:
        """Every robot the gateway serves and every one that describes itself, with whether the
        model deployed for it fits (`models` None: pinn could not be asked)."""
        answered = self.descriptions()
        with self._lock:
            known = dict(self._descriptions)
        robots = list(self.settings.robots) + sorted(
            r for r in answered if r not in self.settings.robots
        )
        infos = {m.model_id: m for m in models.models} if models is not None else {}
        out = []
        for robot in robots:
            description = known.get(robot)
            model_id = models.deployed.get(robot) if models is not None else None
            problem = None
            if models is not None and not model_id:
                problem = f"none deployed for robot {robot}"
            elif model_id in infos and description is not None:
                why = misfit(infos[model_id].robot, description)
                if why is not None:
                    problem = f"{model_id} deployed for robot {robot} does not fit it: {why}"
            out.append(RobotFit(robot, description, model_id or None, problem))
        return out

    # readiness -----------------------------------------------------------

    def services_alive(self) -> dict[str, bool]:
        """Each expected service → whether a token of it is present (or vanished within the debounce)."""
        return {service: self.presence.present(service) for service in keys.SERVICES}

    def degraded(self) -> list[str]:
        """What the stack runs short of while still ready: a pinn replica gone, a certificate of
        the bus's TLS folder expiring within `tls.EXPIRY_WARNING_DAYS` (or unusable)."""
        out = []
        alive = self.pinn_replicas()
        expected = self.settings.pinn_replicas
        if 0 < len(alive) < expected:
            out.append(f"pinn: {len(alive)} of {expected} replicas alive ({', '.join(alive)})")
        return out + self._certificate_warnings()

    def _certificate_warnings(self) -> list[str]:
        """`tls.folder_warnings` of the bus's TLS folder, read at most once a minute (a TLS
        handshake in memory per identity), each new warning logged once."""
        tls_dir = self.settings.zenoh_tls_dir
        if not tls_dir:
            return []
        warnings = self._tls_checks.get(
            "folder", lambda: tls.folder_warnings(Path(tls_dir), datetime.now(UTC))
        )
        with self._lock:
            new = [w for w in warnings if w not in self._tls_logged]
            self._tls_logged.update(new)
        for warning in new:
            log.warning("%s", warning)
        return list(warnings)

    def zenoh_connected(self) -> bool:
        try:
            if self.session.is_closed():
                return False
            return bool(
                list(self.session.info.routers_zid()) or list(self.session.info.peers_zid())
            )
        except Exception:  # noqa: BLE001
            return False

    def readiness(self) -> list[str]:
        """What keeps the stack from being ready; empty when it is ready."""
        missing: list[str] = []
        if not self.zenoh_connected():
            missing.append("zenoh: not connected to a router or peer")
        for service, alive in self.services_alive().items():
            if not alive:
                missing.append(f"service {service}: no liveliness token")
        try:
            models = self.list_models()
        except (ServiceUnavailable, RemoteError) as exc:
            missing.append(f"model: cannot list models ({exc})")
        else:
            missing.extend(f"model: {fit.problem}" for fit in self.fleet(models) if fit.problem)
        return missing

    # stats ---------------------------------------------------------------

    def service_stats(self, timeout_s: float = 1.0) -> list[ServiceStats]:
        """`ServiceStats` of every service that answers, one per (service, instance)."""
        out: dict[tuple[str, str], ServiceStats] = {}
        for ok, raw in self.queries.every_reply(keys.stats(), None, timeout_s):
            stats = decode(ServiceStats, raw, "service_stats", self.drops) if ok else None
            if stats is not None:
                out[(stats.service, stats.instance)] = stats
        return list(out.values())
