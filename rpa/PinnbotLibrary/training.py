"""Keywords: start a training job, follow it to its end, check its metrics, fetch its plots."""

from __future__ import annotations

import json
import re
import time
from contextlib import closing
from datetime import timedelta
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote

from pinnbot_client import PinnbotError
from robot.api import logger
from robot.api.deco import keyword

from .charts import png_img_html
from .client import GatewayError
from .context import Component
from .geometry import seconds

TERMINAL_STATUSES = ("succeeded", "failed", "cancelled")
JOB_POLL_INTERVAL_S = 0.5
PROGRESS_LOG_STEP = 0.1
"""A training job's progress goes into the log at every tenth of its epochs (and status change)."""
PLOT_ROUTE = re.compile(r"^(?:[a-z]+://[^/]+)?/models/([^/]+)/plots/([^/?#]+)$")
"""A plot URL as a job lists it (`/models/{model_id}/plots/{name}`, or absolute)."""


class TrainingKeywords(Component):
    @keyword("Start Training")
    def start_training(
        self,
        l1: float = 0.5,
        l2: float = 0.4,
        dataset: str = "line",
        slope: float = 0.5,
        intercept: float = 0.2,
        x_min: float = -0.3,
        x_max: float = 0.6,
        n_train: int = 30,
        n_eval: int = 100,
        epochs: int = 10_000,
        physics_weight: float = 0.6,
        learning_rate: float | None = None,
        seed: int = 0,
        deploy: bool = False,
        robot_id: str = "arm0",
    ) -> str:
        """Submits a training job (`POST /train`) from the assistant's inputs; returns its job id.

        ``l1``, ``l2``: link lengths (m). ``dataset``: ``line`` (the paper's setting: ``n_train``
        labelled points on the first 60 % of the line y = ``slope``·x + ``intercept`` for x in
        [``x_min``, ``x_max``], ``n_eval`` evaluation points over all of it) or ``workspace``.
        ``physics_weight`` is the paper's λ. ``learning_rate`` left empty keeps the service's
        default.
        """
        if dataset == "line":
            data: dict[str, Any] = {
                "kind": "line",
                "slope": slope,
                "intercept": intercept,
                "x_min": x_min,
                "x_max": x_max,
                "n_train": n_train,
                "n_eval": n_eval,
            }
        elif dataset == "workspace":
            data = {"kind": "workspace"}
        else:
            raise ValueError(f"dataset: expected 'line' or 'workspace', got {dataset!r}")
        body: dict[str, Any] = {
            "robot_id": robot_id,
            "robot": {"kind": "planar2r", "link_lengths": [l1, l2]},
            "dataset": data,
            "physics_weight": physics_weight,
            "epochs": epochs,
            "seed": seed,
            "deploy": deploy,
        }
        if learning_rate is not None:
            body["learning_rate"] = learning_rate
        config = {k: v for k, v in body.items() if k not in ("robot_id", "deploy")}
        with self._gateway.errors():
            job = self._api.train(robot_id=robot_id, deploy=deploy, **config)
        self._run.training = body
        self._run.job = job.body
        logger.info(f"training job {job.job_id} submitted: {json.dumps(body)}")
        return job.job_id

    @keyword("Wait Until Training Finishes")
    def wait_until_training_finishes(
        self, job_id: str | None = None, timeout: timedelta = timedelta(minutes=10)
    ) -> dict:
        """Follows a job's progress into the log until it ends; returns the final job.

        Reads the job's event stream (`GET /train/{job_id}/events`, server-sent events) and falls
        back to polling `GET /train/{job_id}` when the stream is not there. Fails when the job
        ends other than ``succeeded`` (with its error) or after ``timeout``. ``job_id`` defaults
        to the job this run started last.
        """
        job_id = job_id or self._started_job_id()
        started = time.monotonic()
        deadline = started + seconds(timeout)
        follower = _ProgressLog(job_id)
        try:
            self._follow_events(job_id, deadline, follower)
        except _StreamUnavailable as exc:
            logger.debug(f"event stream unavailable ({exc}); polling")
        job = self._poll_until_terminal(job_id, deadline, follower, timeout)
        self._run.job = job
        self._run.training_seconds = time.monotonic() - started
        if job.get("status") != "succeeded":
            raise AssertionError(
                f"training job {job_id} {job.get('status')}: {job.get('error') or 'no error given'}"
            )
        logger.info(
            f"training job {job_id} succeeded in {self._run.training_seconds:.1f} s: "
            f"model {job.get('model_id')}, metrics {json.dumps(job.get('metrics', {}))}"
        )
        return job

    @keyword("Metric Should Be At Least")
    def metric_should_be_at_least(
        self, name: str, minimum: float, job: dict | None = None
    ) -> float:
        """Fails unless the job's metric ``name`` is ≥ ``minimum``; returns the metric.

        ``job`` defaults to the job this run trained last. The pinn service's metrics include
        ``accuracy_pct`` and ``rmse_deg`` (on the untrained part of the line for a line dataset).
        """
        value = self._metric(name, job)
        if not value >= minimum:
            raise AssertionError(f"metric {name} = {value:g} should be at least {minimum:g}")
        logger.info(f"metric {name} = {value:g} ≥ {minimum:g}")
        return value

    @keyword("Metric Should Be At Most")
    def metric_should_be_at_most(self, name: str, maximum: float, job: dict | None = None) -> float:
        """Fails unless the job's metric ``name`` is ≤ ``maximum``; returns the metric."""
        value = self._metric(name, job)
        if not value <= maximum:
            raise AssertionError(f"metric {name} = {value:g} should be at most {maximum:g}")
        logger.info(f"metric {name} = {value:g} ≤ {maximum:g}")
        return value

    @keyword("Log Training Plots")
    def log_training_plots(self, job: dict | None = None, save_dir: str | None = None) -> list[str]:
        """Fetches the job's plots from the gateway and embeds them in the log; returns their URLs.

        The job lists its plot URLs (`GET /models/{model_id}/plots/{name}`). With ``save_dir``
        the PNGs are also written there, named ``<model_id>_<name>``. Fails when the job lists
        no plot or a plot cannot be fetched.
        """
        job = job or self._finished_job()
        model_id = job.get("model_id") or ""
        urls = [self._plot_url(model_id, p) for p in job.get("plots") or []]
        if not urls:
            raise AssertionError(f"training job {job.get('job_id')} lists no plots")
        for url in urls:
            route = PLOT_ROUTE.match(url)
            if route:
                plot_model, name = unquote(route[1]), unquote(route[2])
            else:  # some other URL: its last segment, of the job's model
                plot_model, name = model_id, url.rsplit("/", 1)[-1]
            with self._gateway.errors():
                png = self._api.plot(plot_model, name)
            if not png.startswith(b"\x89PNG"):
                raise GatewayError(f"GET {url} did not answer a PNG (it starts {png[:16]!r})")
            logger.info(png_img_html(png, f"{model_id}: {name}"), html=True)
            if save_dir:
                path = Path(save_dir) / f"{model_id}_{name}"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(png)
                self._run.plots.append(str(path))
        return urls

    # ------------------------------------------------------------ internals

    def _started_job_id(self) -> str:
        if not self._run.job or not self._run.job.get("job_id"):
            raise AssertionError("no training job was started in this run")
        return self._run.job["job_id"]

    def _finished_job(self) -> dict:
        job = self._run.job
        if not job or job.get("status") != "succeeded":
            raise AssertionError(
                "no training job of this run has succeeded (see the training task)"
            )
        return job

    def _metric(self, name: str, job: dict | None) -> float:
        job = job or self._finished_job()
        metrics = job.get("metrics") or {}
        if name not in metrics or metrics[name] is None:
            raise AssertionError(
                f"job {job.get('job_id')} has no metric {name!r}; it has {sorted(metrics)}"
            )
        return float(metrics[name])

    def _plot_url(self, model_id: str, plot: str) -> str:
        if "/" in plot:  # a URL or an absolute route, as the gateway lists them
            return plot
        return f"/models/{quote(model_id, safe='')}/plots/{quote(plot, safe='')}"

    def _follow_events(self, job_id: str, deadline: float, follower: _ProgressLog) -> None:
        remaining = max(deadline - time.monotonic(), 1.0)
        events = self._api.job_events(job_id, read_timeout=min(remaining, 30.0))
        try:
            # closing: the stream ends here, not whenever the generator is collected.
            with closing(events):
                for event in events:
                    if follower.update(event) or time.monotonic() > deadline:
                        return
        except PinnbotError as exc:  # no stream (404: an older gateway), or it broke off
            raise _StreamUnavailable(str(exc)) from None

    def _poll_until_terminal(
        self, job_id: str, deadline: float, follower: _ProgressLog, timeout: timedelta
    ) -> dict:
        job: dict = {}
        while True:
            try:
                with self._gateway.errors():
                    job = self._api.job(job_id).body
            except GatewayError as exc:  # a gateway restarting is not the job failing
                if time.monotonic() > deadline:
                    raise AssertionError(
                        f"training job {job_id}: no answer after {seconds(timeout):g} s: {exc}"
                    ) from None
                logger.debug(f"job {job_id}: {exc}")
                time.sleep(JOB_POLL_INTERVAL_S)
                continue
            follower.update(job)
            if job.get("status") in TERMINAL_STATUSES:
                return job
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"training job {job_id} still {job.get('status')} after {seconds(timeout):g} s "
                    f"(progress {float(job.get('progress') or 0):.0%})"
                )
            time.sleep(JOB_POLL_INTERVAL_S)


class _StreamUnavailable(Exception):
    pass


class _ProgressLog:
    """Writes a job's progress into the log at every tenth of its epochs and every status change."""

    def __init__(self, job_id: str) -> None:
        self.job_id = job_id
        self.status: str | None = None
        self.bucket = -1

    def update(self, job: dict) -> bool:
        """Logs if worth it; True when the job reached a terminal status."""
        status = job.get("status")
        progress = float(job.get("progress") or 0.0)
        bucket = int(progress / PROGRESS_LOG_STEP + 1e-9)
        if status != self.status or bucket > self.bucket:
            loss = job.get("loss")
            loss_text = f", loss {loss:.6g}" if isinstance(loss, (int, float)) else ""
            logger.info(
                f"job {self.job_id}: {status}, epoch {job.get('epoch', 0)}, {progress:.0%}{loss_text}"
            )
            self.status, self.bucket = status, bucket
        return status in TERMINAL_STATUSES
