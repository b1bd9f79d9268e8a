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
import re
import time
from collections.abc import Iterator, Mapping
from types import TracebackType
from typing import Any, Self
from urllib.parse import quote

import httpx
import numpy as np

from pinnbot_client.errors import (
    ApiError,
    BadGateway,
    NotReady,
    PinnbotError,
    RequestTimeout,
    TransportError,
    error_for,
)
from pinnbot_client.results import IKResult, Job, Models, Readiness, Robot, SceneObject

__version__ = "0.1.0"

MAX_BATCH = 65_536
"""Targets the gateway takes in one JSON request (services/common/messages.py MAX_BATCH)."""
MAX_BODY_BYTES = 4 * 1024 * 1024
"""The gateway's default request body limit (PINNBOT_GATEWAY_MAX_BODY_BYTES)."""
MAX_ARROW_ROWS = 1_048_576
"""Rows the gateway takes in one Arrow request."""
ARROW_MIN_ROWS = 4096
"""Batches from this many rows go as Arrow (when pyarrow is importable)."""
ARROW_STREAM = "application/vnd.apache.arrow.stream"
_ARROW_COLUMNS = {2: ("x", "y"), 3: ("x", "y", "z"), 7: ("x", "y", "z", "qx", "qy", "qz", "qw")}


def _pyarrow() -> Any:
    """The pyarrow module, or None when it is not installed."""
    try:
        import pyarrow
        import pyarrow.ipc
    except ImportError:
        return None
    return pyarrow


DEFAULT_TIMEOUT_S = 30.0

_BATCH_INDEX = re.compile(r"^(targets|relative_targets|poses)([.\[])(\d+)")


def _path(*parts: str) -> str:
    return "/" + "/".join(quote(p, safe="") for p in parts)


def _encode(body: Mapping[str, Any]) -> bytes:
    # NaN and Infinity go out as such: the gateway reads them and answers a 422 naming the field.
    return json.dumps(body, separators=(",", ":")).encode()


def _shift_field(error: ApiError, offset: int) -> ApiError:
    """A 422 about element i of a later request of a split batch names element offset + i."""
    match = _BATCH_INDEX.match(error.field or "") if offset else None
    if match is None or error.field is None:
        return error
    index = int(match.group(3)) + offset
    field = f"{match.group(1)}{match.group(2)}{index}{error.field[match.end() :]}"
    return type(error)(
        error.status,
        error.message.replace(f"{error.field}:", f"{field}:"),
        field=field,
        detail=error.detail,
        body=error.body,
        method=error.method,
        url=error.url,
    )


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
        if arrow and _pyarrow() is None:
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
            content = _encode(json_body)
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
        try:
            body: Any = response.json()
        except ValueError:
            body = None
        raise error_for(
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
        rows = np.asarray(targets, dtype=np.float64)
        if rows.ndim == 1:
            rows = rows.reshape(1, -1)
        if rows.ndim != 2 or rows.shape[1] not in (2, 3, 7):
            raise ValueError(
                f"targets: expected shape (N, 2), (N, 3) or (N, 7), got {np.shape(targets)}"
            )
        if rows.shape[0] == 0:
            raise ValueError("targets: no rows")
        width = rows.shape[1]
        if relative and width != 2:
            raise ValueError(f"relative targets are (N, 2) in the camera frame, got (N, {width})")
        if relative and joint_positions is None:
            raise ValueError("relative targets need joint_positions (the pose they are seen from)")
        if aim and width == 2:
            raise ValueError("aim is for spatial poses: give (N, 3) or (N, 7) targets")
        form = "relative_targets" if relative else ("targets" if width == 2 else "poses")
        base: dict[str, Any] = {"robot_id": robot_id or self.robot_id}
        if joint_positions is not None:
            base["joint_positions"] = np.asarray(joint_positions, dtype=np.float64).tolist()
        if aim:
            base["aim"] = True

        started = time.perf_counter()
        if model_id is not None:
            base["model_id"] = model_id
        if self._uses_arrow(rows.shape[0]):
            return self._infer_arrow(rows, relative, base, started)
        answers: list[dict[str, Any]] = []
        # `_chunks` encodes each request when it is asked for the next: the model of the first
        # answer, put in `base`, goes into every request after it.
        for offset, n, body in self._chunks(rows, form, base):
            try:
                answer = self._json("POST", "/infer", content=body)
            except ApiError as exc:
                raise _shift_field(exc, offset) from None
            if answer.get("count", n) != n or len(answer.get("joint_positions", ())) != n:
                raise BadGateway(
                    200,
                    f"the gateway answered {len(answer.get('joint_positions', ()))} solutions "
                    f"for {n} targets (rows {offset}..{offset + n - 1})",
                    body=answer,
                    method="POST",
                    url=self.url + "/infer",
                )
            if "model_id" not in base and answer.get("model_id"):
                base["model_id"] = answer["model_id"]
            answers.append(answer)
        return _join(answers, (time.perf_counter() - started) * 1e3)

    def _uses_arrow(self, n: int) -> bool:
        if self.arrow is False:
            return False
        return not (self.arrow is None and (n < self.arrow_min_rows or _pyarrow() is None))

    def _infer_arrow(
        self, rows: np.ndarray, relative: bool, base: dict[str, Any], started: float
    ) -> IKResult:
        """`infer` as Arrow requests of at most `max_arrow_rows` rows each."""
        pa = _pyarrow()
        params: dict[str, str] = {"robot_id": base["robot_id"]}
        if "joint_positions" in base:
            params["joint_positions"] = ",".join(repr(float(v)) for v in base["joint_positions"])
        if base.get("aim"):
            params["aim"] = "true"
        if relative:
            params["relative"] = "true"
        if "model_id" in base:
            params["model_id"] = base["model_id"]
        names = _ARROW_COLUMNS[rows.shape[1]]
        parts: list[dict[str, Any]] = []
        for offset in range(0, rows.shape[0], self.max_arrow_rows):
            chunk = rows[offset : offset + self.max_arrow_rows]
            columns = np.ascontiguousarray(chunk.T)
            table = pa.Table.from_arrays([pa.array(c) for c in columns], names=list(names))
            sink = pa.BufferOutputStream()
            with pa.ipc.new_stream(sink, table.schema) as writer:
                writer.write_table(table)
            try:
                response = self._send(
                    "POST",
                    "/infer",
                    content=sink.getvalue().to_pybytes(),
                    params=params,
                    content_type=ARROW_STREAM,
                )
            except ApiError as exc:
                raise _shift_row(exc, offset) from None
            part = _arrow_answer(pa, response, chunk.shape[0], self.url)
            if "model_id" not in params and part["model_id"]:
                params["model_id"] = part["model_id"]
            parts.append(part)
        world = rows.copy() if rows.shape[1] == 2 and not relative else None
        solve = [p["solve_ms"] for p in parts if p["solve_ms"] is not None]
        return IKResult(
            joint_positions=_cat([p["q"] for p in parts]),
            reachable=_cat([p["reachable"] for p in parts]),
            position_error_m=_cat([p["position_error_m"] for p in parts]),
            orientation_error_rad=None
            if any(p["orientation_error_rad"] is None for p in parts)
            else _cat([p["orientation_error_rad"] for p in parts]),
            raw_position_error_m=None,
            world_targets=world,
            model_id=parts[0]["model_id"],
            elapsed_ms=(time.perf_counter() - started) * 1e3,
            solve_ms=float(sum(solve)) if solve else None,
            requests=len(parts),
        )

    def _chunks(
        self, rows: np.ndarray, form: str, base: Mapping[str, Any]
    ) -> Iterator[tuple[int, int, bytes]]:
        """(offset, rows, encoded body) of each request: at most `max_batch` rows and
        `max_body_bytes` bytes (the rows per request shrunk to fit when a body is over)."""
        per_request = self.max_batch
        offset = 0
        total = rows.shape[0]
        while offset < total:
            n = min(per_request, total - offset)
            body = _encode({**base, form: _rows_json(rows[offset : offset + n], form)})
            while len(body) > self.max_body_bytes and n > 1:
                n = max(1, min(n - 1, int(n * self.max_body_bytes / len(body) * 0.95)))
                body = _encode({**base, form: _rows_json(rows[offset : offset + n], form)})
            per_request = n
            yield offset, n, body
            offset += n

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


def _rows_json(rows: np.ndarray, form: str) -> list[Any]:
    if form != "poses":
        listed: list[Any] = rows.tolist()
        return listed
    if rows.shape[1] == 3:
        return [{"position": r} for r in rows.tolist()]
    return [{"position": r[:3], "orientation": r[3:]} for r in rows.tolist()]


def _optional(answers: list[dict[str, Any]], key: str, n: int) -> np.ndarray | None:
    parts = [a.get(key) or [] for a in answers]
    if not any(parts):
        return None
    if sum(len(p) for p in parts) != n:
        raise PinnbotError(f"the gateway gave {key} for some requests of the batch only")
    return np.asarray([x for p in parts for x in p], dtype=np.float64)


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


_ROW = re.compile(r"\brow (\d+)")


def _shift_row(error: ApiError, offset: int) -> ApiError:
    """A 422 about row i of a later Arrow request of a split batch names row offset + i."""
    if not offset or not _ROW.search(error.message):
        return error
    message = _ROW.sub(lambda m: f"row {int(m.group(1)) + offset}", error.message, count=1)
    return type(error)(
        error.status,
        message,
        field=error.field,
        detail=error.detail,
        body=error.body,
        method=error.method,
        url=error.url,
    )


def _arrow_answer(pa: Any, response: httpx.Response, n: int, url: str) -> dict[str, Any]:
    """The columns of one Arrow answer as numpy arrays, with its metadata."""
    kind = response.headers.get("content-type", "")
    try:
        if not kind.startswith(ARROW_STREAM):
            raise ValueError(f"the gateway answered {kind!r}, not Arrow")
        table = pa.ipc.open_stream(response.content).read_all()
        meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
        names = table.column_names
        dof = sum(1 for c in names if c.startswith("q") and c[1:].isdigit())
        if table.num_rows != n or dof == 0:
            raise ValueError(f"{table.num_rows} rows of {dof} joints for {n} targets")

        def column(name: str, dtype: Any) -> np.ndarray:
            return np.asarray(table.column(name).to_numpy(), dtype=dtype)

        q = np.empty((n, dof))
        for i in range(dof):
            q[:, i] = column(f"q{i}", np.float64)
        return {
            "q": q,
            "reachable": column("reachable", bool),
            "position_error_m": column("position_error_m", np.float64),
            "orientation_error_rad": column("orientation_error_rad", np.float64)
            if "orientation_error_rad" in names
            else None,
            "model_id": meta.get("model_id", ""),
            "solve_ms": float(meta["solve_ms"]) if "solve_ms" in meta else None,
        }
    except (ValueError, KeyError, pa.ArrowException) as exc:
        raise BadGateway(
            response.status_code,
            f"unusable Arrow answer: {exc}",
            method="POST",
            url=url + "/infer",
        ) from exc


def _join(answers: list[dict[str, Any]], elapsed_ms: float) -> IKResult:
    q = [np.asarray(a["joint_positions"], dtype=np.float64) for a in answers]
    joints = q[0] if len(q) == 1 else np.concatenate(q, axis=0)
    n = joints.shape[0]
    reachable = np.concatenate([np.asarray(a["reachable"], dtype=bool) for a in answers])
    error = np.concatenate([np.asarray(a["position_error_m"], dtype=np.float64) for a in answers])
    solve = [a["solve_ms"] for a in answers if a.get("solve_ms") is not None]
    return IKResult(
        joint_positions=joints,
        reachable=reachable,
        position_error_m=error,
        orientation_error_rad=_optional(answers, "orientation_error_rad", n),
        raw_position_error_m=_optional(answers, "raw_position_error_m", n),
        world_targets=_optional(answers, "world_targets", n),
        model_id=answers[0]["model_id"],
        elapsed_ms=elapsed_ms,
        solve_ms=float(sum(solve)) if solve else None,
        requests=len(answers),
    )
