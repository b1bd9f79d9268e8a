"""Training jobs: submit, inspect, follow (Server-Sent Events), cancel, list.

The pinn service runs the job (a PINN, or with `locator` a CNN object locator: the same queue,
progress, cancel and records); the gateway records it in the job store first (so that a crash
between the two leaves a job the reconciler can judge), then submits it.
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
import uuid
from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import StreamingResponse

from services.common.messages import JobSubmit, LocatorTrainConfig, TrainConfig, UrdfSpec
from services.common.robots import fitting_spec, spec_chain
from services.gateway.api.deps import Authorized, BusDep, JobIdPath, SettingsDep, StoreDep
from services.gateway.api.errors import ApiError, field_error, responses
from services.gateway.api.schemas import (
    PLOT_NAME_PATTERN,
    JobStatusName,
    TrainJobList,
    TrainJobPublic,
    TrainRequest,
)
from services.gateway.bus_query import RemoteError, ServiceUnavailable
from services.gateway.config import GatewaySettings
from services.gateway.jobstore import JobRecord, JobStore
from services.kinematics import arms

router = APIRouter(prefix="/train", tags=["train"])

MAX_ACTIVE_JOBS = 32
"""More unfinished jobs than this and POST /train answers 429: the pinn service runs them one at a time."""
SSE_KEEPALIVE_S = 15.0
SSE_POLL_S = 0.05

_PLOT_NAME = re.compile(PLOT_NAME_PATTERN)


def job_public(record: JobRecord) -> TrainJobPublic:
    plots = []
    if record.model_id:
        plots = [
            f"/models/{record.model_id}/plots/{name}"
            for name in record.plots
            if _PLOT_NAME.match(name)
        ]
    return TrainJobPublic(
        job_id=record.job_id,
        robot_id=record.robot_id,
        status=record.status,
        progress=record.progress,
        epoch=record.epoch,
        loss=record.loss,
        metrics=record.metrics,
        model_id=record.model_id,
        error=record.error,
        plots=plots,
        created=record.created,
        updated=record.updated,
        config=record.request,
    )


def _job_or_404(store: JobStore, job_id: str) -> JobRecord:
    record = store.get(job_id)
    if record is None:
        raise ApiError(404, f"unknown job_id {job_id!r}", field="job_id")
    return record


def _check_limits(body: TrainRequest, settings: GatewaySettings) -> None:
    if body.robot_id not in settings.robots:
        raise field_error(
            "robot_id", f"unknown robot {body.robot_id!r} (known: {', '.join(settings.robots)})"
        )
    if body.locator is not None:
        pinn_fields = body.pinn_fields_set()
        if pinn_fields:
            raise field_error(
                pinn_fields[0],
                f"a locator job takes no PINN training fields ({', '.join(pinn_fields)})",
                "extra_forbidden",
            )
        return
    if body.epochs > settings.max_epochs:
        raise field_error(
            "epochs", f"must be at most {settings.max_epochs} on this gateway", "less_than_equal"
        )
    dataset = body.dataset
    points = dataset.n_train + dataset.n_eval + getattr(dataset, "n_collocation", 0)
    if points > settings.max_train_points:
        raise field_error(
            "dataset.n_train",
            f"n_train + n_eval + n_collocation = {points} exceeds {settings.max_train_points} on this gateway",
            "less_than_equal",
        )


def _for_the_robots_arm(body: TrainRequest, bus) -> TrainConfig:
    """The job's config, its robot spec checked: a URDF given in the body must parse (422 naming
    `robot.urdf` otherwise); with no `robot` given, a spatial robot's job trains for the chain its
    description carries (a user's arm with its URDF), a planar robot's for the default 2R."""
    config = body.config()
    if "robot" not in body.model_fields_set:
        description = bus.description(body.robot_id)
        if description is not None and not arms.is_planar(description.arm):
            config = config.model_copy(update={"robot": fitting_spec(description)})
        return config
    if isinstance(config.robot, UrdfSpec) and config.robot.urdf:
        try:
            spec_chain(config.robot)
        except ValueError as exc:
            # Located as pydantic locates it in the tagged union (robot, the `urdf` tag, the
            # field): the error handler drops the tag (`errors.UNION_TAGS`), so the client reads
            # `robot.urdf`; a bare "robot.urdf" would lose its field as if it were the tag.
            raise field_error("robot.urdf.urdf", f"the URDF cannot be used: {exc}") from None
    return config


@router.post(
    "",
    status_code=202,
    response_model=TrainJobPublic,
    dependencies=[Authorized],
    responses=responses(401, 413, 422, 429, 503),
    summary="Start a training job in the pinn service (a PINN, or with `locator` a CNN object locator)",
)
def create_train_job(
    body: TrainRequest, response: Response, bus: BusDep, store: StoreDep, settings: SettingsDep
) -> TrainJobPublic:
    _check_limits(body, settings)
    if len(store.active()) >= MAX_ACTIVE_JOBS:
        raise ApiError(
            429, f"{MAX_ACTIVE_JOBS} jobs are unfinished already; cancel one or wait", field="body"
        )
    job_id = f"job-{uuid.uuid4().hex[:20]}"
    config = _for_the_robots_arm(body, bus) if body.locator is None else body.config()
    deploy = body.deploys()
    if body.locator is not None:
        locator = LocatorTrainConfig.model_validate(body.locator.model_dump())
        request = {"locator": locator.model_dump(mode="json"), "deploy": deploy}
    else:
        locator, request = None, {**config.model_dump(mode="json"), "deploy": deploy}
    store.create(job_id, body.robot_id, request)
    submit = JobSubmit(
        job_id=job_id, robot_id=body.robot_id, config=config, deploy=deploy, locator=locator
    )
    try:
        bus.submit_job(submit)
    except ServiceUnavailable as exc:
        store.mark_failed(job_id, f"not started: {exc}")
        raise
    except RemoteError as exc:
        store.mark_failed(job_id, f"rejected by the pinn service: {exc.message}")
        raise
    response.headers["Location"] = f"/train/{job_id}"
    return job_public(store.get(job_id))


@router.get("", response_model=TrainJobList, summary="The jobs, newest first")
def list_train_jobs(
    store: StoreDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    status: Annotated[JobStatusName | None, Query()] = None,
) -> TrainJobList:
    jobs = [job_public(r) for r in store.list(limit=limit, status=status)]
    return TrainJobList(jobs=jobs, count=len(jobs))


@router.get("/{job_id}", response_model=TrainJobPublic, responses=responses(404, 422))
def read_train_job(job_id: JobIdPath, store: StoreDep) -> TrainJobPublic:
    return job_public(_job_or_404(store, job_id))


@router.delete(
    "/{job_id}",
    response_model=TrainJobPublic,
    dependencies=[Authorized],
    responses=responses(401, 404, 409, 422, 503),
    summary="Cancel a queued or running job",
)
def cancel_train_job(job_id: JobIdPath, bus: BusDep, store: StoreDep) -> TrainJobPublic:
    record = _job_or_404(store, job_id)
    if record.terminal:
        raise ApiError(409, f"job {job_id} has already {record.status}", field="job_id")
    if bus.cancel_job(job_id) is None:
        store.mark_failed(
            job_id,
            "the pinn service no longer knows this job: its worker vanished (pinn restarted?)",
        )
    return job_public(_job_or_404(store, job_id))


def _sse(event: str, data: str, event_id: int | None = None) -> bytes:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {data}\n\n".encode()


async def _job_events(
    store: JobStore, job_id: str, after: int, stopping: threading.Event
) -> AsyncIterator[bytes]:
    """Every logged event after `after`, in order, then `end` once the job has finished (or
    `shutdown` when the gateway stops first: the client may reconnect with Last-Event-ID)."""
    seen_version = -1
    last_sent = anyio.current_time()
    while True:
        if stopping.is_set():
            yield _sse(
                "shutdown", json.dumps({"job_id": job_id, "reason": "the gateway is stopping"})
            )
            return
        version = store.version
        if version != seen_version:
            seen_version = version
            async for chunk, cursor in _drain(store, job_id, after):
                after = cursor
                yield chunk
                last_sent = anyio.current_time()
            record = await anyio.to_thread.run_sync(store.get, job_id)
            if record is None or record.terminal:
                # The final event is written with the final status: drain once more for it.
                async for chunk, cursor in _drain(store, job_id, after):
                    after = cursor
                    yield chunk
                final = {"job_id": job_id, "status": record.status if record else "unknown"}
                yield _sse("end", json.dumps(final))
                return
        if anyio.current_time() - last_sent > SSE_KEEPALIVE_S:
            yield b": keep-alive\n\n"
            last_sent = anyio.current_time()
        await asyncio.sleep(SSE_POLL_S)


async def _drain(store: JobStore, job_id: str, after: int) -> AsyncIterator[tuple[bytes, int]]:
    while True:
        events = await anyio.to_thread.run_sync(store.events, job_id, after, 500)
        for event in events:
            after = event.seq
            yield _sse("progress", event.progress.model_dump_json(), event.seq), after
        if len(events) < 500:
            return


@router.get(
    "/{job_id}/events",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "`progress` events (JobProgress JSON), then one `end`",
        },
        **responses(404, 422),
    },
    summary="Follow a job's progress as Server-Sent Events; the stream ends when the job ends",
)
def stream_train_job_events(
    request: Request,
    job_id: JobIdPath,
    store: StoreDep,
    last_event_id: Annotated[int | None, Header(ge=0, le=2**62)] = None,
) -> StreamingResponse:
    _job_or_404(store, job_id)
    return StreamingResponse(
        _job_events(store, job_id, last_event_id or 0, request.app.state.stopping),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
