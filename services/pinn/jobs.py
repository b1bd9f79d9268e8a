"""Training jobs: a queue, one worker process at a time, progress streamed back. No Zenoh here.

Training runs in a child process (`python -m services.pinn.jobs`), not in a thread: on two cores
and under the GIL, a training thread would stall the IK answers the loop waits on. The child is
niced, uses one torch thread, trains with `services.pinn.training.train`, saves the model through
the `Registry` (atomic) and writes one JSON event per line on its stdout:

    {"event": "progress", "epoch", "epochs", "loss", "data_loss", "physics_loss"}
    {"event": "progress", "progress", "epoch", "loss", "phase"}   (a locator job: its own 0..1)
    {"event": "succeeded", "model_id", "metrics", "plots"}  |  {"event": "failed", "error"}
    {"event": "cancelled"}

The parent writes the `JobSubmit` as the first line of the child's stdin, and `cancel` as a later
line; the child then stops at its next progress report (every 1 % of the epochs). A child that
does not stop within the grace period is killed. A child whose parent
dies sees its stdin close and stops the same way.

A job with `locator` trains a CNN object locator instead (`services.perception.locator_job`:
render, train, calibrate) and stores it under `locator_root` (`<data_dir>/locators/`); its
`model_id` is the locator's id.
"""

from __future__ import annotations

import argparse
import inspect
import json
import logging
import math
import os
import queue
import shutil
import signal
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
from services.common.priority import normal_scheduler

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


def _finite_metrics(metrics: object) -> dict[str, float]:
    if not isinstance(metrics, dict):
        return {}
    out = {}
    for key, value in metrics.items():
        try:
            number = float(value)
        except (TypeError, ValueError):
            continue
        if math.isfinite(number):
            out[str(key)] = number
    return out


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
        cmd = [
            self._python,
            "-m",
            "services.pinn.jobs",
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
                "metrics": _finite_metrics(final.get("metrics")),
                "plots": [str(p) for p in final.get("plots") or []],
            }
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


# ---------------------------------------------------------------- the worker process


class _Throttle:
    """Report at every 1 % of the steps (the contract), and at least every `max_gap_s` of wall time
    between them (long epochs), from a callback called every step (so that cancel is prompt)."""

    def __init__(self, max_gap_s: float = 0.5) -> None:
        self.max_gap_s = max_gap_s
        self._next_fraction = 0.0
        self._last = 0.0

    def due(self, step: int, total: int) -> bool:
        now = time.monotonic()
        fraction = step / max(1, total)
        if (
            fraction + 1e-12 >= self._next_fraction
            or step >= total
            or now - self._last >= self.max_gap_s
        ):
            while self._next_fraction <= fraction + 1e-12:
                self._next_fraction += 0.01
            self._last = now
            return True
        return False


def worker_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="pinnbot training worker (run by the pinn service)"
    )
    parser.add_argument("--registry", type=Path, required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--nice", type=int, default=10)
    parser.add_argument("--polish", choices=("auto", "lm", "lbfgs", "none"), default=None)
    parser.add_argument(
        "--locators", type=Path, required=True, help="where a locator job stores its locator"
    )
    args = parser.parse_args(argv)

    # stdout is the event channel: keep library prints off it.
    events = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    logging.basicConfig(
        level=os.environ.get("PINNBOT_LOG_LEVEL", "INFO").upper(),
        format="%(asctime)s %(levelname)s worker: %(message)s",
    )
    # The service decides when its worker stops (cancel or EOF on stdin), so that a job always
    # ends with a reported status rather than a killed worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    def emit(**event: object) -> None:
        events.write(json.dumps(event) + "\n")
        events.flush()

    # A real-time pinn's child inherits SCHED_FIFO: training must never preempt the loop.
    normal_scheduler()
    if args.nice:
        try:
            os.nice(args.nice)
        except OSError:
            pass
    line = sys.stdin.readline()
    try:
        submit = JobSubmit.model_validate_json(line)
    except Exception as exc:  # noqa: BLE001
        emit(event="failed", error=f"bad job: {exc}")
        return 2

    cancelled = threading.Event()

    def watch_stdin() -> None:
        for command in sys.stdin:
            if command.strip() == "cancel":
                cancelled.set()
        cancelled.set()  # stdin closed: the parent is gone

    threading.Thread(target=watch_stdin, daemon=True).start()
    if submit.locator is not None:
        return _train_locator(submit, args.locators, args.threads, emit, cancelled)

    try:
        import torch

        torch.set_num_threads(max(1, args.threads))
        from services.pinn.registry import Registry
        from services.pinn.training import TrainingCancelled, train
    except Exception as exc:  # noqa: BLE001
        emit(event="failed", error=f"cannot load the trainer: {type(exc).__name__}: {exc}")
        return 1

    throttle = _Throttle()

    def progress(p) -> bool:
        if throttle.due(p.epoch, p.epochs):
            emit(
                event="progress",
                epoch=p.epoch,
                epochs=p.epochs,
                loss=p.loss,
                data_loss=p.data_loss,
                physics_loss=p.physics_loss,
            )
        return not cancelled.is_set()

    if submit.config.robot.kind == "urdf":
        return _train_spatial(submit, args.registry, args.threads, emit, cancelled)
    try:
        # Called every step (cheap: the losses are computed anyway), so a cancel lands within one.
        options = (
            {"polish": args.polish}
            if args.polish and "polish" in inspect.signature(train).parameters
            else {}
        )
        result = train(submit.config, progress, progress_every=1, **options)
    except TrainingCancelled:
        emit(event="cancelled")
        return 0
    except Exception as exc:
        log.exception("training %s failed", submit.job_id)
        emit(event="failed", error=f"{type(exc).__name__}: {exc}")
        return 1

    def save() -> tuple[str, dict, list[str]]:
        model_id = Registry(args.registry).save(result, submit.config, result.metrics, result.plots)
        return model_id, result.metrics, list(result.plots)

    return _store(submit, emit, cancelled, save)


def _store(submit: JobSubmit, emit, cancelled: threading.Event, save) -> int:
    """After the training: report the cancel, or `save()` (→ model id, metrics, plot names) and
    report the saved model."""
    if cancelled.is_set():
        emit(event="cancelled")
        return 0
    try:
        model_id, metrics, plot_names = save()
    except Exception as exc:
        log.exception("saving %s failed", submit.job_id)
        emit(event="failed", error=f"could not save the model: {type(exc).__name__}: {exc}")
        return 1
    emit(
        event="succeeded",
        model_id=model_id,
        metrics=_finite_metrics(metrics),
        plots=sorted(plot_names),
    )
    return 0


def spatial_training_config(config, threads: int = 1):
    """The `spatial.SpatialTrainConfig` of a job's `TrainConfig` for a URDF arm."""
    from services.pinn.spatial import SpatialTrainConfig

    options = config.spatial
    return SpatialTrainConfig(
        arm=config.robot.name,
        position_only=config.robot.position_only,
        hidden=options.hidden,
        layers=options.layers,
        heads=options.heads,
        steps=options.steps,
        batch=options.batch,
        learning_rate=options.learning_rate,
        seed=config.seed,
        time_budget_s=options.time_budget_s,
        threads=max(1, threads),
    )


def _train_spatial(
    submit: JobSubmit, registry_root: Path, threads: int, emit, cancelled: threading.Event
) -> int:
    """The worker's job for a URDF arm: self-supervised spatial PINN training, then the registry."""
    try:
        from services.pinn import plots
        from services.pinn.registry import Registry
        from services.pinn.spatial import train_spatial

        config = spatial_training_config(submit.config, threads)
        throttle = _Throttle()

        def progress(step: int, steps: int, loss: float) -> bool:
            if throttle.due(step, steps):
                emit(event="progress", epoch=step, epochs=steps, loss=loss)
            return not cancelled.is_set()

        from services.common.robots import spec_chain

        chain = spec_chain(submit.config.robot)
        result = train_spatial(config, chain=chain, progress=progress, progress_every=1)
    except Exception as exc:
        log.exception("training %s failed", submit.job_id)
        emit(event="failed", error=f"{type(exc).__name__}: {exc}")
        return 1

    def save() -> tuple[str, dict, list[str]]:
        figures = {
            plots.LOSS_PNG: plots.spatial_loss_png(
                result.loss_history, config.arm, config.position_only
            )
        }
        return (
            Registry(registry_root).save_spatial(result, submit.config, figures),
            result.metrics,
            list(figures),
        )

    return _store(submit, emit, cancelled, save)


def _train_locator(
    submit: JobSubmit, root: Path, threads: int, emit, cancelled: threading.Event
) -> int:
    """The worker's job for a CNN locator: `locator_job.run`, stored under `root` (current when
    the job deploys). The rendered training set is cached beside it (`<root>/../locator_sets`)."""
    try:
        import torch

        torch.set_num_threads(max(1, threads))
        from services.perception import locator_job
    except Exception as exc:  # noqa: BLE001
        emit(event="failed", error=f"cannot load the locator trainer: {type(exc).__name__}: {exc}")
        return 1

    due = locator_job.ProgressThrottle(every_s=2.0)

    def progress(fraction: float, info: dict) -> bool:
        if due(fraction, info):
            loss = info.get("loss")
            emit(
                event="progress",
                progress=fraction,
                epoch=int(info.get("step") or info.get("images") or 0),
                loss=loss if isinstance(loss, float) else None,
                phase=info.get("phase"),
            )
        return not cancelled.is_set()

    try:
        locator_id, metrics = locator_job.run(
            submit.locator,
            root,
            root.parent / "locator_sets",
            make_current=submit.deploy,
            threads=threads,
            progress=progress,
        )
    except Exception as exc:
        if cancelled.is_set():
            emit(event="cancelled")
            return 0
        log.exception("locator job %s failed", submit.job_id)
        emit(event="failed", error=f"{type(exc).__name__}: {exc}")
        return 1
    emit(event="succeeded", model_id=locator_id, metrics=_finite_metrics(metrics), plots=[])
    return 0


if __name__ == "__main__":
    sys.exit(worker_main())
