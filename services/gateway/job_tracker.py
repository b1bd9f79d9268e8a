"""The gateway's job tracker: it keeps the job store truthful about pinn's training jobs.

Progress publications of every job are merged into the store as they arrive, and a reconciler
asks the pinn service about every job the store still holds as queued or running — at start and
then every `job_poll_s`. A job pinn does not know (its worker vanished, e.g. pinn restarted) is
failed with that reason at once; a job pinn cannot be asked about is failed once pinn has been
unreachable for `job_grace_s`; a job pinn still runs is tracked again. The same pass picks up a
final status whose publication was lost while the gateway was down.

A new job goes to the pinn replica whose turn it is for API work (`api_key`); a job's status,
cancel and the job list ask every replica (only the one running a job knows it).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable

import zenoh
from pydantic import ValidationError

from services.common import keys
from services.common.codec import decode
from services.common.messages import JobProgress, JobQuery, JobSubmit
from services.gateway.bus_query import BusQueries, RemoteError, ServiceUnavailable
from services.gateway.config import GatewaySettings
from services.gateway.jobstore import JobRecord, JobStore

log = logging.getLogger(__name__)

CANCEL_EXTRA_TIMEOUT_S = 10.0
"""pinn answers a cancel once the worker has stopped, after up to its `cancel_grace_s` (3 s) +
`node_verbs.CANCEL_REPLY_SLACK_S` (5 s)."""


class JobTracker:
    """`start` subscribes to the progress publications and starts the reconciler; `stop` ends
    both. `api_key(key)`: `key` on the pinn replica whose turn it is for API work."""

    def __init__(
        self,
        queries: BusQueries,
        store: JobStore,
        settings: GatewaySettings,
        api_key: Callable[[str], str],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.queries = queries
        self.store = store
        self.settings = settings
        self._api_key = api_key
        self._clock = clock
        self._lock = threading.Lock()
        self._submitting: set[str] = set()
        self._unreachable_since: float | None = None
        self._adopted = False
        self._stop = threading.Event()
        self._reconciler: threading.Thread | None = None
        self._progress_sub: zenoh.Subscriber | None = None

    def start(self) -> None:
        self._progress_sub = self.queries.session.declare_subscriber(
            keys.pinn_job_progress("*"), self._on_progress
        )
        self._reconciler = threading.Thread(
            target=self._reconcile_forever, name="job-reconciler", daemon=True
        )
        self._reconciler.start()

    def stop(self) -> None:
        self._stop.set()
        if self._reconciler is not None:
            self._reconciler.join(timeout=self.settings.bus_timeout_s + 2)
            self._reconciler = None
        if self._progress_sub is not None:
            with contextlib.suppress(Exception):  # the session may already be closing
                self._progress_sub.undeclare()
            self._progress_sub = None

    def submit(self, submit: JobSubmit) -> JobProgress:
        with self._lock:
            self._submitting.add(submit.job_id)
        try:
            raw = self.queries.query(
                "pinn", self._api_key(keys.pinn_jobs("submit")), submit, self.settings.bus_timeout_s
            )
            progress = self.queries.decode("pinn", JobProgress, raw, "job_progress")
            self.store.apply(progress)
            return progress
        finally:
            with self._lock:
                self._submitting.discard(submit.job_id)

    def status(self, job_id: str) -> JobProgress | None:
        """What pinn says about the job; None if no pinn replica knows it."""
        raw = self.queries.query_every(
            "pinn", keys.pinn_jobs("status"), JobQuery(job_id=job_id), self.settings.bus_timeout_s
        )
        if raw is None:
            return None
        return self.queries.decode("pinn", JobProgress, raw, "job_progress")

    def cancel(self, job_id: str) -> JobProgress | None:
        """Cancel; pinn answers once the worker has stopped (within its grace period of seconds)."""
        raw = self.queries.query_every(
            "pinn",
            keys.pinn_jobs("cancel"),
            JobQuery(job_id=job_id),
            self.settings.bus_timeout_s + CANCEL_EXTRA_TIMEOUT_S,
        )
        if raw is None:
            return None
        progress = self.queries.decode("pinn", JobProgress, raw, "job_progress")
        self.store.apply(progress)
        return progress

    def pinn_jobs(self) -> list[JobProgress]:
        """The jobs every pinn replica knows, merged (each job runs on one replica)."""
        timeout = self.settings.bus_timeout_s
        answers = [
            raw for ok, raw in self.queries.every_reply(keys.pinn_jobs("list"), None, timeout) if ok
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
                self.queries.drops.drop("job_list", str(exc)[:200])
                raise RemoteError("pinn", "malformed job list answer") from exc
        return list(jobs.values())

    def _on_progress(self, sample: zenoh.Sample) -> None:
        progress = decode(JobProgress, sample.payload, "job_progress", self.queries.drops)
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
                progress = self.status(job.job_id)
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
