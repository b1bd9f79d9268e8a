"""Robot Framework keyword library of pinnbot: drives the gateway over HTTP.

One library class, `PinnbotLibrary`, composed of keyword component classes (gateway health,
training, models, the arm and its scene, reporting), in the manner of SeleniumLibrary. The
components share one `_Gateway` (an httpx client) and one `_Run` record of what this run did,
from which `Write Summary` builds `summary.json`.

The file is self-contained on purpose: Robot Framework imports it by path
(`Library    PinnbotLibrary.py`), and `make docs` runs Libdoc on it.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import math
import time
from dataclasses import dataclass, field
from datetime import timedelta
from html import escape
from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
from robot.api import logger
from robot.api.deco import keyword, library

__version__ = "0.1.0"

TERMINAL_STATUSES = ("succeeded", "failed", "cancelled")
POLL_INTERVAL_S = 0.05
"""How often `Wait Until Arm Reaches Object` reads the arm's state (20 Hz)."""
JOB_POLL_INTERVAL_S = 0.5
PROGRESS_LOG_STEP = 0.1
"""A training job's progress goes into the log at every tenth of its epochs (and status change)."""


class GatewayError(AssertionError):
    """A gateway answer that the keyword did not expect; the message names route and status."""


# ---------------------------------------------------------------- pure helpers (no HTTP)


def parse_point(value: Any, name: str = "position") -> list[float]:
    """`[x, y]`, `(x, y)` or the string `"x, y"` → `[x, y]` as finite floats (metres)."""
    if isinstance(value, str):
        parts = [p for p in value.replace("[", " ").replace("]", " ").replace(",", " ").split() if p]
    else:
        try:
            parts = list(value)
        except TypeError:
            raise ValueError(f"{name}: expected two numbers x, y, got {value!r}") from None
    if len(parts) != 2:
        raise ValueError(f"{name}: expected two numbers x, y, got {value!r}")
    try:
        point = [float(parts[0]), float(parts[1])]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected two numbers x, y, got {value!r}") from None
    if not all(math.isfinite(v) for v in point):
        raise ValueError(f"{name}: must be finite numbers, got {value!r}")
    return point


def positions_along_line(count: int, slope: float, intercept: float, x_min: float, x_max: float,
                         margin: float = 0.0) -> list[list[float]]:
    """`count` equidistant points (x, m·x + c) from `x_min + margin` to `x_max - margin`."""
    if count < 1:
        raise ValueError(f"count: must be at least 1, got {count}")
    lo, hi = x_min + margin, x_max - margin
    if hi < lo:
        raise ValueError(f"margin: {margin} leaves nothing of the line [{x_min}, {x_max}]")
    if count == 1:
        xs = [(lo + hi) / 2.0]
    else:
        xs = [lo + (hi - lo) * i / (count - 1) for i in range(count)]
    return [[round(x, 6), round(slope * x + intercept, 6)] for x in xs]


def route_from(start: list[float], positions: list[list[float]], max_step: float) -> list[tuple[list[float], bool]]:
    """The positions in the order to visit them from `start`, with waypoints between them.

    The camera looks down from the end effector and sees only a patch of the table around it,
    so an object the arm is to reach must lie within that patch of where the arm is: the route
    starts at whichever end of `positions` is nearer to `start`, and between any two stops
    further apart than `max_step` (m) it inserts equidistant waypoints on the straight segment.
    Returns (position, is_waypoint) pairs.
    """
    if not max_step > 0:
        raise ValueError(f"max_step: must be > 0, got {max_step}")
    stops = [parse_point(p) for p in positions]
    if len(stops) > 1 and distance(start, stops[-1]) < distance(start, stops[0]):
        stops.reverse()
    route: list[tuple[list[float], bool]] = []
    previous = parse_point(start, "start")
    for stop in stops:
        n = math.ceil(distance(previous, stop) / max_step - 1e-9)
        for i in range(1, n):
            f = i / n
            route.append(([round(previous[0] + f * (stop[0] - previous[0]), 6),
                           round(previous[1] + f * (stop[1] - previous[1]), 6)], True))
        route.append((stop, False))
        previous = stop
    return route


def distance(a: list[float], b: list[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def finite_or_none(value: Any) -> Any:
    """JSON has no NaN: a non-finite number becomes null, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def latency_table_html(latency: dict[str, dict[str, float]]) -> str:
    rows = "".join(
        f"<tr><td>{escape(stage)}</td><td>{_fmt(v.get('p50'))}</td><td>{_fmt(v.get('p99'))}</td>"
        f"<td>{int(v.get('count') or 0)}</td></tr>"
        for stage, v in latency.items()
    )
    return (
        "<table border='1' cellpadding='4' style='border-collapse:collapse'>"
        "<tr><th>stage</th><th>p50 (ms)</th><th>p99 (ms)</th><th>samples</th></tr>"
        f"{rows}</table>"
    )


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{float(value):.2f}"


def png_img_html(png: bytes, title: str, width: int = 640) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (
        f"<p><b>{escape(title)}</b></p>"
        f"<img src='data:image/png;base64,{data}' width='{width}' alt='{escape(title)}'>"
    )


def latency_chart_png(latency: dict[str, dict[str, float]]) -> bytes:
    """A bar chart of p50 and p99 per stage (ms, log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    stages = [s for s, v in latency.items() if _positive(v.get("p50")) or _positive(v.get("p99"))]
    fig = Figure(figsize=(8, 4), dpi=100)
    ax = fig.subplots()
    xs = range(len(stages))
    p50 = [latency[s].get("p50") or 0.0 for s in stages]
    p99 = [latency[s].get("p99") or 0.0 for s in stages]
    ax.bar([x - 0.2 for x in xs], p50, width=0.4, label="p50")
    ax.bar([x + 0.2 for x in xs], p99, width=0.4, label="p99")
    ax.set_xticks(list(xs), stages, rotation=30, ha="right")
    ax.set_ylabel("latency (ms)")
    if any(v > 0 for v in p50 + p99):
        ax.set_yscale("log")
    ax.set_title("pinnbot loop latency per stage")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def reach_plot_png(placements: list[dict], line: dict | None) -> bytes:
    """The end effector's path (top view) towards each placed object, with the line if known."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.subplots()
    if line:
        xs = [line["x_min"], line["x_max"]]
        ax.plot(xs, [line["slope"] * x + line["intercept"] for x in xs], "k--", lw=1, label="line")
    for i, p in enumerate(placements):
        path = p.get("path") or []
        if path:
            ax.plot([q[0] for q in path], [q[1] for q in path], "-", lw=1, alpha=0.8)
        if p.get("position") is None:
            continue
        marker = "o" if p.get("reached") else "x"
        colour = "tab:gray" if p.get("waypoint") else "tab:red"
        ax.plot(p["position"][0], p["position"][1], marker, ms=5 if p.get("waypoint") else 8, color=colour)
        ax.annotate(str(i + 1), p["position"], textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.plot(0, 0, "ks", ms=6, label="base")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("end-effector path to each object\n(o reached, x missed; grey: waypoints)")
    ax.legend(loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _positive(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def _seconds(timeout: timedelta | float | int) -> float:
    return timeout.total_seconds() if isinstance(timeout, timedelta) else float(timeout)


# ---------------------------------------------------------------- shared state


class _Gateway:
    """One httpx client for the gateway; the bearer token (if any) goes with every request."""

    def __init__(self, base_url: str, api_token: str | None, request_timeout: float) -> None:
        self.base_url = base_url.rstrip("/")
        headers = {"Accept": "application/json"}
        if api_token:
            headers["Authorization"] = f"Bearer {api_token}"
        self.client = httpx.Client(base_url=self.base_url, headers=headers, timeout=request_timeout)

    def request(self, method: str, path: str, *, json_body: Any = None, params: dict | None = None,
                expect: tuple[int, ...] = (200,), timeout: float | None = None) -> httpx.Response:
        kwargs: dict[str, Any] = {}
        if json_body is not None:
            kwargs["json"] = json_body
        if params is not None:
            kwargs["params"] = params
        if timeout is not None:
            kwargs["timeout"] = timeout
        try:
            response = self.client.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise GatewayError(f"{method} {self.base_url}{path}: {type(exc).__name__}: {exc}") from None
        if response.status_code not in expect:
            raise GatewayError(
                f"{method} {path} answered {response.status_code} (expected {', '.join(map(str, expect))}): "
                f"{response.text[:500]}"
            )
        return response

    def get_json(self, path: str, **kwargs: Any) -> Any:
        return self.request("GET", path, **kwargs).json()

    def close(self) -> None:
        self.client.close()


@dataclass
class _Run:
    """What this run did, for `Write Summary`."""

    started: float = field(default_factory=time.time)
    job: dict | None = None
    training: dict | None = None
    """The training request as sent."""
    training_seconds: float | None = None
    deployed_model: str | None = None
    placements: list[dict] = field(default_factory=list)
    latency: dict[str, dict[str, float]] | None = None
    plots: list[str] = field(default_factory=list)
    """Files this run saved (training plots fetched from the gateway, charts)."""
    objects: dict[str, list[float]] = field(default_factory=dict)
    """Where each object this run placed is (world, m)."""
    route_waypoints: set[tuple[float, float]] = field(default_factory=set)
    waypoint_objects: set[str] = field(default_factory=set)
    """Objects placed as waypoints of a route rather than as the user's positions."""


class _Component:
    _gateway: _Gateway
    _run: _Run


# ---------------------------------------------------------------- keyword components


class GatewayKeywords(_Component):
    @keyword("Wait Until Gateway Is Ready")
    def wait_until_gateway_is_ready(self, timeout: timedelta = timedelta(minutes=2)) -> dict:
        """Polls `GET /readyz` until it answers 200 and returns its body.

        Ready means: Zenoh connected, every service's liveliness token present and a model
        deployed. While it answers 503 the body (what is missing) goes into the log each time it
        changes; a refused connection counts as not ready yet. Fails after ``timeout`` with the
        last answer.
        """
        deadline = time.monotonic() + _seconds(timeout)
        last = None
        while True:
            try:
                response = self._gateway.client.get("/readyz", timeout=5.0)
                answer = f"{response.status_code} {response.text[:500]}"
                if response.status_code == 200:
                    logger.info(f"gateway ready: {response.text[:500]}")
                    return _json_or_text(response)
            except httpx.HTTPError as exc:
                answer = f"{type(exc).__name__}: {exc}"
            if answer != last:
                logger.info(f"not ready yet: {answer}")
                last = answer
            if time.monotonic() > deadline:
                raise AssertionError(f"gateway {self._gateway.base_url} not ready after {_seconds(timeout):g} s: {last}")
            time.sleep(JOB_POLL_INTERVAL_S)

    @keyword("Gateway Should Be Alive")
    def gateway_should_be_alive(self) -> None:
        """Fails unless `GET /healthz` answers 200."""
        self._gateway.request("GET", "/healthz")


class TrainingKeywords(_Component):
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
                "kind": "line", "slope": slope, "intercept": intercept, "x_min": x_min, "x_max": x_max,
                "n_train": n_train, "n_eval": n_eval,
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
        response = self._gateway.request("POST", "/train", json_body=body, expect=(201, 202))
        job = response.json()
        job_id = job.get("job_id")
        if not job_id:
            raise GatewayError(f"POST /train answered without a job_id: {response.text[:500]}")
        self._run.training = body
        self._run.job = job
        logger.info(f"training job {job_id} submitted ({response.headers.get('location', '')}): "
                    f"{json.dumps(body)}")
        return job_id

    @keyword("Wait Until Training Finishes")
    def wait_until_training_finishes(self, job_id: str | None = None,
                                     timeout: timedelta = timedelta(minutes=10)) -> dict:
        """Follows a job's progress into the log until it ends; returns the final job.

        Reads the job's event stream (`GET /train/{job_id}/events`, server-sent events) and falls
        back to polling `GET /train/{job_id}` when the stream is not there. Fails when the job
        ends other than ``succeeded`` (with its error) or after ``timeout``. ``job_id`` defaults
        to the job this run started last.
        """
        job_id = job_id or self._started_job_id()
        started = time.monotonic()
        deadline = started + _seconds(timeout)
        follower = _ProgressLog(job_id)
        try:
            self._follow_events(job_id, deadline, follower)
        except _StreamUnavailable as exc:
            logger.debug(f"event stream unavailable ({exc}); polling")
        job = self._poll_until_terminal(job_id, deadline, follower, timeout)
        self._run.job = job
        self._run.training_seconds = time.monotonic() - started
        if job.get("status") != "succeeded":
            raise AssertionError(f"training job {job_id} {job.get('status')}: {job.get('error') or 'no error given'}")
        logger.info(f"training job {job_id} succeeded in {self._run.training_seconds:.1f} s: "
                    f"model {job.get('model_id')}, metrics {json.dumps(job.get('metrics', {}))}")
        return job

    @keyword("Metric Should Be At Least")
    def metric_should_be_at_least(self, name: str, minimum: float, job: dict | None = None) -> float:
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
            response = self._gateway.request("GET", url, expect=(200,))
            if not response.content.startswith(b"\x89PNG"):
                raise GatewayError(f"GET {url} did not answer a PNG ({response.headers.get('content-type')})")
            name = url.rsplit("/", 1)[-1]
            logger.info(png_img_html(response.content, f"{model_id}: {name}"), html=True)
            if save_dir:
                path = Path(save_dir) / f"{model_id}_{name}"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(response.content)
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
            raise AssertionError("no training job of this run has succeeded (see the training task)")
        return job

    def _metric(self, name: str, job: dict | None) -> float:
        job = job or self._finished_job()
        metrics = job.get("metrics") or {}
        if name not in metrics or metrics[name] is None:
            raise AssertionError(f"job {job.get('job_id')} has no metric {name!r}; it has {sorted(metrics)}")
        return float(metrics[name])

    def _plot_url(self, model_id: str, plot: str) -> str:
        if "/" in plot:  # a URL or an absolute route, as the gateway lists them
            return plot
        return f"/models/{quote(model_id, safe='')}/plots/{quote(plot, safe='')}"

    def _follow_events(self, job_id: str, deadline: float, follower: "_ProgressLog") -> None:
        path = f"/train/{quote(job_id, safe='')}/events"
        remaining = max(deadline - time.monotonic(), 1.0)
        timeout = httpx.Timeout(connect=5.0, read=min(remaining, 30.0), write=5.0, pool=5.0)
        try:
            with self._gateway.client.stream("GET", path, timeout=timeout,
                                             headers={"Accept": "text/event-stream"}) as response:
                if response.status_code != 200:
                    raise _StreamUnavailable(f"{response.status_code}")
                data: list[str] = []
                for line in response.iter_lines():
                    if line.startswith("data:"):
                        data.append(line[5:].strip())
                    elif line == "" and data:
                        try:
                            event = json.loads("\n".join(data))
                        except ValueError:
                            event = None
                        data = []
                        if isinstance(event, dict) and follower.update(event):
                            return
                    if time.monotonic() > deadline:
                        return
        except httpx.HTTPError as exc:
            raise _StreamUnavailable(f"{type(exc).__name__}: {exc}") from None

    def _poll_until_terminal(self, job_id: str, deadline: float, follower: "_ProgressLog",
                             timeout: timedelta) -> dict:
        path = f"/train/{quote(job_id, safe='')}"
        job: dict = {}
        while True:
            try:
                job = self._gateway.get_json(path)
            except GatewayError as exc:  # a gateway restarting is not the job failing
                if time.monotonic() > deadline:
                    raise AssertionError(f"training job {job_id}: no answer after {_seconds(timeout):g} s: {exc}") from None
                logger.debug(f"job {job_id}: {exc}")
                time.sleep(JOB_POLL_INTERVAL_S)
                continue
            follower.update(job)
            if job.get("status") in TERMINAL_STATUSES:
                return job
            if time.monotonic() > deadline:
                raise AssertionError(f"training job {job_id} still {job.get('status')} after {_seconds(timeout):g} s "
                                     f"(progress {float(job.get('progress') or 0):.0%})")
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
            logger.info(f"job {self.job_id}: {status}, epoch {job.get('epoch', 0)}, {progress:.0%}{loss_text}")
            self.status, self.bucket = status, bucket
        return status in TERMINAL_STATUSES


class ModelKeywords(_Component):
    @keyword("Deploy Model")
    def deploy_model(self, model_id: str | None = None, robot_id: str = "arm0") -> dict:
        """Deploys a model for ``robot_id`` (`POST /models/{model_id}/deploy`); returns the answer.

        ``model_id`` defaults to the model this run trained. From then on the model serves
        `/infer` and the loop.
        """
        model_id = model_id or self._trained_model_id()
        answer = self._gateway.request(
            "POST", f"/models/{quote(model_id, safe='')}/deploy", params={"robot_id": robot_id}, expect=(200, 201, 202)
        )
        self._run.deployed_model = model_id
        logger.info(f"model {model_id} deployed for {robot_id}")
        return _json_or_text(answer)

    @keyword("Deployed Model Should Be")
    def deployed_model_should_be(self, model_id: str | None = None, robot_id: str = "arm0") -> None:
        """Fails unless `GET /models` says ``model_id`` serves ``robot_id``."""
        model_id = model_id or self._trained_model_id()
        registry = self._gateway.get_json("/models")
        deployed = (registry.get("deployed") or {}).get(robot_id) if isinstance(registry, dict) else None
        if deployed != model_id:
            raise AssertionError(f"deployed model for {robot_id} should be {model_id}, is {deployed}")

    def _trained_model_id(self) -> str:
        job = self._run.job or {}
        if job.get("status") != "succeeded" or not job.get("model_id"):
            raise AssertionError("no model was trained in this run (see the training task)")
        return job["model_id"]


class RobotKeywords(_Component):
    @keyword("Positions Along Line")
    def positions_along_line_keyword(self, count: int, slope: float = 0.5, intercept: float = 0.2,
                                     x_min: float = -0.3, x_max: float = 0.6, margin: float = 0.0) -> list:
        """``count`` equidistant positions [x, y] on the line y = ``slope``·x + ``intercept``.

        From ``x_min`` + ``margin`` to ``x_max`` − ``margin`` (m), ends included.
        """
        return positions_along_line(count, slope, intercept, x_min, x_max, margin)

    @keyword("Route From End Effector")
    def route_from_end_effector(self, positions: list, max_step: float = 0.12, robot_id: str = "arm0") -> list:
        """The ``positions`` in visiting order from where the end effector is now, with waypoints.

        The loop acts only on objects its end-effector camera sees, so consecutive objects must
        be close: the route starts at the end of ``positions`` nearer to the end effector and puts
        equidistant waypoints wherever two stops are more than ``max_step`` (m) apart (keep it
        below the half-width of the camera's view on the table). Returns the list of [x, y];
        waypoints are marked as such in the summary.
        """
        state = self.robot_state(robot_id)
        start = parse_point(state.get("end_effector"), "end_effector")
        route = route_from(start, positions, max_step)
        for point, is_waypoint in route:
            if is_waypoint:
                self._run.route_waypoints.add(tuple(point))
        logger.info(f"route from the end effector at ({start[0]:.3f}, {start[1]:.3f}): "
                    + ", ".join(f"({p[0]:.3f}, {p[1]:.3f}){'*' if w else ''}" for p, w in route)
                    + " (* waypoint)")
        return [point for point, _ in route]

    @keyword("Robot State")
    def robot_state(self, robot_id: str = "arm0") -> dict:
        """`GET /robots/{robot_id}/state`: joint positions, end effector, objects, last detection."""
        return self._gateway.get_json(f"/robots/{quote(robot_id, safe='')}/state")

    @keyword("Place Object")
    def place_object(self, position: Any, robot_id: str = "arm0") -> str:
        """Places an object at ``position`` (world x, y in m: a list or ``x, y``); returns its id."""
        point = parse_point(position)
        answer = self._gateway.request(
            "POST", f"/robots/{quote(robot_id, safe='')}/objects", json_body={"position": point}, expect=(200, 201)
        ).json()
        object_id = answer.get("object_id")
        if not object_id:
            raise GatewayError(f"placing an object answered without object_id: {answer}")
        self._run.objects[object_id] = point
        if tuple(point) in self._run.route_waypoints:
            self._run.waypoint_objects.add(object_id)
        logger.info(f"object {object_id} placed at ({point[0]:.4f}, {point[1]:.4f}) m")
        return object_id

    @keyword("Remove Object")
    def remove_object(self, object_id: str, robot_id: str = "arm0") -> None:
        """Removes a placed object (`DELETE /robots/{robot_id}/objects/{object_id}`)."""
        self._gateway.request(
            "DELETE", f"/robots/{quote(robot_id, safe='')}/objects/{quote(object_id, safe='')}", expect=(200, 202, 204)
        )
        logger.info(f"object {object_id} removed")

    @keyword("Wait Until Arm Reaches Object")
    def wait_until_arm_reaches_object(
        self,
        object_id: str,
        tolerance: float = 0.002,
        timeout: timedelta = timedelta(seconds=30),
        hold: timedelta = timedelta(0),
        robot_id: str = "arm0",
    ) -> float:
        """Polls the arm's state until its end effector is within ``tolerance`` (m) of the object.

        The end effector must stay within tolerance for ``hold`` (0: the first reading within
        counts). Returns the final distance (m). Fails after ``timeout`` with the closest distance
        seen. The outcome (reached or not, the final distance, the time it took, the path) is
        recorded for `Write Summary`.
        """
        target = self._run.objects.get(object_id)
        started = time.monotonic()
        deadline = started + _seconds(timeout)
        hold_s = _seconds(hold)
        path: list[list[float]] = []
        record = {"object_id": object_id, "position": target,
                  "waypoint": object_id in self._run.waypoint_objects, "reached": False, "final_error_m": None,
                  "closest_m": None, "seconds": None, "path": path}
        self._run.placements.append(record)
        within_since: float | None = None
        closest = math.inf
        error = math.inf
        ee: list[float] = []
        state: dict = {}
        while True:
            try:
                state = self.robot_state(robot_id)
            except GatewayError as exc:  # a service restarting: keep waiting until the timeout
                if time.monotonic() > deadline:
                    record.update(final_error_m=error if math.isfinite(error) else None,
                                  closest_m=closest if math.isfinite(closest) else None,
                                  seconds=time.monotonic() - started)
                    raise AssertionError(f"arm did not reach object {object_id}: no state after {_seconds(timeout):g} s: {exc}") from None
                time.sleep(POLL_INTERVAL_S)
                continue
            if target is None:
                target = _object_position(state, object_id)
                record["position"] = target
            ee = [float(v) for v in state.get("end_effector") or []]
            now = time.monotonic()
            if len(ee) == 2 and target is not None:
                if not path or distance(path[-1], ee) > 1e-4:
                    path.append([round(ee[0], 5), round(ee[1], 5)])
                error = distance(ee, target)
                closest = min(closest, error)
                if error <= tolerance:
                    within_since = within_since if within_since is not None else now
                    if now - within_since >= hold_s:
                        record.update(reached=True, final_error_m=error, closest_m=closest, seconds=now - started)
                        logger.info(f"object {object_id} reached in {now - started:.2f} s: end effector "
                                    f"{error * 1e3:.2f} mm from it (tolerance {tolerance * 1e3:.2f} mm)")
                        return error
                else:
                    within_since = None
            if now > deadline:
                record.update(final_error_m=error if math.isfinite(error) else None,
                              closest_m=closest if math.isfinite(closest) else None, seconds=now - started)
                where = "unknown" if target is None else f"({target[0]:.4f}, {target[1]:.4f})"
                raise AssertionError(
                    f"arm did not reach object {object_id} at {where} within {tolerance * 1e3:.2f} mm in {_seconds(timeout):g} s: "
                    f"end effector {ee}, {_mm(error)} away (closest {_mm(closest)}); last detection "
                    f"{json.dumps(state.get('last_detection'))[:300]}"
                )
            time.sleep(POLL_INTERVAL_S)

    @keyword("All Placed Objects Should Be Reached")
    def all_placed_objects_should_be_reached(self, minimum: int = 1) -> int:
        """Fails unless at least ``minimum`` objects were placed in this run and every one was reached.

        Returns how many were reached.
        """
        placed = len(self._run.placements)
        reached = sum(1 for p in self._run.placements if p["reached"])
        missed = [p["object_id"] for p in self._run.placements if not p["reached"]]
        if placed < minimum or missed:
            raise AssertionError(f"all placed objects should be reached (at least {minimum}): placed {placed}, "
                                 f"reached {reached}" + (f", missed {missed}" if missed else ""))
        return reached


class ReportKeywords(_Component):
    @keyword("Get Latency")
    def get_latency(self, robot_id: str = "arm0") -> dict:
        """`GET /robots/{robot_id}/latency`: ``{stage: {p50, p99, count}}`` in ms.

        The gateway answers ``{"robot_id": ..., "stages": {stage: ...}}``; this returns the stages.
        """
        latency = self._gateway.get_json(f"/robots/{quote(robot_id, safe='')}/latency")
        if isinstance(latency, dict) and isinstance(latency.get("stages"), dict):
            latency = latency["stages"]
        if not isinstance(latency, dict):
            raise GatewayError(f"latency should be an object of stages, got {latency!r}"[:300])
        self._run.latency = latency
        return latency

    @keyword("Log Latency Table")
    def log_latency_table(self, robot_id: str = "arm0", save_dir: str | None = None) -> dict:
        """Puts the loop's per-stage latency (p50, p99 in ms) into the log as a table and a chart.

        With ``save_dir`` the chart is also written there as ``latency.png``. Returns the
        latency.
        """
        latency = self.get_latency(robot_id)
        logger.info(latency_table_html(latency), html=True)
        if latency:
            png = latency_chart_png(latency)
            logger.info(png_img_html(png, "latency per stage"), html=True)
            if save_dir:
                path = Path(save_dir) / "latency.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(png)
                self._run.plots.append(str(path))
        return latency

    @keyword("Latency Should Include Stage")
    def latency_should_include_stage(self, stage: str, latency: dict | None = None) -> None:
        """Fails unless ``stage`` has samples and finite p50 and p99 (``latency`` defaults to the last read)."""
        latency = latency if latency is not None else (self._run.latency or self.get_latency())
        entry = latency.get(stage)
        if not entry:
            raise AssertionError(f"latency should include stage {stage!r}; it has {sorted(latency)}")
        for q in ("p50", "p99"):
            value = entry.get(q)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise AssertionError(f"latency of {stage} should have a finite {q}, has {value!r}")

    @keyword("Write Summary")
    def write_summary(self, path: str = "out/demo/summary.json", robot_id: str = "arm0") -> dict:
        """Writes this run's summary as JSON to ``path`` and returns it.

        Keys: ``placements`` and ``reached`` (counts), ``objects`` (each placement: position,
        reached, final error, seconds), ``final_errors_m``, ``max_final_error_m``,
        ``latency_ms`` (``{stage: {p50, p99, count}}``, ``end_to_end`` among them), the job,
        model and metrics. The latency is read again if the gateway answers; the end-effector
        paths go into ``reach.png`` beside the summary. Meant for the suite teardown, so it also
        runs when a task failed.
        """
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.get_latency(robot_id)
        except (GatewayError, ValueError) as exc:
            logger.warn(f"latency not read for the summary: {exc}")
        job = self._run.job or {}
        placements = self._run.placements
        finals = [p["final_error_m"] for p in placements]
        known = [e for e in finals if e is not None]
        training = self._run.training or {}
        line = training.get("dataset") if (training.get("dataset") or {}).get("kind") == "line" else None
        if placements:
            try:
                png = reach_plot_png(placements, line)
                (out.parent / "reach.png").write_bytes(png)
                self._run.plots.append(str(out.parent / "reach.png"))
                logger.info(png_img_html(png, "end-effector paths"), html=True)
            except Exception as exc:  # noqa: BLE001 - a plot must not lose the summary
                logger.warn(f"reach plot failed: {exc}")
        if self._run.latency:
            # Redrawn from the latency just read, so that the chart and summary.json agree.
            latency_png = out.parent / "latency.png"
            try:
                latency_png.write_bytes(latency_chart_png(self._run.latency))
                self._run.plots.append(str(latency_png))
            except Exception as exc:  # noqa: BLE001 - a chart must not lose the summary
                logger.warn(f"latency chart failed: {exc}")
        summary = {
            "base_url": self._gateway.base_url,
            "robot_id": robot_id,
            "placements": len(placements),
            "reached": sum(1 for p in placements if p["reached"]),
            "line_placements": sum(1 for p in placements if not p.get("waypoint")),
            "line_reached": sum(1 for p in placements if p["reached"] and not p.get("waypoint")),
            "final_errors_m": finals,
            "max_final_error_m": max(known) if known else None,
            "objects": [{k: v for k, v in p.items() if k != "path"} for p in placements],
            "latency_ms": {
                stage: {"p50": v.get("p50"), "p99": v.get("p99"), "count": v.get("count")}
                for stage, v in (self._run.latency or {}).items()
            },
            "job_id": job.get("job_id"),
            "job_status": job.get("status"),
            "model_id": job.get("model_id"),
            "deployed_model": self._run.deployed_model,
            "metrics": job.get("metrics") or {},
            "training": training,
            "training_seconds": self._run.training_seconds,
            "plots": list(dict.fromkeys(self._run.plots)),
            "elapsed_s": time.time() - self._run.started,
        }
        summary = finite_or_none(summary)
        out.write_text(json.dumps(summary, indent=2) + "\n")
        logger.info(f"summary written to {out}:\n{json.dumps(summary, indent=2)}")
        return summary


def _json_or_text(response: httpx.Response) -> Any:
    try:
        return response.json()
    except ValueError:
        return response.text


def _object_position(state: dict, object_id: str) -> list[float] | None:
    for obj in state.get("objects") or []:
        if obj.get("object_id") == object_id:
            return parse_point(obj.get("position"))
    return None


def _mm(metres: float) -> str:
    return f"{metres * 1e3:.2f} mm" if math.isfinite(metres) else "unknown"


# ---------------------------------------------------------------- the library


@library(scope="SUITE", version=__version__, auto_keywords=False)
class PinnbotLibrary(GatewayKeywords, TrainingKeywords, ModelKeywords, RobotKeywords, ReportKeywords):
    """Keywords that drive pinnbot through its HTTP gateway: train, deploy, reach, report.

    The library talks to the FastAPI gateway (``base_url``, default http://127.0.0.1:8080),
    sending ``Authorization: Bearer <api_token>`` when a token is given (the gateway requires it
    on mutating routes when it was started with ``PINNBOT_API_TOKEN``). It keeps a record of
    what the run did (the training job, the deployed model, every placement and its outcome, the
    latency) so that `Write Summary` can write ``summary.json``.

    Units are SI: positions and tolerances in metres, angles in radians; latency in
    milliseconds. Waiting keywords are named ``Wait Until ...`` and take a ``timeout`` in Robot
    Framework's time format (``30 s``, ``2 min``).

    = Example =

    | ***** Settings *****
    | Library    PinnbotLibrary.py    base_url=http://127.0.0.1:8080
    | Suite Setup    Wait Until Gateway Is Ready    timeout=2 min
    |
    | ***** Tasks *****
    | Train, Deploy And Reach
    |     ${job_id}=    Start Training    epochs=2000
    |     Wait Until Training Finishes    ${job_id}    timeout=5 min
    |     Metric Should Be At Least    accuracy_pct    96.2
    |     Deploy Model
    |     ${object}=    Place Object    0.3, 0.35
    |     Wait Until Arm Reaches Object    ${object}    tolerance=0.002    timeout=30 s
    |     Remove Object    ${object}
    |     Write Summary    out/demo/summary.json
    """

    ROBOT_LIBRARY_DOC_FORMAT = "ROBOT"

    def __init__(self, base_url: str = "http://127.0.0.1:8080", api_token: str | None = None,
                 request_timeout: float = 10.0) -> None:
        """``base_url``: the gateway. ``api_token``: its bearer token, if it runs with one (empty:
        none). ``request_timeout``: seconds for one HTTP request (waits have their own timeouts).
        """
        self._gateway = _Gateway(base_url, api_token or None, request_timeout)
        self._run = _Run()
        # httpx logs every request at INFO, which Robot Framework would put into the log: the
        # arm's state alone is read 20 times a second while waiting.
        logging.getLogger("httpx").setLevel(logging.WARNING)
        # The library is its own listener, so that its HTTP client closes with the suite.
        self.ROBOT_LIBRARY_LISTENER = self

    ROBOT_LISTENER_API_VERSION = 3

    def close(self) -> None:
        """Listener hook (not a keyword): the library leaves scope."""
        self._gateway.close()
