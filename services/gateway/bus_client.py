"""The gateway's bus client: every call the routes make to the other services (pinn, sim_robot,
the loop), the job tracker that keeps the job store truthful, readiness and the stats of every
service. The gateway shares no process with any of them: this is its only way in.

Calls are blocking (a Zenoh query with a timeout); the routes call them from sync handlers, which
FastAPI runs in its thread pool.

Job tracking: progress publications of every job are merged into the store as they arrive, and a
reconciler asks the pinn service about every job the store still holds as queued or running — at
start and then every `reconcile_interval_s`. A job pinn does not know (its worker vanished, e.g.
pinn restarted) is failed with that reason at once; a job pinn cannot be asked about is failed once
pinn has been unreachable for `job_grace_s`; a job pinn still runs is tracked again. The same pass
picks up a final status whose publication was lost while the gateway was down.

pinn replicas: `POST /infer` and new training jobs go to a replica with the fewest robots at home
(`services.common.replicas.ApiTurns`, over the replicas whose liveliness tokens are present), so
that API work stays off the loop's replica when there are two; a job's status, cancel and the job
list ask every replica (only the one running a job knows it). With no replica token seen, the
shared keys are asked. `/readyz` stays 200 with fewer replicas than `pinn_replicas` alive, and
says the stack is degraded.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Self

import numpy as np
import zenoh
from pydantic import BaseModel, ValidationError

from services.common import ik_wire, keys, tls
from services.common.codec import DropCounter, decode, encode, to_bytes, validation_summary
from services.common.ik_wire import IKBatch, IKBatchAnswer
from services.common.messages import (
    DeployRequest,
    GoalRequest,
    IKRequest,
    IKResponse,
    JobProgress,
    JobQuery,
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
from services.common.replicas import ApiTurns, least_loaded
from services.common.robots import know_arm, misfit
from services.gateway.cache import TtlCache
from services.gateway.config import GatewaySettings
from services.gateway.ik_chunks import chunk_bounds, run_chunks
from services.gateway.jobstore import JobRecord, JobStore

log = logging.getLogger(__name__)


ZENOH_TIMEOUT_REPLY = b"Timeout"
"""The error reply Zenoh itself delivers when a matching queryable did not answer within the
query's timeout: the service is unavailable (503), not an error of the service (502)."""

CANCEL_EXTRA_TIMEOUT_S = 10.0
"""pinn answers a cancel once the worker has stopped, after up to its `cancel_grace_s` (3 s) +
`node_verbs.CANCEL_REPLY_SLACK_S` (5 s)."""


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


def _joined(parts: list[IKBatchAnswer]) -> IKBatchAnswer:
    """The chunks' answers as one, in order."""
    orientation = [p.orientation_error_rad for p in parts]
    return IKBatchAnswer(
        joint_positions=np.concatenate([p.joint_positions for p in parts]),
        reachable=np.concatenate([p.reachable for p in parts]),
        position_error_m=np.concatenate([p.position_error_m for p in parts]),
        orientation_error_rad=None
        if any(o is None for o in orientation)
        else np.concatenate(orientation),  # type: ignore[arg-type]
        model_id=parts[0].model_id,
        replica=",".join(sorted({p.replica for p in parts})),
        elapsed_ms=sum(p.elapsed_ms for p in parts),
    )


class ServiceUnavailable(Exception):
    """No service answered the query in time."""

    def __init__(self, service: str, what: str, timeout_s: float) -> None:
        super().__init__(f"the {service} service did not answer {what} within {timeout_s:g} s")
        self.service = service


class RemoteError(Exception):
    """A service answered with an error (`{"error", "field", "status"}` JSON, or plain text)."""

    def __init__(
        self, service: str, message: str, field: str | None = None, status: int | None = None
    ) -> None:
        super().__init__(message)
        self.service = service
        self.message = message
        self.field = field
        self.status = status

    @classmethod
    def from_payload(cls, service: str, payload: bytes) -> RemoteError:
        try:
            body = json.loads(payload)
        except ValueError:
            body = None
        if not isinstance(body, dict):
            return cls(service, payload.decode(errors="replace")[:500] or "error")
        status = body.get("status")
        return cls(
            service,
            str(body.get("error") or body.get("detail") or "error")[:500],
            field=str(body["field"]) if body.get("field") else None,
            status=status if isinstance(status, int) else None,
        )


class IKRefused(Exception):
    """pinn refused a binary batch (`ok: false`): `response` says why, naming the column."""

    def __init__(self, response: IKResponse) -> None:
        super().__init__(response.error)
        self.response = response


@dataclass
class IKBatchResult:
    """A binary batch's answer, reassembled in order: the joints of every row, which replicas
    answered, in how many chunks; `answer.elapsed_ms` is pinn's solve time summed over them."""

    answer: IKBatchAnswer
    chunks: int
    replicas: list[str]


@dataclass
class _Presence:
    alive: set[str] = field(default_factory=set)
    gone_at: dict[str, float] = field(default_factory=dict)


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
        self._clock = clock
        self._lock = threading.Lock()
        self._presence: dict[str, _Presence] = {}
        self._descriptions: dict[str, RobotDescription] = {}
        self._submitting: set[str] = set()
        self._unreachable_since: float | None = None
        self._adopted = False
        self._stop = threading.Event()
        self._reconciler: threading.Thread | None = None
        self._progress_sub = None
        self._liveliness_sub = None
        self.started_at = clock()
        self._reads: TtlCache = TtlCache(self.settings.read_cache_s)
        self._api_turns = ApiTurns(self.settings.robots)
        self._tls_checks: TtlCache = TtlCache(TLS_CHECK_S, clock)
        self._tls_logged: set[str] = set()

    # ------------------------------------------------------------ lifecycle

    def start(self) -> BusClient:
        self._liveliness_sub = self.session.liveliness().declare_subscriber(
            keys.alive(), self._on_liveliness, history=True
        )
        self._progress_sub = self.session.declare_subscriber(
            keys.pinn_job_progress("*"), self._on_progress
        )
        self._reconciler = threading.Thread(
            target=self._reconcile_forever, name="job-reconciler", daemon=True
        )
        self._reconciler.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._reconciler is not None:
            self._reconciler.join(timeout=self.settings.bus_timeout_s + 2)
            self._reconciler = None
        for sub in (self._progress_sub, self._liveliness_sub):
            if sub is not None:
                with contextlib.suppress(Exception):  # the session may already be closing
                    sub.undeclare()
        self._progress_sub = self._liveliness_sub = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------ queries

    def _query(
        self, service: str, key: str, message: BaseModel | dict | bytes | None, timeout_s: float
    ) -> bytes:
        """The payload of the first answer; `RemoteError` for an error answer, `ServiceUnavailable` for none."""
        if isinstance(message, BaseModel):
            payload = encode(message)
        elif isinstance(message, bytes):
            payload = message
        elif message is None:
            payload = None
        else:
            payload = json.dumps(message).encode()
        try:
            replies = self.session.get(key, payload=payload, timeout=timeout_s)
            for reply in replies:
                if reply.ok is not None:
                    return to_bytes(reply.ok.payload)
                error = to_bytes(reply.err.payload)
                if error == ZENOH_TIMEOUT_REPLY:
                    break  # a queryable matched but did not answer in time (e.g. a frozen process)
                raise RemoteError.from_payload(service, error)
        except (RemoteError, ServiceUnavailable):
            raise
        except Exception as exc:  # noqa: BLE001 - a closed or broken session means "not reachable"
            log.warning("query %s failed: %s", key, exc)
        raise ServiceUnavailable(service, key, timeout_s)

    def _every_reply(
        self, key: str, payload: bytes | None, timeout_s: float
    ) -> Iterator[tuple[bool, bytes]]:
        """(ok, payload) of each reply of every queryable on `key` (every pinn replica, every
        sim_robot, every service), as they come; nothing more once the session fails. Without
        consolidation NONE the replies on one (wildcard) key would be merged into one."""
        try:
            replies = self.session.get(
                key,
                payload=payload,
                timeout=timeout_s,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            for reply in replies:
                if reply.ok is not None:
                    yield True, to_bytes(reply.ok.payload)
                else:
                    yield False, to_bytes(reply.err.payload)
        except Exception as exc:  # noqa: BLE001 - a closed or broken session: nobody answers
            log.warning("query %s failed: %s", key, exc)

    def _query_every(
        self, service: str, key: str, message: BaseModel, timeout_s: float
    ) -> bytes | None:
        """Ask every queryable on `key` (every pinn replica): the first answer; None when every
        one that answered said 404; `RemoteError` for another error; `ServiceUnavailable` for no
        answer at all."""
        errors: list[RemoteError] = []
        for ok, raw in self._every_reply(key, encode(message), timeout_s):
            if ok:
                return raw
            if raw != ZENOH_TIMEOUT_REPLY:
                errors.append(RemoteError.from_payload(service, raw))
        if not errors:
            raise ServiceUnavailable(service, key, timeout_s)
        other = next((e for e in errors if e.status != 404), None)
        if other is not None:
            raise other
        return None

    def pinn_replicas(self) -> list[str]:
        """The instances of the pinn replicas whose liveliness tokens are present."""
        with self._lock:
            presence = self._presence.get("pinn")
            return sorted(presence.alive) if presence is not None else []

    def _api_key(self, key: str) -> str:
        """`key` on the replica whose turn it is for API work, or the shared key if none is known."""
        instance = self._api_turns.next(self.pinn_replicas())
        return key if instance is None else keys.pinn_replica(instance, key)

    def _decode(self, service: str, model: type[BaseModel], raw: bytes, kind: str):
        try:
            return model.model_validate_json(raw)
        except ValidationError as exc:
            self.drops.drop(kind, validation_summary(exc))
            raise RemoteError(
                service, f"malformed {kind} answer: {validation_summary(exc)}"
            ) from exc

    # IK ------------------------------------------------------------------

    def ik(self, request: IKRequest, timeout_s: float | None = None) -> IKResponse:
        n = len(request.targets or request.relative_targets or [])
        # A full batch of 65,536 targets takes the pinn service a while longer than one target.
        timeout = timeout_s if timeout_s is not None else self.settings.infer_timeout_s + n / 20_000
        raw = self._query("pinn", self._api_key(keys.PINN_IK_API), request, timeout)
        return self._decode("pinn", IKResponse, raw, "ik_response")

    def ik_batch(self, batch: IKBatch) -> IKBatchResult:
        """A binary batch (`services.common.ik_wire`) solved by pinn: one message up to
        `infer_chunk_rows` rows (to the replica whose API turn it is), else chunks of nearly
        equal size on every live replica at once, `infer_chunks_in_flight` per replica, answered
        in order (`services.gateway.ik_chunks`). A replica that does not answer a chunk gets no
        more, and its chunk goes to another; none left: `ServiceUnavailable`. A refusal of pinn
        raises `IKRefused`, an unreadable answer `RemoteError`. Without `model_id`, every chunk
        is solved by the same model: a chunk answered by another (a deploy landed mid-batch) is
        solved again by the first chunk's."""
        bounds = chunk_bounds(batch.rows, self.settings.infer_chunk_rows)
        in_flight = self.settings.infer_chunks_in_flight
        rows = max(b - a for a, b in bounds)
        timeout = (
            self.settings.infer_timeout_s + (in_flight if len(bounds) > 1 else 1) * rows / 20_000
        )

        def solve(key: str, part: IKBatch) -> IKBatchAnswer:
            raw = self._query("pinn", key, ik_wire.encode_request(part), timeout)
            return self._batch_answer(raw, part.rows)

        if len(bounds) == 1:
            answer = solve(self._api_key(keys.PINN_IK_API), batch)
            return IKBatchResult(answer, 1, [answer.replica])
        alive = self.pinn_replicas()
        first = least_loaded(self.settings.robots, alive)
        order = first + [r for r in alive if r not in first]
        targets = {r: keys.pinn_replica(r, keys.PINN_IK_API) for r in order} or {
            "shared": keys.PINN_IK_API
        }
        parts, _ = run_chunks(
            len(bounds),
            list(targets),
            lambda worker, i: solve(targets[worker], batch.rows_between(*bounds[i])),
            in_flight=in_flight,
            retryable=(ServiceUnavailable,),
        )
        if batch.model_id is None and len({p.model_id for p in parts}) > 1:
            pinned = IKBatch(**{**batch.__dict__, "model_id": parts[0].model_id})
            for i, part in enumerate(parts):
                if part.model_id != parts[0].model_id:
                    parts[i] = solve(
                        self._api_key(keys.PINN_IK_API), pinned.rows_between(*bounds[i])
                    )
        return IKBatchResult(_joined(parts), len(parts), sorted({p.replica for p in parts}))

    def _batch_answer(self, raw: bytes, rows: int) -> IKBatchAnswer:
        if not ik_wire.is_wire(raw):
            response = self._decode("pinn", IKResponse, raw, "ik_response")
            if not response.ok:
                raise IKRefused(response)
            raise RemoteError("pinn", "a JSON answer to a binary batch")
        try:
            answer = ik_wire.decode_answer(raw)
        except ik_wire.WireError as exc:
            self.drops.drop("ik_batch_answer", str(exc))
            raise RemoteError("pinn", f"malformed binary IK answer: {exc}") from exc
        if answer.rows != rows:
            raise RemoteError("pinn", f"pinn answered {answer.rows} rows for {rows} targets")
        return answer

    # jobs ----------------------------------------------------------------

    def submit_job(self, submit: JobSubmit) -> JobProgress:
        with self._lock:
            self._submitting.add(submit.job_id)
        try:
            raw = self._query(
                "pinn", self._api_key(keys.pinn_jobs("submit")), submit, self.settings.bus_timeout_s
            )
            progress = self._decode("pinn", JobProgress, raw, "job_progress")
            self.store.apply(progress)
            return progress
        finally:
            with self._lock:
                self._submitting.discard(submit.job_id)

    def job_status(self, job_id: str) -> JobProgress | None:
        """What pinn says about the job; None if no pinn replica knows it."""
        raw = self._query_every(
            "pinn", keys.pinn_jobs("status"), JobQuery(job_id=job_id), self.settings.bus_timeout_s
        )
        if raw is None:
            return None
        return self._decode("pinn", JobProgress, raw, "job_progress")

    def cancel_job(self, job_id: str) -> JobProgress | None:
        """Cancel; pinn answers once the worker has stopped (within its grace period of seconds)."""
        raw = self._query_every(
            "pinn",
            keys.pinn_jobs("cancel"),
            JobQuery(job_id=job_id),
            self.settings.bus_timeout_s + CANCEL_EXTRA_TIMEOUT_S,
        )
        if raw is None:
            return None
        progress = self._decode("pinn", JobProgress, raw, "job_progress")
        self.store.apply(progress)
        return progress

    def pinn_jobs(self) -> list[JobProgress]:
        """The jobs every pinn replica knows, merged (each job runs on one replica)."""
        timeout = self.settings.bus_timeout_s
        answers = [
            raw for ok, raw in self._every_reply(keys.pinn_jobs("list"), None, timeout) if ok
        ]
        if not answers:
            raise ServiceUnavailable("pinn", keys.pinn_jobs("list"), timeout)
        jobs: dict[str, JobProgress] = {}
        for raw in answers:
            try:
                items = json.loads(raw)
                if isinstance(items, dict):
                    items = items.get("jobs", [])
                for item in items:
                    progress = JobProgress.model_validate(item)
                    jobs[progress.job_id] = progress
            except (ValueError, ValidationError, TypeError) as exc:
                self.drops.drop("job_list", str(exc)[:200])
                raise RemoteError("pinn", "malformed job list answer") from exc
        return list(jobs.values())

    def _on_progress(self, sample: zenoh.Sample) -> None:
        progress = decode(JobProgress, sample.payload, "job_progress", self.drops)
        if progress is None:
            return
        try:
            # A job pinn runs that the gateway never accepted (its first-start default model) is
            # recorded too, so that GET /train lists every job.
            self.store.apply(progress, robot_id=self.settings.robots[0], adopt=True)
        except Exception as exc:  # noqa: BLE001 - a callback must never raise
            log.warning("could not record progress of %s: %s", progress.job_id, exc)

    def adopt_pinn_jobs(self) -> int:
        """Record the jobs pinn knows and the store does not (its first-start default model, jobs
        accepted while this gateway was down); how many were recorded."""
        known = self.pinn_jobs()
        adopted = 0
        for progress in known:
            if (
                self.store.get(progress.job_id) is None
                and self.store.apply(progress, robot_id=self.settings.robots[0], adopt=True)
                is not None
            ):
                adopted += 1
        return adopted

    def reconcile_once(self) -> list[JobRecord]:
        """One pass over the store's unfinished jobs (see the module doc); the jobs it changed."""
        changed: list[JobRecord] = []
        if not self._adopted:
            try:
                self.adopt_pinn_jobs()
                self._adopted = True
            except (ServiceUnavailable, RemoteError):
                pass
        active = self.store.active()
        if not active:
            self._unreachable_since = None
            return changed
        with self._lock:
            submitting = set(self._submitting)
        # A job recorded a moment ago may not have reached pinn yet (the route records it, then
        # submits it): pinn not knowing it proves nothing until a submit could have answered.
        young = time.time() - (self.settings.bus_timeout_s + 1.0)
        submitting |= {job.job_id for job in active if job.created > young}
        reachable = asked = False
        now = self._clock()
        for job in active:
            if job.job_id in submitting:
                continue
            asked = True
            try:
                progress = self.job_status(job.job_id)
            except ServiceUnavailable:
                continue
            except RemoteError as exc:
                log.warning("status of %s: %s", job.job_id, exc)
                reachable = True
                continue
            reachable = True
            if progress is None:
                record = self.store.mark_failed(
                    job.job_id,
                    "no pinn replica knows this job: the replica running it stopped or restarted, and its worker vanished with it",
                )
            else:
                record = self.store.apply(progress)
            if record is not None and record.status != job.status:
                changed.append(record)
        if reachable or not asked:
            if reachable:
                self._unreachable_since = None
            return changed
        if self._unreachable_since is None:
            self._unreachable_since = now
        waited = now - self._unreachable_since
        if waited >= self.settings.job_grace_s:
            reason = f"the pinn service was unreachable for {waited:.0f} s (grace period {self.settings.job_grace_s:g} s)"
            for job in active:
                if job.job_id in submitting:
                    continue
                record = self.store.mark_failed(job.job_id, reason)
                if record is not None:
                    changed.append(record)
            self._unreachable_since = None
        return changed

    def _reconcile_forever(self) -> None:
        while not self._stop.is_set():
            try:
                for record in self.reconcile_once():
                    log.info(
                        "job %s is now %s%s",
                        record.job_id,
                        record.status,
                        f": {record.error}" if record.error else "",
                    )
            except Exception as exc:  # noqa: BLE001 - keep tracking whatever happens
                log.warning("job reconciliation failed: %s", exc)
            self._stop.wait(self.settings.job_poll_s)

    # models --------------------------------------------------------------

    def list_models(self) -> ModelList:
        raw = self._query("pinn", keys.pinn_models("list"), None, self.settings.bus_timeout_s)
        return self._decode("pinn", ModelList, raw, "model_list")

    def deploy_model(self, model_id: str, robot_id: str) -> ModelList:
        raw = self._query(
            "pinn",
            keys.pinn_models("deploy"),
            DeployRequest(model_id=model_id, robot_id=robot_id),
            self.settings.bus_timeout_s,
        )
        return self._decode("pinn", ModelList, raw, "model_list")

    def model_plot(self, model_id: str, name: str) -> bytes:
        return self._query(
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
        raw = self._query(
            "sim_robot", keys.scene(robot, "state"), None, self.settings.bus_timeout_s
        )
        return self._decode("sim_robot", SceneState, raw, "scene_state")

    def place_object(self, robot: str, request: PlaceObjectRequest) -> SceneObject:
        try:
            raw = self._query(
                "sim_robot", keys.scene(robot, "place"), request, self.settings.bus_timeout_s
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self._decode("sim_robot", SceneObject, raw, "scene_object")

    def remove_object(self, robot: str, object_id: str) -> SceneObject:
        try:
            raw = self._query(
                "sim_robot",
                keys.scene(robot, "remove"),
                RemoveObjectRequest(object_id=object_id),
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self._decode("sim_robot", SceneObject, raw, "scene_object")

    def obstacles(self, robot: str) -> ObstacleSet:
        raw = self._query(
            "sim_robot", keys.scene(robot, "obstacles"), None, self.settings.bus_timeout_s
        )
        return self._decode("sim_robot", ObstacleSet, raw, "obstacles")

    def add_obstacle(self, robot: str, obstacle: Obstacle) -> Obstacle:
        try:
            raw = self._query(
                "sim_robot",
                keys.scene(robot, "obstacle_add"),
                obstacle,
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self._decode("sim_robot", Obstacle, raw, "obstacle")

    def remove_obstacle(self, robot: str, obstacle_id: str) -> Obstacle:
        try:
            raw = self._query(
                "sim_robot",
                keys.scene(robot, "obstacle_remove"),
                RemoveObstacleRequest(obstacle_id=obstacle_id),
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("scene", robot))
        return self._decode("sim_robot", Obstacle, raw, "obstacle")

    # the loop --------------------------------------------------------------

    def loop_latency(self, robot: str, window_s: float | None = None) -> LoopLatency:
        raw = self._query(
            "orchestrator",
            keys.loop(robot, "latency"),
            LoopLatencyQuery(window_s=window_s),
            self.settings.bus_timeout_s,
        )
        return self._decode("orchestrator", LoopLatency, raw, "loop_latency")

    def loop_goal(
        self, robot: str, position: list[float] | None, object_id: str | None
    ) -> LoopState:
        try:
            raw = self._query(
                "orchestrator",
                keys.loop(robot, "goal"),
                GoalRequest(position=position, object_id=object_id),
                self.settings.bus_timeout_s,
            )
        finally:
            self._reads.invalidate(("loop", robot))
        return self._decode("orchestrator", LoopState, raw, "loop_state")

    def loop_state(self, robot: str, cached: bool = False) -> LoopState:
        if cached:
            return self._reads.get(("loop", robot), lambda: self.loop_state(robot))
        raw = self._query(
            "orchestrator", keys.loop(robot, "state"), None, self.settings.bus_timeout_s
        )
        return self._decode("orchestrator", LoopState, raw, "loop_state")

    # robot descriptions ------------------------------------------------------

    def descriptions(self, timeout_s: float = DESCRIPTION_TIMEOUT_S) -> dict[str, RobotDescription]:
        """robot → description of every sim_robot that answers now (`keys.description("*")`)."""
        out: dict[str, RobotDescription] = {}
        for ok, raw in self._every_reply(keys.description("*"), None, timeout_s):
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

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 4:
            return
        service, instance = parts[2], "/".join(parts[3:])
        with self._lock:
            presence = self._presence.setdefault(service, _Presence())
            if sample.kind == zenoh.SampleKind.PUT:
                presence.alive.add(instance)
                presence.gone_at.pop(instance, None)
            else:
                presence.alive.discard(instance)
                presence.gone_at[instance] = self._clock()

    def services_alive(self) -> dict[str, bool]:
        """Each expected service → whether a token of it is present (or vanished within the debounce)."""
        now = self._clock()
        out = {}
        with self._lock:
            for service in keys.SERVICES:
                p = self._presence.get(service)
                out[service] = bool(p) and (
                    bool(p.alive)
                    or any(now - t < self.settings.ready_debounce_s for t in p.gone_at.values())
                )
        return out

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
        for ok, raw in self._every_reply(keys.stats(), None, timeout_s):
            stats = decode(ServiceStats, raw, "service_stats", self.drops) if ok else None
            if stats is not None:
                out[(stats.service, stats.instance)] = stats
        return list(out.values())
