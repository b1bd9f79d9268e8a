"""Training jobs, the service's side: a queue, one worker process at a time, progress streamed
back. No Zenoh here.

`JobRunner` starts `services.pinn.job_worker` for each job (a child process: see there why, and
for the lines it reads and writes), writes it the `JobSubmit`, turns its JSON events into
`JobProgress` (status, epoch, progress, loss, the model id and metrics at the end) and publishes
each change. `cancel` writes `cancel` to the worker's stdin; a worker that does not stop within
the grace period is killed. A worker killed mid-save may leave a half-written `.tmp-*` folder in
the registry: the runner sweeps those (`sweep_leftovers`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from services.common.messages import JobProgress, JobSubmit
from services.pinn import job_worker

log = logging.getLogger(__name__)

TERMINAL = frozenset({"succeeded", "failed", "cancelled"})
PROJECT_ROOT = Path(__file__).resolve().parents[2]
STALE_TMP_S = 10.0
"""A registry `.tmp-*` folder untouched this long belongs to no save in progress (a save takes
well under a second): it is what a worker killed mid-save left behind, and is removed."""


class JobExists(ValueError):
    """A job with this id was already submitted."""


@dataclass
class _Job:
    submit: JobSubmit
    progress: JobProgress
    cancel_requested: bool = False
    done: threading.Event = field(default_factory=threading.Event)
    nice: int | None = None
    """The worker's niceness for this job (None: the runner's)."""
    polish: str | None = None
    """The trainer's polish for this job ("lm", "lbfgs", "none"; None: the trainer's choice)."""


class JobRunner:
    """Queues `JobSubmit`s and runs them one at a time in a worker process.

    `publish(progress)` is called on every status change and progress report, in order, from the
    runner's thread. `on_trained(submit, model_id)` is called after a successful job saved its
    model and before its final `succeeded` is published (the node deploys there); an exception
    from it fails the job.
    """

    def __init__(
        self,
        registry_root: Path,
        publish: Callable[[JobProgress], None],
        on_trained: Callable[[JobSubmit, str], None] | None = None,
        *,
        threads: int = 1,
        nice: int = 10,
        cancel_grace_s: float = 3.0,
        max_jobs_kept: int = 1000,
        python: str = sys.executable,
        locator_root: Path | None = None,
    ) -> None:
        self.registry_root = Path(registry_root)
        self.locator_root = (
            Path(locator_root)
            if locator_root is not None
            else self.registry_root.parent / "locators"
        )
        """Where locator jobs store their locators (perception's `<data_dir>/locators/`)."""
        self._publish = publish
        self._on_trained = on_trained
        self._threads = threads
        self._nice = nice
        self._grace = cancel_grace_s
        self._max_kept = max_jobs_kept
        self._python = python
        self._lock = threading.Lock()
        self._jobs: OrderedDict[str, _Job] = OrderedDict()
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._proc: subprocess.Popen | None = None
        self._running_id: str | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._dispatch, name="pinn-jobs", daemon=True)

    # ------------------------------------------------------------ lifecycle

    def __enter__(self) -> Self:
        self.sweep_leftovers()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, grace_s: float = 1.0) -> None:
        """Cancel every queued and running job; a worker still alive after `grace_s` is killed
        (the service is stopping: no reason to wait for a clean stop as long as for a cancel)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            ids = list(self._jobs)
            proc = self._proc
        for job_id in ids:
            self.cancel(job_id)
        self._queue.put(None)
        if proc is not None:
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
        if self._thread.is_alive():
            self._thread.join(self._grace + 5.0)

    # ------------------------------------------------------------ the queryable verbs

    def submit(
        self, request: JobSubmit, nice: int | None = None, polish: str | None = None
    ) -> JobProgress:
        """Queue a job; `nice` overrides the worker's niceness for it (e.g. 0 for the first model,
        which nothing real-time waits beside), `polish` the trainer's polish method."""
        with self._lock:
            if self._closed:
                raise RuntimeError("the job runner is closed")
            if request.job_id in self._jobs:
                raise JobExists(f"job_id {request.job_id!r} already exists")
            job = _Job(
                request,
                JobProgress(job_id=request.job_id, status="queued", stamp=time.time()),
                nice=nice,
                polish=polish,
            )
            self._jobs[request.job_id] = job
            self._forget_old()
            snapshot = job.progress.model_copy()
        self._publish(snapshot)
        self._queue.put(request.job_id)
        return snapshot

    def status(self, job_id: str) -> JobProgress:
        with self._lock:
            return self._jobs[job_id].progress.model_copy()

    def list(self) -> list[JobProgress]:
        with self._lock:
            return [job.progress.model_copy() for job in self._jobs.values()]

    def cancel(self, job_id: str) -> JobProgress:
        """Cancel a queued job at once, or ask the running one to stop (see `wait`)."""
        publish = None
        with self._lock:
            job = self._jobs[job_id]
            if job.progress.status in TERMINAL:
                return job.progress.model_copy()
            job.cancel_requested = True
            if job.progress.status == "queued":
                job.progress = job.progress.model_copy(
                    update={"status": "cancelled", "stamp": time.time()}
                )
                job.done.set()
                publish = job.progress.model_copy()
            proc = self._proc if self._running_id == job_id else None
            snapshot = job.progress.model_copy()
        if publish is not None:
            self._publish(publish)
        if proc is not None:
            self._stop_worker(proc)
        return snapshot

    def wait(self, job_id: str, timeout: float | None = None) -> JobProgress:
        """The job's progress once it ended, or as it is when `timeout` runs out."""
        with self._lock:
            job = self._jobs[job_id]
        job.done.wait(timeout)
        return self.status(job_id)

    @property
    def busy(self) -> bool:
        with self._lock:
            return self._running_id is not None or not self._queue.empty()

    def sweep_leftovers(self, dead_writer: int | None = None) -> list[str]:
        """Remove the registry's `.tmp-*` folders that no save is writing: those untouched for
        `STALE_TMP_S`, and those of `dead_writer` (the pid of a worker of ours that died without
        a result). Another replica's worker may be writing its own right now: its folders are
        named after it (`registry.tmp_prefix`) and kept. The names removed."""
        from services.pinn.registry import tmp_prefix

        removed = []
        now = time.time()
        mine = tmp_prefix(dead_writer) if dead_writer is not None else None
        try:
            candidates = [
                p for p in self.registry_root.iterdir() if p.name.startswith(".tmp-") and p.is_dir()
            ]
        except OSError:
            return removed
        for path in candidates:
            try:
                mtime = path.stat().st_mtime
            except OSError:
                continue
            if now - mtime >= STALE_TMP_S or (mine is not None and path.name.startswith(mine)):
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path.name)
        if removed:
            log.warning(
                "removed %d half-written model folder(s) left by a killed worker: %s",
                len(removed),
                removed,
            )
        return removed

    # ------------------------------------------------------------ internals

    def _forget_old(self) -> None:
        excess = len(self._jobs) - self._max_kept
        if excess <= 0:
            return
        for job_id in [j for j, job in self._jobs.items() if job.progress.status in TERMINAL][
            :excess
        ]:
            del self._jobs[job_id]

    def _stop_worker(self, proc: subprocess.Popen) -> None:
        try:
            proc.stdin.write(b"cancel\n")
            proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            pass

        def kill_if_alive() -> None:
            if proc.poll() is None:
                log.warning(
                    "training worker %s did not stop within %.1f s: killing it",
                    proc.pid,
                    self._grace,
                )
                try:
                    proc.kill()
                except ProcessLookupError:
                    pass

        timer = threading.Timer(self._grace, kill_if_alive)
        timer.daemon = True
        timer.start()

    def _update(self, job: _Job, **changes: object) -> None:
        with self._lock:
            job.progress = job.progress.model_copy(update={**changes, "stamp": time.time()})
            snapshot = job.progress.model_copy()
            if snapshot.status in TERMINAL:
                job.done.set()
        try:
            self._publish(snapshot)
        except Exception as exc:  # noqa: BLE001 - a failed publication must not kill the runner
            log.warning("publishing progress of %s failed: %s", job.submit.job_id, exc)

    def _dispatch(self) -> None:
        while True:
            job_id = self._queue.get()
            if job_id is None:
                return
            with self._lock:
                job = self._jobs.get(job_id)
                if job is None or job.progress.status != "queued":
                    continue
            try:
                self._run(job)
            except Exception as exc:  # one broken job must not stop the queue
                log.exception("job %s crashed the runner", job_id)
                self._update(job, status="failed", error=f"{type(exc).__name__}: {exc}")

    def _spawn(self, nice: int, polish: str | None) -> subprocess.Popen:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(PROJECT_ROOT), env.get("PYTHONPATH", "")) if p
        )
        # The worker by its module's own name: a move or rename cannot leave a stale path here.
        cmd = [
            self._python,
            "-m",
            job_worker.__name__,
            "--registry",
            str(self.registry_root),
            "--threads",
            str(self._threads),
            "--nice",
            str(nice),
            "--locators",
            str(self.locator_root),
        ]
        if polish:
            cmd += ["--polish", polish]
        # The worker stays in the service's process group, so that stopping the group (the
        # launcher's SIGTERM/SIGKILL) reaches it too; it ignores SIGTERM/SIGINT and stops
        # through its stdin (cancel, or EOF when the service is gone).
        return subprocess.Popen(
            cmd, cwd=PROJECT_ROOT, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )

    def _run(self, job: _Job) -> None:
        submit = job.submit
        with self._lock:
            if job.cancel_requested or self._closed:
                return
            proc = self._spawn(self._nice if job.nice is None else job.nice, job.polish)
            self._proc, self._running_id = proc, submit.job_id
        final: dict = {}
        log.info("job %s running (worker pid %d)", submit.job_id, proc.pid)
        try:
            self._update(job, status="running", progress=0.0)
            proc.stdin.write(submit.model_dump_json().encode() + b"\n")
            proc.stdin.flush()
            for raw in proc.stdout:
                try:
                    event = json.loads(raw)
                except ValueError:
                    continue
                kind = event.get("event") if isinstance(event, dict) else None
                if kind == "progress":
                    epochs = max(1, int(event.get("epochs") or 1))
                    epoch = int(event.get("epoch") or 0)
                    loss = event.get("loss")
                    loss = (
                        float(loss)
                        if isinstance(loss, (int, float)) and math.isfinite(loss)
                        else None
                    )
                    fraction = event.get("progress")
                    if not (isinstance(fraction, (int, float)) and math.isfinite(fraction)):
                        fraction = epoch / epochs
                    self._update(
                        job,
                        status="running",
                        epoch=epoch,
                        progress=min(1.0, max(0.0, float(fraction))),
                        loss=loss,
                    )
                elif kind in TERMINAL:
                    final = event
        except (BrokenPipeError, OSError) as exc:
            log.warning("lost the training worker of %s: %s", submit.job_id, exc)
        finally:
            code = proc.wait()
            with self._lock:
                self._proc, self._running_id = None, None
                cancelled = job.cancel_requested
            for stream in (proc.stdin, proc.stdout):
                try:
                    stream.close()
                except OSError:
                    pass

        kind = final.get("event")
        # A worker that ended without a result may have died mid-save; its folder never landed.
        self.sweep_leftovers(dead_writer=None if kind in TERMINAL else proc.pid)
        if kind == "succeeded" and final.get("model_id"):
            model_id = str(final["model_id"])
            changes = {
                "model_id": model_id,
                "metrics": job_worker.finite_metrics(final.get("metrics")),
                "plots": [str(p) for p in final.get("plots") or []],
            }
            if cancelled:
                # The worker stored its model before the cancel reached it: the model stays in
                # the registry (named here, so nothing is hidden), but a cancelled job deploys
                # nothing and ends as the caller asked.
                self._update(job, status="cancelled", error=None, **changes)
                return
            try:
                if self._on_trained is not None:
                    self._on_trained(submit, model_id)
            except Exception as exc:  # noqa: BLE001
                self._update(
                    job,
                    status="failed",
                    error=f"trained {model_id} but could not deploy it: {exc}",
                    **changes,
                )
                return
            self._update(job, status="succeeded", progress=1.0, error=None, **changes)
        elif kind == "cancelled" or cancelled:
            self._update(job, status="cancelled", error=None)
        elif kind == "failed":
            self._update(job, status="failed", error=str(final.get("error") or "training failed"))
        else:
            self._update(
                job, status="failed", error=f"training worker exited with code {code} and no result"
            )
