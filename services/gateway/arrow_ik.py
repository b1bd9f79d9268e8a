"""`POST /infer` in Apache Arrow IPC (`application/vnd.apache.arrow.stream`): the body's columns
to an `ik_wire.IKBatch`, an answer to Arrow columns. pyarrow; no Zenoh, no FastAPI.

Request columns (float64, or float32: widened exactly): `x`, `y` (planar world targets, or
camera-frame ones with `relative=true`), `x`, `y`, `z` (a spatial arm's tool positions), with
`qx`, `qy`, `qz`, `qw` (the orientation, a unit quaternion) for full poses; optional `seed0` ..
`seed<dof-1>`: per row, the joints to stay near (and the frame of a relative target). Query
parameters: `robot_id`, `model_id`, `aim`, `relative`, `joint_positions` (comma-separated: one
pose for every row, instead of seed columns). Every malformed column is an `ArrowRefusal` naming
it (422; 413 for more rows than `ik_wire.MAX_ROWS`) before anything reaches pinn: an unknown,
missing, mistyped (not a float), null, ragged (a column of another length than its record batch)
or non-finite column, a quaternion far from unit norm, a compressed or unreadable stream.

Answer columns: `q0` .. `q<dof-1>` (rad), `reachable` (bool), `position_error_m`, and
`orientation_error_rad` for spatial arms; the schema's metadata carries `model_id`, `count`,
`elapsed_ms`, `solve_ms`, `replica` (comma-separated when several answered) and `chunks`.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Mapping

import numpy as np
import pyarrow as pa
from pyarrow import ipc

from services.common import ik_wire
from services.common.ik_wire import IKBatch, IKBatchAnswer

ARROW_STREAM = "application/vnd.apache.arrow.stream"
QUERY_PARAMETERS = ("robot_id", "model_id", "aim", "relative", "joint_positions")
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_SEED = re.compile(r"^seed(0|[1-9][0-9]?)$")
_POSITION = ("x", "y", "z")
_ORIENTATION = ("qx", "qy", "qz", "qw")
_FLOATS = (pa.float64(), pa.float32())
_BATCH_HEADER = 3  # flatbuffers Message.header_type of a RecordBatch


class ArrowRefusal(Exception):
    """A request the gateway refuses: HTTP `status`, `field` (a column or query parameter)."""

    def __init__(
        self, message: str, field: str = "body", status: int = 422, where: str = "body"
    ) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.status = status
        self.where = where
        """`body` (a column) or `query` (a query parameter)."""


def is_arrow(content_type: str | None) -> bool:
    return bool(content_type) and content_type.split(";", 1)[0].strip().lower() == ARROW_STREAM  # type: ignore[union-attr]


def wants_arrow(accept: str | None, default: bool) -> bool:
    """The answer's format from `Accept`: Arrow when it names the Arrow stream, JSON when it
    names JSON only, else `default`."""
    accept = (accept or "").lower()
    if ARROW_STREAM in accept:
        return True
    if "application/json" in accept:
        return False
    return default


# ---------------------------------------------------------------- query string


def _flag(params: Mapping[str, str], name: str) -> bool:
    value = params.get(name)
    if value is None:
        return False
    lowered = value.strip().lower()
    if lowered in ("true", "1", "yes", "on"):
        return True
    if lowered in ("false", "0", "no", "off", ""):
        return False
    raise ArrowRefusal(f"{name}: {value[:40]!r} is not a boolean (true or false)", name)


def _joints(value: str) -> np.ndarray:
    try:
        joints = [float(v) for v in value.split(",")]
    except ValueError:
        raise ArrowRefusal(
            "joint_positions: comma-separated numbers (rad), e.g. 0.1,-0.4", "joint_positions"
        ) from None
    if not 1 <= len(joints) <= ik_wire.MAX_JOINTS:
        raise ArrowRefusal(
            f"joint_positions: 1 to {ik_wire.MAX_JOINTS} joints, got {len(joints)}",
            "joint_positions",
        )
    if not all(math.isfinite(v) for v in joints):
        raise ArrowRefusal("joint_positions: must be finite numbers", "joint_positions")
    return np.asarray(joints)


def query_options(params: Mapping[str, str]) -> dict:
    """robot_id, model_id, aim, relative and joint_positions from the query string."""
    try:
        return _query_options(params)
    except ArrowRefusal as exc:
        exc.where = "query"
        raise


def _query_options(params: Mapping[str, str]) -> dict:
    for name in params:
        if name not in QUERY_PARAMETERS:
            raise ArrowRefusal(
                f"{name}: not a parameter of a binary batch (it takes "
                f"{', '.join(QUERY_PARAMETERS)}; several solutions, costs and collision "
                "avoidance are asked in JSON)",
                name,
            )
    robot = params.get("robot_id", "arm0")
    model = params.get("model_id")
    for name, value in (("robot_id", robot), ("model_id", model)):
        if value is not None and not _ID.match(value):
            raise ArrowRefusal(f"{name}: {value[:80]!r} is not an id", name)
    current = params.get("joint_positions")
    return {
        "robot": robot,
        "model_id": model,
        "aim": _flag(params, "aim"),
        "relative": _flag(params, "relative"),
        "current": None if current is None else _joints(current),
    }


# ---------------------------------------------------------------- the body


def _fb_table(buf: bytes, pos: int):
    """Field i's position in the flatbuffers table at `pos`, None where absent."""
    vtable = pos - struct.unpack_from("<i", buf, pos)[0]
    size = struct.unpack_from("<H", buf, vtable)[0]

    def field(i: int) -> int | None:
        at = 4 + 2 * i
        if at + 2 > size:
            return None
        offset = struct.unpack_from("<H", buf, vtable + at)[0]
        return pos + offset if offset else None

    return field


def batch_header(metadata: bytes) -> tuple[int, list[int], bool]:
    """(rows, each column's length, compressed) of a record batch message's flatbuffers metadata,
    read before pyarrow decodes (and would allocate) anything; ValueError if it is none."""
    message = _fb_table(metadata, struct.unpack_from("<I", metadata, 0)[0])
    kind_at, header_at = message(1), message(2)
    if kind_at is None or header_at is None or metadata[kind_at] != _BATCH_HEADER:
        raise ValueError("not a record batch")
    batch = _fb_table(metadata, header_at + struct.unpack_from("<I", metadata, header_at)[0])
    length_at, nodes_at = batch(0), batch(1)
    rows = struct.unpack_from("<q", metadata, length_at)[0] if length_at is not None else 0
    lengths = []
    if nodes_at is not None:
        vector = nodes_at + struct.unpack_from("<I", metadata, nodes_at)[0]
        count = struct.unpack_from("<I", metadata, vector)[0]
        if count > 256:
            raise ValueError(f"{count} columns")
        lengths = [struct.unpack_from("<q", metadata, vector + 4 + 16 * i)[0] for i in range(count)]
    return rows, lengths, batch(3) is not None


def _check_schema(schema: pa.Schema, relative: bool) -> tuple[int, list[str], int]:
    """(ik_wire kind, the value columns in wire order, seed columns) of the body's schema."""
    names = schema.names
    seen: set[str] = set()
    seeds = []
    for field in schema:
        name = field.name
        if name in seen:
            raise ArrowRefusal(f"{name}: the column is given twice", name)
        seen.add(name)
        if name not in _POSITION and name not in _ORIENTATION and not _SEED.match(name):
            raise ArrowRefusal(
                f"{name}: unknown column (x, y for planar targets; x, y, z and qx, qy, qz, qw "
                "for poses; seed0, seed1, ... for the joints to stay near)",
                name,
            )
        if not any(field.type.equals(t) for t in _FLOATS):
            raise ArrowRefusal(f"{name}: expected float64 (or float32), got {field.type}", name)
        if _SEED.match(name):
            seeds.append(int(name[4:]))
    for name in ("x", "y"):
        if name not in seen:
            raise ArrowRefusal(f"{name}: missing column (every target has x and y)", name)
    if sorted(seeds) != list(range(len(seeds))):
        missing = next(i for i in range(len(seeds) + 1) if i not in seeds)
        raise ArrowRefusal(
            f"seed{missing}: missing column (seed columns are seed0 .. seed<n-1>)", f"seed{missing}"
        )
    if len(seeds) > ik_wire.MAX_JOINTS:
        raise ArrowRefusal(
            f"seed{ik_wire.MAX_JOINTS}: at most {ik_wire.MAX_JOINTS} joints", "seed16"
        )
    orientation = [n for n in _ORIENTATION if n in seen]
    if orientation and len(orientation) < 4:
        missing_q = next(n for n in _ORIENTATION if n not in seen)
        raise ArrowRefusal(
            f"{missing_q}: missing column (an orientation is qx, qy, qz, qw)", missing_q
        )
    if orientation and "z" not in seen:
        raise ArrowRefusal("z: missing column (a pose is x, y, z and qx, qy, qz, qw)", "z")
    if "z" in seen:
        if relative:
            raise ArrowRefusal("z: relative targets are (x, y) in the camera frame", "z")
        kind = ik_wire.POSES if orientation else ik_wire.POSITIONS
    else:
        kind = ik_wire.RELATIVE if relative else ik_wire.TARGETS
    del names
    return kind, list(ik_wire.COLUMNS[kind]), len(seeds)


def _column_values(array: pa.Array, name: str, offset: int) -> np.ndarray:
    if array.null_count:
        valid = array.is_valid().to_numpy(zero_copy_only=False)
        row = offset + int(np.flatnonzero(~valid)[0])
        raise ArrowRefusal(f"{name}: row {row} is null", name)
    return array.to_numpy(zero_copy_only=False)


def decode_body(
    body: bytes, params: Mapping[str, str], max_rows: int = ik_wire.MAX_ROWS
) -> IKBatch:
    """The batch in an Arrow IPC stream body; ArrowRefusal naming the column or parameter."""
    options = query_options(params)
    if not body:
        raise ArrowRefusal("body: empty (an Arrow IPC stream of x, y ... columns)")
    try:
        reader = ipc.MessageReader.open_stream(pa.py_buffer(body))
        first = reader.read_next_message()
        schema = ipc.read_schema(first)
    except (pa.ArrowException, OSError, ValueError, StopIteration) as exc:
        raise ArrowRefusal(f"body: not an Arrow IPC stream ({str(exc)[:200]})") from None
    kind, columns, n_seeds = _check_schema(schema, options["relative"])
    if n_seeds and options["current"] is not None:
        raise ArrowRefusal(
            "joint_positions: give seed columns or joint_positions, not both",
            "joint_positions",
            where="query",
        )
    names = schema.names
    batches: list[pa.RecordBatch] = []
    rows = 0
    while True:
        try:
            message = reader.read_next_message()
        except StopIteration:
            break
        except (pa.ArrowException, OSError) as exc:
            raise ArrowRefusal(f"body: unreadable Arrow message ({str(exc)[:200]})") from None
        try:
            n, lengths, compressed = batch_header(message.metadata.to_pybytes())
        except (ValueError, struct.error, IndexError):
            raise ArrowRefusal(
                f"body: a {message.type} message (only record batches of float columns)"
            ) from None
        if compressed:
            raise ArrowRefusal("body: compressed record batches are not taken (send uncompressed)")
        for name, length in zip(names, lengths, strict=False):
            if length != n:
                raise ArrowRefusal(
                    f"{name}: {length} values in a record batch of {n} rows (ragged columns)", name
                )
        if len(lengths) != len(names):
            raise ArrowRefusal(
                f"body: a record batch of {len(lengths)} columns, the schema has {len(names)}"
            )
        rows += n
        if rows > max_rows:
            raise ArrowRefusal(
                f"body: more than {max_rows} rows (got {rows}+): send it as several requests",
                "body",
                413,
            )
        try:
            batch = ipc.read_record_batch(message, schema)
            batch.validate(full=True)
        except (pa.ArrowException, OSError) as exc:
            raise ArrowRefusal(f"body: an unreadable record batch ({str(exc)[:200]})") from None
        batches.append(batch)
    if rows == 0:
        raise ArrowRefusal("body: no rows")
    targets = np.empty((rows, len(columns)))
    seeds = np.empty((rows, n_seeds)) if n_seeds else None
    offset = 0
    for batch in batches:
        n = batch.num_rows
        for j, name in enumerate(columns):
            targets[offset : offset + n, j] = _column_values(batch.column(name), name, offset)
        for j in range(n_seeds):
            name = f"seed{j}"
            seeds[offset : offset + n, j] = _column_values(batch.column(name), name, offset)  # type: ignore[index]
        offset += n
    for values, names_of in ((targets, columns), (seeds, [f"seed{j}" for j in range(n_seeds)])):
        if values is None:
            continue
        finite = np.isfinite(values)
        if not finite.all():
            row, col = (int(v[0]) for v in np.nonzero(~finite))
            name = names_of[col]
            raise ArrowRefusal(f"{name}: row {row} is not a finite number", name)
    if kind == ik_wire.POSES:
        # Normalised here as the JSON body's `Pose` is (and again by pinn, as a JSON request's
        # poses are once more when pinn validates them): a pose solves alike in both forms.
        norm, row = ik_wire.quaternion_norms(targets[:, 3:7])
        if row is not None:
            raise ArrowRefusal(
                f"qx: row {row}: qx, qy, qz, qw must be a unit quaternion (x, y, z, w), its norm "
                f"is {norm[row]:.3g}",
                "qx",
            )
        targets[:, 3:7] /= norm[:, None]
    if options["aim"] and kind != ik_wire.POSES:
        raise ArrowRefusal(
            "aim: an aim is a pose's tool axis: give the qx, qy, qz, qw columns",
            "aim",
            where="query",
        )
    return IKBatch(
        kind=kind,
        targets=targets,
        robot=options["robot"],
        model_id=options["model_id"],
        seeds=seeds,
        current=options["current"],
        aim=options["aim"],
    )


# ---------------------------------------------------------------- the answer


def _metadata(values: Mapping[str, object]) -> dict[bytes, bytes]:
    return {k.encode(): str(v).encode() for k, v in values.items() if v is not None}


def answer_table(answer: IKBatchAnswer, metadata: Mapping[str, object]) -> pa.Table:
    q = np.ascontiguousarray(np.asarray(answer.joint_positions, dtype=np.float64).T)
    arrays = [pa.array(q[i]) for i in range(q.shape[0])]
    names = [f"q{i}" for i in range(q.shape[0])]
    arrays += [
        pa.array(np.asarray(answer.reachable, dtype=bool)),
        pa.array(np.asarray(answer.position_error_m, dtype=np.float64)),
    ]
    names += ["reachable", "position_error_m"]
    if answer.orientation_error_rad is not None:
        arrays.append(pa.array(np.asarray(answer.orientation_error_rad, dtype=np.float64)))
        names.append("orientation_error_rad")
    table = pa.Table.from_arrays(arrays, names=names)
    return table.replace_schema_metadata(_metadata(metadata))


def encode_answer(answer: IKBatchAnswer, metadata: Mapping[str, object]) -> bytes:
    """The answer as an Arrow IPC stream (one record batch)."""
    table = answer_table(answer, metadata)
    sink = pa.BufferOutputStream()
    with ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()
