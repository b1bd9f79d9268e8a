"""Binary IK batches on the bus: raw little-endian float64 arrays behind a small header.

The gateway sends a binary batch (`POST /infer` with an Arrow body) to pinn's API queryable
(`keys.PINN_IK_API`, or a replica's copy of it) as one of these instead of an `IKRequest` JSON:
the same key, told apart by the payload's first four bytes (`MAGIC`; a JSON payload starts with
`{`). pinn answers a request it solved with an `IKBatchAnswer` in the same format, and one it
refused with the usual `IKResponse` JSON (`ok: false`, the error naming the column). Nothing is
encoded per element: the arrays are the payload's bytes (`np.frombuffer`), row-major.

Request (`IKBatch`), every integer little-endian, the arrays 8-byte aligned:

    0   4s  magic b"PKW1"
    4   u8  kind: 1 targets (x, y) | 2 relative targets (x, y) | 3 positions (x, y, z)
                  | 4 poses (x, y, z, qx, qy, qz, qw)
    5   u8  flags: bit 0 aim
    6   u8  seed columns per row (0: none; else the arm's joints, one seed per row)
    7   u8  length of `current`, one joint vector for every row (0: none)
    8   u32 rows (1 .. MAX_ROWS)
    12  u8  bytes of robot, u8 of model_id (0: the deployed one), u8 of trace_id, u8 0
    16  robot, model_id, trace_id (ASCII), zero-padded to a multiple of 8
        current: f64 × current length
        targets: f64 × rows × width (2, 2, 3 or 7)
        seeds:   f64 × rows × seed columns

Answer (`IKBatchAnswer`):

    0   4s  magic b"PKW1"
    4   u8  kind 16 (answer)
    5   u8  flags: bit 0 orientation errors follow
    6   u8  dof (joints per row)
    7   u8  0
    8   u32 rows
    12  u8  bytes of model_id, u8 of replica, u16 0
    16  f64 elapsed_ms (pinn's solve)
    24  model_id, replica (ASCII), zero-padded to a multiple of 8
        joint_positions: f64 × rows × dof
        position_error_m: f64 × rows
        orientation_error_rad: f64 × rows (with flag bit 0)
        reachable: u8 × rows (0 or 1)

`decode_request` / `decode_answer` refuse anything else with a `WireError` naming what is wrong
(the payload's length must be exactly what the header announces). Pure: numpy only.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"PKW1"
MAX_ROWS = 1_048_576
"""Rows one binary batch holds at most (one bus message carries a chunk of it, see
`GatewaySettings.infer_chunk_rows`)."""
MAX_JOINTS = 16

TARGETS, RELATIVE, POSITIONS, POSES, ANSWER = 1, 2, 3, 4, 16
WIDTH = {TARGETS: 2, RELATIVE: 2, POSITIONS: 3, POSES: 7}
"""Values per row of each kind of request."""
KIND_NAMES = {
    TARGETS: "targets",
    RELATIVE: "relative_targets",
    POSITIONS: "positions",
    POSES: "poses",
}
COLUMNS = {
    TARGETS: ("x", "y"),
    RELATIVE: ("x", "y"),
    POSITIONS: ("x", "y", "z"),
    POSES: ("x", "y", "z", "qx", "qy", "qz", "qw"),
}
"""The Arrow column each value of a row comes from (`POST /infer` with an Arrow body)."""

AIM = 0x01
HAS_ORIENTATION = 0x01

_REQUEST = struct.Struct("<4sBBBBIBBBB")
_ANSWER = struct.Struct("<4sBBBBIBBHd")
_ID = re.compile(rb"^[A-Za-z0-9_.-]{1,64}$")
_TRACE = re.compile(rb"^[\x21-\x7e]{0,64}$")
_F8 = np.dtype("<f8")


class WireError(ValueError):
    """A binary batch or answer that cannot be read; `field` names the part that is wrong."""

    def __init__(self, message: str, field: str = "body") -> None:
        super().__init__(message)
        self.field = field


@dataclass
class IKBatch:
    """A batch of IK targets of one kind: `targets` (rows, WIDTH[kind]) float64; `seeds` (rows,
    dof) joints to stay near per row, or `current` (dof,) for every row (the frame of relative
    targets), not both."""

    kind: int
    targets: np.ndarray
    robot: str = "arm0"
    model_id: str | None = None
    seeds: np.ndarray | None = None
    current: np.ndarray | None = None
    aim: bool = False
    trace_id: str = ""

    @property
    def rows(self) -> int:
        return int(self.targets.shape[0])

    def rows_between(self, start: int, stop: int) -> IKBatch:
        """Rows start..stop-1 of this batch (views, no copy), the rest of it the same."""
        return IKBatch(
            kind=self.kind,
            targets=self.targets[start:stop],
            robot=self.robot,
            model_id=self.model_id,
            seeds=None if self.seeds is None else self.seeds[start:stop],
            current=self.current,
            aim=self.aim,
            trace_id=self.trace_id,
        )


@dataclass
class IKBatchAnswer:
    """pinn's answer to an `IKBatch`, in the order of its rows."""

    joint_positions: np.ndarray  # (rows, dof) float64
    reachable: np.ndarray  # (rows,) bool
    position_error_m: np.ndarray  # (rows,) float64
    orientation_error_rad: np.ndarray | None = None  # (rows,) float64, spatial arms
    model_id: str = ""
    replica: str = ""
    elapsed_ms: float = 0.0

    @property
    def rows(self) -> int:
        return int(self.joint_positions.shape[0])


def quaternion_norms(rows: np.ndarray) -> tuple[np.ndarray, int | None]:
    """The norms of the quaternions (x, y, z, w) in `rows` (N, 4), and the first row whose norm
    is no unit's (outside 0.5–2, as `messages.Pose` refuses), None when every row is one."""
    x, y, z, w = (rows[:, i] for i in range(4))
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    bad = ~((norm > 0.5) & (norm < 2.0))
    return norm, (int(np.argmax(bad)) if bad.any() else None)


def is_wire(raw: bytes) -> bool:
    """The payload is (meant as) a binary batch: it starts with `MAGIC`."""
    return raw[:4] == MAGIC


def _pad8(n: int) -> int:
    return (n + 7) & ~7


def _ascii(value: str, what: str, pattern: re.Pattern[bytes]) -> bytes:
    raw = value.encode("ascii", "replace")
    if not pattern.match(raw):
        raise WireError(f"{what}: {value[:80]!r} is not an id (letters, digits, _ . -, ≤ 64)", what)
    return raw


def _f8(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype=_F8).tobytes()


def encode_request(batch: IKBatch) -> bytes:
    """The batch as one bus payload (WireError for a batch that could not be decoded again)."""
    if batch.kind not in WIDTH:
        raise WireError(f"kind: unknown kind {batch.kind}", "kind")
    rows, width = batch.rows, WIDTH[batch.kind]
    if batch.targets.shape != (rows, width):
        raise WireError(
            f"targets: expected ({rows}, {width}), got {batch.targets.shape}", "targets"
        )
    if not 1 <= rows <= MAX_ROWS:
        raise WireError(f"rows: 1 to {MAX_ROWS}, got {rows}", "rows")
    seed_cols = 0 if batch.seeds is None else int(batch.seeds.shape[1])
    if batch.seeds is not None and (batch.seeds.shape[0] != rows or seed_cols > MAX_JOINTS):
        raise WireError(
            f"seeds: expected ({rows}, ≤ {MAX_JOINTS}), got {batch.seeds.shape}", "seeds"
        )
    current_len = 0 if batch.current is None else int(np.size(batch.current))
    if current_len > MAX_JOINTS:
        raise WireError(f"current: at most {MAX_JOINTS} joints, got {current_len}", "current")
    robot = _ascii(batch.robot, "robot", _ID)
    model = b"" if batch.model_id is None else _ascii(batch.model_id, "model_id", _ID)
    trace = _ascii(batch.trace_id, "trace_id", _TRACE)
    strings = robot + model + trace
    head = _REQUEST.pack(
        MAGIC,
        batch.kind,
        AIM if batch.aim else 0,
        seed_cols,
        current_len,
        rows,
        len(robot),
        len(model),
        len(trace),
        0,
    )
    parts = [head, strings, b"\x00" * (_pad8(len(strings)) - len(strings))]
    if batch.current is not None:
        parts.append(_f8(batch.current))
    parts.append(_f8(batch.targets))
    if batch.seeds is not None:
        parts.append(_f8(batch.seeds))
    return b"".join(parts)


def _strings(raw: bytes, at: int, lengths: tuple[int, ...]) -> tuple[list[bytes], int]:
    out = []
    for n in lengths:
        out.append(raw[at : at + n])
        at += n
    return out, at


def _floats(raw: bytes, offset: int, count: int) -> np.ndarray:
    return np.frombuffer(raw, dtype=_F8, count=count, offset=offset)


def _finite(array: np.ndarray, field: str) -> None:
    if array.size and not np.isfinite(array).all():
        bad = int(np.argmin(np.isfinite(array).reshape(array.shape[0], -1).all(axis=1)))
        raise WireError(f"{field}: row {bad} holds a value that is not a finite number", field)


def decode_request(raw: bytes) -> IKBatch:
    """The batch in `raw` (its arrays views of `raw`, read only); WireError naming what is wrong."""
    if len(raw) < _REQUEST.size:
        raise WireError(f"header: {len(raw)} bytes, a header takes {_REQUEST.size}", "header")
    magic, kind, flags, seed_cols, current_len, rows, n_robot, n_model, n_trace, zero = (
        _REQUEST.unpack_from(raw)
    )
    if magic != MAGIC:
        raise WireError(f"header: magic {magic!r}, not {MAGIC!r}", "header")
    if kind not in WIDTH:
        raise WireError(f"kind: unknown request kind {kind}", "kind")
    if flags & ~AIM or zero:
        raise WireError(f"header: unknown flags {flags:#x}", "header")
    if not 1 <= rows <= MAX_ROWS:
        raise WireError(f"rows: 1 to {MAX_ROWS}, got {rows}", "rows")
    if seed_cols > MAX_JOINTS or current_len > MAX_JOINTS:
        raise WireError(
            f"header: at most {MAX_JOINTS} joints, got {max(seed_cols, current_len)}", "header"
        )
    if seed_cols and current_len:
        raise WireError("header: give per-row seeds or one current joint vector, not both", "seeds")
    (robot, model, trace), at = _strings(raw, _REQUEST.size, (n_robot, n_model, n_trace))
    at = _pad8(at)
    width = WIDTH[kind]
    expected = at + 8 * (current_len + rows * width + rows * seed_cols)
    if len(raw) != expected:
        raise WireError(
            f"body: {len(raw)} bytes, the header announces {expected} "
            f"({rows} rows of {width} values, {seed_cols} seeds, {current_len} current joints)",
            "body",
        )
    if not _ID.match(robot):
        raise WireError(f"robot: {robot[:80]!r} is not an id", "robot")
    if n_model and not _ID.match(model):
        raise WireError(f"model_id: {model[:80]!r} is not an id", "model_id")
    if not _TRACE.match(trace):
        raise WireError("trace_id: not printable ASCII", "trace_id")
    current = None
    if current_len:
        current = _floats(raw, at, current_len)
        _finite(current.reshape(1, -1), "current")
        at += 8 * current_len
    targets = _floats(raw, at, rows * width).reshape(rows, width)
    _finite(targets, "targets")
    at += 8 * rows * width
    seeds = None
    if seed_cols:
        seeds = _floats(raw, at, rows * seed_cols).reshape(rows, seed_cols)
        _finite(seeds, "seeds")
    return IKBatch(
        kind=kind,
        targets=targets,
        robot=robot.decode(),
        model_id=model.decode() or None,
        seeds=seeds,
        current=current,
        aim=bool(flags & AIM),
        trace_id=trace.decode(),
    )


def encode_answer(answer: IKBatchAnswer) -> bytes:
    q = np.asarray(answer.joint_positions, dtype=_F8)
    rows = q.shape[0] if q.ndim == 2 else -1
    if q.ndim != 2 or not 1 <= q.shape[1] <= MAX_JOINTS or not 0 <= rows <= MAX_ROWS:
        raise WireError(f"joint_positions: expected (rows, 1..{MAX_JOINTS}), got {q.shape}")
    for name, column in (
        ("reachable", answer.reachable),
        ("position_error_m", answer.position_error_m),
        ("orientation_error_rad", answer.orientation_error_rad),
    ):
        if column is not None and np.shape(column) != (rows,):
            raise WireError(f"{name}: expected ({rows},), got {np.shape(column)}", name)
    model = _ascii(answer.model_id, "model_id", _ID) if answer.model_id else b""
    replica = _ascii(answer.replica, "replica", _TRACE)
    strings = model + replica
    has_orientation = answer.orientation_error_rad is not None
    head = _ANSWER.pack(
        MAGIC,
        ANSWER,
        HAS_ORIENTATION if has_orientation else 0,
        q.shape[1],
        0,
        rows,
        len(model),
        len(replica),
        0,
        float(answer.elapsed_ms),
    )
    parts = [head, strings, b"\x00" * (_pad8(len(strings)) - len(strings)), _f8(q)]
    parts.append(_f8(answer.position_error_m))
    if has_orientation:
        parts.append(_f8(answer.orientation_error_rad))  # type: ignore[arg-type]
    parts.append(np.ascontiguousarray(answer.reachable, dtype=np.uint8).tobytes())
    return b"".join(parts)


def decode_answer(raw: bytes) -> IKBatchAnswer:
    """The answer in `raw` (arrays are views of it, read only); WireError naming what is wrong."""
    if len(raw) < _ANSWER.size:
        raise WireError(
            f"header: {len(raw)} bytes, an answer's header takes {_ANSWER.size}", "header"
        )
    magic, kind, flags, dof, zero, rows, n_model, n_replica, zero2, elapsed = _ANSWER.unpack_from(
        raw
    )
    if magic != MAGIC or kind != ANSWER:
        raise WireError(f"header: not an answer (magic {magic!r}, kind {kind})", "header")
    if flags & ~HAS_ORIENTATION or zero or zero2:
        raise WireError(f"header: unknown flags {flags:#x}", "header")
    if not 1 <= dof <= MAX_JOINTS or rows > MAX_ROWS:
        raise WireError(f"header: {rows} rows of {dof} joints", "header")
    (model, replica), at = _strings(raw, _ANSWER.size, (n_model, n_replica))
    at = _pad8(at)
    columns = dof + 1 + (1 if flags & HAS_ORIENTATION else 0)
    expected = at + 8 * rows * columns + rows
    if len(raw) != expected:
        raise WireError(f"body: {len(raw)} bytes, the header announces {expected}", "body")
    if (n_model and not _ID.match(model)) or not _TRACE.match(replica):
        raise WireError("header: model_id or replica is not an id", "header")
    q = _floats(raw, at, rows * dof).reshape(rows, dof)
    at += 8 * rows * dof
    error = _floats(raw, at, rows)
    at += 8 * rows
    orientation = None
    if flags & HAS_ORIENTATION:
        orientation = _floats(raw, at, rows)
        at += 8 * rows
    reachable_bytes = np.frombuffer(raw, dtype=np.uint8, count=rows, offset=at)
    if rows and reachable_bytes.max() > 1:
        raise WireError("reachable: a value other than 0 or 1", "reachable")
    return IKBatchAnswer(
        joint_positions=q,
        reachable=reachable_bytes.view(np.bool_),
        position_error_m=error,
        orientation_error_rad=orientation,
        model_id=model.decode(),
        replica=replica.decode(),
        elapsed_ms=float(elapsed),
    )
