"""`Client`: the pinnbot gateway over HTTP (JSON, and Apache Arrow for big batches), on one
kept-alive `httpx.Client`.

    with Client("http://127.0.0.1:8080", token=os.environ.get("PINNBOT_API_TOKEN")) as client:
        result = client.infer(np.array([[0.5, 0.3], [0.2, 0.6]]))

A batch of at least `arrow_min_rows` (4,096) targets goes as an Arrow IPC stream when `pyarrow`
is importable (`pip install pinnbot-client[arrow]`): raw float64 columns both ways, up to
1,048,576 rows a request; a smaller one, or any without pyarrow, as JSON. A batch larger than the
gateway takes in one request (JSON: 65,536 targets, and its body limit of 4 MiB: about 30,000
poses) is sent as several requests, in order, and the answers joined; the requests after the
first name the model that answered the first, so that a deploy in between cannot mix two models
in one result.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator, Mapping
from types import TracebackType
from typing import Any, Self
from urllib.parse import quote

import httpx
import numpy as np

from pinnbot_client import ik
from pinnbot_client.errors import (
    ApiError,
    BadGateway,
    NotReady,
    RequestTimeout,
    TransportError,
    error_for,
)
from pinnbot_client.ik import ARROW_STREAM
from pinnbot_client.results import (
    IKResult,
    Job,
    Latency,
    Models,
    Obstacle,
    Readiness,
    Robot,
    SceneObject,
)

__version__ = "0.1.0"

MAX_BATCH = 65_536
"""Targets the gateway takes in one JSON request (services/common/messages.py MAX_BATCH)."""
MAX_BODY_BYTES = 4 * 1024 * 1024
"""The gateway's default request body limit (PINNBOT_GATEWAY_MAX_BODY_BYTES)."""
MAX_ARROW_ROWS = 1_048_576
"""Rows the gateway takes in one Arrow request."""
ARROW_MIN_ROWS = 4096
"""Batches from this many rows go as Arrow (when pyarrow is importable)."""

DEFAULT_TIMEOUT_S = 30.0


def _path(*parts: str) -> str:
    return "/" + "/".join(quote(p, safe="") for p in parts)


def _floats(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


class Client:
    """The pinnbot gateway at `url`.

    `token` is sent as `Authorization: Bearer <token>` (the gateway's PINNBOT_API_TOKEN; every
    POST and DELETE needs it when the gateway has one). `timeout` (s, or an `httpx.Timeout`)
    bounds each request; `robot_id` is the robot of calls that do not name one. `max_batch` and
    `max_body_bytes` are where a JSON batch is split (the gateway's limits), `max_arrow_rows`
    an Arrow one. `arrow`: None (default) sends batches of at least `arrow_min_rows` targets as
    Arrow when pyarrow is importable, True always (ImportError without pyarrow), False never.
    `transport`, `headers`: passed to the `httpx.Client` (e.g.
    `httpx.HTTPTransport(retries=2)`), reachable as `.http`.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        token: str | None = None,
        *,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT_S,
        robot_id: str = "arm0",
        max_batch: int = MAX_BATCH,
        max_body_bytes: int = MAX_BODY_BYTES,
        transport: httpx.BaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
        arrow: bool | None = None,
        arrow_min_rows: int = ARROW_MIN_ROWS,
        max_arrow_rows: int = MAX_ARROW_ROWS,
    ) -> None:
        if arrow and ik.pyarrow_module() is None:
            raise ImportError("arrow=True needs pyarrow: pip install 'pinnbot-client[arrow]'")
        if max_arrow_rows < 1:
            raise ValueError(f"max_arrow_rows: at least 1, got {max_arrow_rows}")
        self.arrow = arrow
        self.arrow_min_rows = arrow_min_rows
        self.max_arrow_rows = max_arrow_rows
        if max_batch < 1:
            raise ValueError(f"max_batch: at least 1, got {max_batch}")
        if max_body_bytes < 1024:
            raise ValueError(f"max_body_bytes: at least 1024, got {max_body_bytes}")
        self.url = url.rstrip("/")
        self.robot_id = robot_id
        self.max_batch = max_batch
        self.max_body_bytes = max_body_bytes
        all_headers = {"User-Agent": f"pinnbot-client/{__version__}", **(headers or {})}
        if token:
            all_headers["Authorization"] = f"Bearer {token}"
        self.http = httpx.Client(
            base_url=self.url, timeout=timeout, headers=all_headers, transport=transport
        )

    # ------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Close the kept-alive connections."""
        self.http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r}, robot_id={self.robot_id!r})"

    # ------------------------------------------------------------ plumbing

    def _send(
        self,
        method: str,
        path: str,
        *,
        json_body: Mapping[str, Any] | None = None,
        content: bytes | None = None,
        params: Mapping[str, Any] | None = None,
        ok: tuple[int, ...] = (),
        content_type: str = "application/json",
    ) -> httpx.Response:
        """One request; the response if its status is 2xx (or in `ok`), else the ApiError for it."""
        headers = None
        if json_body is not None:
            content = ik.encode_json(json_body)
        if content is not None:
            headers = {"Content-Type": content_type}
            if content_type == ARROW_STREAM:
                headers["Accept"] = ARROW_STREAM
        try:
            response = self.http.request(
                method, path, content=content, params=params, headers=headers
            )
        except httpx.TimeoutException as exc:
            raise RequestTimeout(f"{method} {self.url}{path}: no answer in time ({exc})") from exc
        except httpx.HTTPError as exc:
            raise TransportError(f"{method} {self.url}{path}: {type(exc).__name__}: {exc}") from exc
        if response.is_success or response.status_code in ok:
            return response
        raise self._error(response, method, path)

    def _error(self, response: httpx.Response, method: str, path: str) -> ApiError:
        """The ApiError for an answer with an error status (its body read)."""
        try:
            body: Any = response.json()
        except ValueError:
            body = None
        return error_for(
            response.status_code, body, text=response.text, method=method, url=self.url + path
        )

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        response = self._send(method, path, **kwargs)
        try:
            return response.json()
        except ValueError as exc:
            raise BadGateway(
                response.status_code,
                f"the gateway answered {response.headers.get('content-type')!r}, not JSON",
                method=method,
                url=self.url + path,
            ) from exc

    # ------------------------------------------------------------ health

    def health(self) -> bool:
        """`GET /healthz`: True while the gateway's process lives."""
        return bool(self._json("GET", "/healthz").get("status") == "ok")

    def ready(self) -> Readiness:
        """`GET /readyz`; a 503 (not ready) is an answer here, not an error."""
        return Readiness.from_json(self._json("GET", "/readyz", ok=(503,)))

    def wait_ready(self, timeout: float = 60.0, interval: float = 0.25) -> Readiness:
        """Poll /readyz until the stack is ready; NotReady (with the last answer) after `timeout`."""
        deadline = time.monotonic() + timeout
        last: Readiness | None = None
        problem = "no answer"
        while True:
            try:
                last = self.ready()
                if last.ready:
                    return last
                problem = f"missing: {', '.join(last.missing)}"
            except (TransportError, ApiError) as exc:
                problem = str(exc)
            if time.monotonic() > deadline:
                raise NotReady(f"{self.url} not ready after {timeout} s ({problem})", last)
            time.sleep(interval)

    # ------------------------------------------------------------ inverse kinematics

    def infer(
        self,
        targets: np.ndarray | Any,
        *,
        robot_id: str | None = None,
        model_id: str | None = None,
        joint_positions: np.ndarray | Any | None = None,
        relative: bool = False,
        aim: bool = False,
    ) -> IKResult:
        """Joint positions reaching each target, in order.

        `targets` is (N, 2) world (x, y) for a planar arm; (N, 3) positions or (N, 7) positions
        and unit quaternions (x, y, z, w) for a spatial arm's tool poses; one row may be given
        as a 1-D array. `relative=True`: (N, 2) targets in the camera frame seen from
        `joint_positions`. `joint_positions` is otherwise the pose to stay near (elbow branch,
        or the spatial solution). `aim=True` (poses): meet each orientation's z axis only.
        `model_id`: a registry model instead of the robot's deployed one.
        """
        return ik.infer(
            self,
            targets,
            robot_id=robot_id,
            model_id=model_id,
            joint_positions=joint_positions,
            relative=relative,
            aim=aim,
        )

    # ------------------------------------------------------------ training

    def train(
        self, *, robot_id: str | None = None, deploy: bool | None = None, **config: Any
    ) -> Job:
        """`POST /train`: start a job; the Job (queued). `config` is the gateway's TrainRequest
        (`epochs`, `dataset={"kind": "line", ...}`, `physics_weight`, `learning_rate`, `seed`,
        `hidden`, `layers`, `robot={...}`, `spatial={...}`, or `locator={"kind": "cnn", ...}`).
        `deploy` unset: the gateway's default (a PINN job does not deploy, a locator job does)."""
        body: dict[str, Any] = {**config, "robot_id": robot_id or self.robot_id}
        if deploy is not None:
            body["deploy"] = deploy
        return Job.from_json(self._json("POST", "/train", json_body=body), self)

    def job(self, job_id: str) -> Job:
        """`GET /train/{job_id}`; NotFound for an unknown id."""
        return Job.from_json(self._json("GET", _path("train", job_id)), self)

    def jobs(self, status: str | None = None, limit: int | None = None) -> list[Job]:
        """`GET /train`: the jobs, newest first (only those in `status` if given)."""
        params = {k: v for k, v in (("status", status), ("limit", limit)) if v is not None}
        body = self._json("GET", "/train", params=params)
        return [Job.from_json(j, self) for j in body.get("jobs", [])]

    def cancel(self, job_id: str) -> Job:
        """`DELETE /train/{job_id}`: cancel a queued or running job (Conflict if it has ended)."""
        return Job.from_json(self._json("DELETE", _path("train", job_id)), self)

    def job_events(
        self, job_id: str, *, read_timeout: float | None = None
    ) -> Iterator[dict[str, Any]]:
        """`GET /train/{job_id}/events` (server-sent events): the job's progress records as the
        gateway logged them (`status`, `progress`, `epoch`, `loss`, `metrics`, `model_id`, ...),
        from its first, until the job has ended or the gateway stops (then read the job, or
        follow again). NotFound for an unknown id. `read_timeout` (s): how long to wait for each
        next line (the gateway sends a keep-alive every 15 s while nothing happens); default the
        client's timeout."""
        path = _path("train", job_id, "events")
        headers = {"Accept": "text/event-stream"}
        timeout = (
            self.http.timeout
            if read_timeout is None
            else httpx.Timeout(self.http.timeout.connect, read=read_timeout)
        )
        try:
            with self.http.stream("GET", path, headers=headers, timeout=timeout) as response:
                if not response.is_success:
                    response.read()
                    raise self._error(response, "GET", path)
                yield from _progress_events(response.iter_lines())
        except httpx.TimeoutException as exc:
            raise RequestTimeout(f"GET {self.url}{path}: no event in time ({exc})") from exc
        except httpx.HTTPError as exc:
            raise TransportError(f"GET {self.url}{path}: {type(exc).__name__}: {exc}") from exc

    # ------------------------------------------------------------ models

    def models(self) -> Models:
        """`GET /models`: the registry and which model serves each robot."""
        return Models.from_json(self._json("GET", "/models"))

    def deploy(self, model_id: str, robot_id: str | None = None) -> Models:
        """`POST /models/{model_id}/deploy`: serve it for the robot; Conflict naming the
        difference when it does not fit the robot's description."""
        return Models.from_json(
            self._json(
                "POST",
                _path("models", model_id, "deploy"),
                params={"robot_id": robot_id or self.robot_id},
            )
        )

    def plot(self, model_id: str, name: str) -> bytes:
        """`GET /models/{model_id}/plots/{name}`: the image (PNG or SVG, as `name` ends; a job's
        `plots` lists its model's); NotFound when the model has no such plot."""
        return self._send("GET", _path("models", model_id, "plots", name)).content

    # ------------------------------------------------------------ robots

    def robots(self) -> list[Robot]:
        """`GET /robots`: every robot served or described."""
        return [Robot.from_json(r) for r in self._json("GET", "/robots").get("robots", [])]

    def robot(self, robot_id: str | None = None) -> Robot:
        """`GET /robots/{robot_id}`; NotFound until it described itself."""
        return Robot.from_json(self._json("GET", _path("robots", robot_id or self.robot_id)))

    def robot_state(self, robot_id: str | None = None) -> dict[str, Any]:
        """`GET /robots/{robot_id}/state`: joints, end effector, objects, and the loop's view."""
        state: dict[str, Any] = self._json(
            "GET", _path("robots", robot_id or self.robot_id, "state")
        )
        return state

    def place_object(
        self,
        position: np.ndarray | Any,
        *,
        robot_id: str | None = None,
        shape: str = "sphere",
        color: tuple[float, float, float] | None = None,
        object_id: str | None = None,
    ) -> SceneObject:
        """`POST /robots/{robot_id}/objects`: an object on the simulated table at world (x, y)."""
        body: dict[str, Any] = {
            "position": np.asarray(position, dtype=np.float64).tolist(),
            "shape": shape,
        }
        if color is not None:
            body["color"] = [float(c) for c in color]
        if object_id is not None:
            body["object_id"] = object_id
        path = _path("robots", robot_id or self.robot_id, "objects")
        return SceneObject.from_json(self._json("POST", path, json_body=body))

    def remove_object(self, object_id: str, *, robot_id: str | None = None) -> SceneObject:
        """`DELETE /robots/{robot_id}/objects/{object_id}`: the removed object."""
        path = _path("robots", robot_id or self.robot_id, "objects", object_id)
        return SceneObject.from_json(self._json("DELETE", path))

    def obstacles(self, robot_id: str | None = None) -> list[Obstacle]:
        """`GET /robots/{robot_id}/obstacles`: the cell's fixed obstacles."""
        body = self._json("GET", _path("robots", robot_id or self.robot_id, "obstacles"))
        return [Obstacle.from_json(o) for o in body.get("obstacles", [])]

    def add_obstacle(
        self,
        shape: str,
        position: np.ndarray | Any,
        *,
        size: np.ndarray | Any | None = None,
        radius: float | None = None,
        height: float | None = None,
        orientation: np.ndarray | Any | None = None,
        obstacle_id: str | None = None,
        robot_id: str | None = None,
    ) -> Obstacle:
        """`POST /robots/{robot_id}/obstacles`: a `box` (full extents `size`), `sphere` (`radius`)
        or `cylinder` (`radius`, `height` along its z) centred at world `position` (x, y, z, m),
        turned by `orientation` (x, y, z, w); the obstacle with its id. IK asked to avoid
        collisions keeps the arm off it. ValidationError naming the field of a bad one, Conflict
        for an `obstacle_id` taken."""
        body: dict[str, Any] = {"shape": shape, "position": _floats(position)}
        for key, vector in (("size", size), ("orientation", orientation)):
            if vector is not None:
                body[key] = _floats(vector)
        for key, value in (("radius", radius), ("height", height)):
            if value is not None:
                body[key] = float(value)
        if obstacle_id is not None:
            body["obstacle_id"] = obstacle_id
        path = _path("robots", robot_id or self.robot_id, "obstacles")
        return Obstacle.from_json(self._json("POST", path, json_body=body))

    def remove_obstacle(self, obstacle_id: str, *, robot_id: str | None = None) -> Obstacle:
        """`DELETE /robots/{robot_id}/obstacles/{obstacle_id}`: the removed obstacle."""
        path = _path("robots", robot_id or self.robot_id, "obstacles", obstacle_id)
        return Obstacle.from_json(self._json("DELETE", path))

    def latency(self, robot_id: str | None = None, *, window_s: float | None = None) -> Latency:
        """`GET /robots/{robot_id}/latency`: the loop's latency per stage (ms), over the last
        `window_s` seconds if given."""
        params = None if window_s is None else {"window_s": window_s}
        path = _path("robots", robot_id or self.robot_id, "latency")
        return Latency.from_json(self._json("GET", path, params=params))


def _progress_events(lines: Iterator[str]) -> Iterator[dict[str, Any]]:
    """The data of each `progress` event of a job's event stream, up to its `end` (or
    `shutdown`) event."""
    event, data = "message", []
    for line in lines:
        if line.startswith(":"):  # a keep-alive comment
            continue
        if line:
            name, _, value = line.partition(":")
            value = value.removeprefix(" ")
            if name == "event":
                event = value
            elif name == "data":
                data.append(value)
            continue
        if event in ("end", "shutdown"):
            return
        if data and event == "progress":
            try:
                record = json.loads("\n".join(data))
            except ValueError:
                record = None
            if isinstance(record, dict):
                yield record
        event, data = "message", []
