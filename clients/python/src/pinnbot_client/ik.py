"""How `Client.infer` sends a batch of IK targets and reads the answers: JSON requests of at most
the gateway's batch and body limits, or Arrow IPC streams of raw float64 columns (pyarrow), and
the answers of a split batch joined back in order into one `IKResult`.

A module of its own beside `client.py`: the batch encoding is most of the client's code and none
of its other calls need it.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator, Mapping
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np

from pinnbot_client.errors import ApiError, BadGateway, PinnbotError
from pinnbot_client.results import IKResult

if TYPE_CHECKING:
    from pinnbot_client.client import Client

ARROW_STREAM = "application/vnd.apache.arrow.stream"
_ARROW_COLUMNS = {2: ("x", "y"), 3: ("x", "y", "z"), 7: ("x", "y", "z", "qx", "qy", "qz", "qw")}
_BATCH_INDEX = re.compile(r"^(targets|relative_targets|poses)([.\[])(\d+)")
_ROW = re.compile(r"\brow (\d+)")


def pyarrow_module() -> Any:
    """The pyarrow module, or None when it is not installed."""
    try:
        import pyarrow
        import pyarrow.ipc
    except ImportError:
        return None
    return pyarrow


def encode_json(body: Mapping[str, Any]) -> bytes:
    # NaN and Infinity go out as such: the gateway reads them and answers a 422 naming the field.
    return json.dumps(body, separators=(",", ":")).encode()


def infer(
    client: Client,
    targets: np.ndarray | Any,
    *,
    robot_id: str | None,
    model_id: str | None,
    joint_positions: np.ndarray | Any | None,
    relative: bool,
    aim: bool,
) -> IKResult:
    """`Client.infer` (see there)."""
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
    base: dict[str, Any] = {"robot_id": robot_id or client.robot_id}
    if joint_positions is not None:
        base["joint_positions"] = np.asarray(joint_positions, dtype=np.float64).tolist()
    if aim:
        base["aim"] = True

    started = time.perf_counter()
    if model_id is not None:
        base["model_id"] = model_id
    if _uses_arrow(client, rows.shape[0]):
        return _infer_arrow(client, rows, relative, base, started)
    answers: list[dict[str, Any]] = []
    # `_chunks` encodes each request when it is asked for the next: the model of the first
    # answer, put in `base`, goes into every request after it.
    for offset, n, body in _chunks(client, rows, form, base):
        try:
            answer = client._json("POST", "/infer", content=body)
        except ApiError as exc:
            raise _shift_field(exc, offset) from None
        if answer.get("count", n) != n or len(answer.get("joint_positions", ())) != n:
            raise BadGateway(
                200,
                f"the gateway answered {len(answer.get('joint_positions', ()))} solutions "
                f"for {n} targets (rows {offset}..{offset + n - 1})",
                body=answer,
                method="POST",
                url=client.url + "/infer",
            )
        if "model_id" not in base and answer.get("model_id"):
            base["model_id"] = answer["model_id"]
        answers.append(answer)
    return _join(answers, (time.perf_counter() - started) * 1e3)


def _uses_arrow(client: Client, n: int) -> bool:
    if client.arrow is False:
        return False
    return not (client.arrow is None and (n < client.arrow_min_rows or pyarrow_module() is None))


def _infer_arrow(
    client: Client, rows: np.ndarray, relative: bool, base: dict[str, Any], started: float
) -> IKResult:
    """`infer` as Arrow requests of at most `max_arrow_rows` rows each."""
    pa = pyarrow_module()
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
    for offset in range(0, rows.shape[0], client.max_arrow_rows):
        chunk = rows[offset : offset + client.max_arrow_rows]
        columns = np.ascontiguousarray(chunk.T)
        table = pa.Table.from_arrays([pa.array(c) for c in columns], names=list(names))
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, table.schema) as writer:
            writer.write_table(table)
        try:
            response = client._send(
                "POST",
                "/infer",
                content=sink.getvalue().to_pybytes(),
                params=params,
                content_type=ARROW_STREAM,
            )
        except ApiError as exc:
            raise _shift_row(exc, offset) from None
        part = _arrow_answer(pa, response, chunk.shape[0], client.url)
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
    client: Client, rows: np.ndarray, form: str, base: Mapping[str, Any]
) -> Iterator[tuple[int, int, bytes]]:
    """(offset, rows, encoded body) of each request: at most `max_batch` rows and
    `max_body_bytes` bytes (the rows per request shrunk to fit when a body is over)."""
    per_request = client.max_batch
    offset = 0
    total = rows.shape[0]
    while offset < total:
        n = min(per_request, total - offset)
        body = encode_json({**base, form: _rows_json(rows[offset : offset + n], form)})
        while len(body) > client.max_body_bytes and n > 1:
            n = max(1, min(n - 1, int(n * client.max_body_bytes / len(body) * 0.95)))
            body = encode_json({**base, form: _rows_json(rows[offset : offset + n], form)})
        per_request = n
        yield offset, n, body
        offset += n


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
