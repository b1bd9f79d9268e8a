"""The training worker: the child process a `jobs.JobRunner` starts for each job
(`python -m services.pinn.job_worker`). No Zenoh here.

Training runs in a child process, not in a thread: on two cores and under the GIL, a training
thread would stall the IK answers the loop waits on. The worker is niced, uses one torch thread,
trains (`services.pinn.planar.train` for the planar arm, `services.pinn.spatial.train_spatial` for
a URDF arm), saves the model through the `Registry` (atomic) and writes one JSON event per line on
its stdout:

    {"event": "progress", "epoch", "epochs", "loss", "data_loss", "physics_loss"}
    {"event": "progress", "progress", "epoch", "loss", "phase"}   (a locator job: its own 0..1)
    {"event": "succeeded", "model_id", "metrics", "plots"}  |  {"event": "failed", "error"}
    {"event": "cancelled"}

It reads the `JobSubmit` as the first line of its stdin, and `cancel` as a later line; it then
stops at its next progress report (every 1 % of the epochs). When its stdin closes (the parent
died) it stops the same way. It ignores SIGTERM and SIGINT: the parent decides when it stops.

A job with `locator` trains a CNN object locator instead (`services.perception.locator_job`:
render, train, calibrate) and stores it under `--locators` (`<data_dir>/locators/`); its
`model_id` is the locator's id.

The trainers are imported inside the job, not with this module: the runner imports it (for its
name and `finite_metrics`), and a trainer that cannot load is reported as the job's failure.
"""

from __future__ import annotations

import argparse
import inspect
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from services.common.messages import JobSubmit
from services.common.priority import normal_scheduler

log = logging.getLogger(__name__)


def finite_metrics(metrics: object) -> dict[str, float]:
    """The finite numbers of a metrics dict, by name (anything else left out): what JSON and
    `JobProgress.metrics` can carry."""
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
        from services.pinn.planar import TrainingCancelled, train
        from services.pinn.registry import Registry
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
        metrics=finite_metrics(metrics),
        plots=sorted(plot_names),
    )
    return 0


def _train_spatial(
    submit: JobSubmit, registry_root: Path, threads: int, emit, cancelled: threading.Event
) -> int:
    """The worker's job for a URDF arm: self-supervised spatial PINN training, then the registry."""
    try:
        from services.pinn.registry import Registry
        from services.pinn.spatial import plots, spatial_training_config, train_spatial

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
        figures = plots.training_plots(result.loss_history, config.arm, config.position_only)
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
    emit(event="succeeded", model_id=locator_id, metrics=finite_metrics(metrics), plots=[])
    return 0


if __name__ == "__main__":
    sys.exit(worker_main())
