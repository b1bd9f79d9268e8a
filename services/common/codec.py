"""JSON encoding of bus messages, and decoding that never raises out of a Zenoh callback.

A malformed message (bad JSON, a missing or non-finite field, an oversized payload) is dropped,
counted by kind, and logged once per kind, so that a hostile publisher cannot flood the log.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from typing import TypeVar

from pydantic import BaseModel, ValidationError

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BaseModel)

MAX_JSON_BYTES = 8 * 1024 * 1024
"""A batch of 65,536 IK targets is about 2.5 MB of JSON; anything far beyond is hostile."""


def encode(message: BaseModel) -> bytes:
    return message.model_dump_json().encode()


def to_bytes(payload: object) -> bytes:
    """`zenoh.ZBytes`, bytes or str → bytes."""
    if payload is None:
        return b""
    if isinstance(payload, bytes):
        return payload
    if isinstance(payload, str):
        return payload.encode()
    return payload.to_bytes()  # type: ignore[attr-defined]  # zenoh.ZBytes


class DropCounter:
    """Counts dropped messages by kind; logs the first of each kind."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()

    def drop(self, kind: str, reason: str) -> None:
        with self._lock:
            self._counts[kind] += 1
            first = self._counts[kind] == 1
        if first:
            log.warning(
                "dropped a malformed %s message (further ones are only counted): %s", kind, reason
            )

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())


def decode(
    model: type[M], payload: object, kind: str, drops: DropCounter, max_bytes: int = MAX_JSON_BYTES
) -> M | None:
    """The message, or None after counting it as dropped under `kind`."""
    try:
        raw = to_bytes(payload)
    except Exception as exc:  # noqa: BLE001 - a payload that cannot even be read
        drops.drop(kind, f"unreadable payload: {exc}")
        return None
    if len(raw) > max_bytes:
        drops.drop(kind, f"payload of {len(raw)} bytes exceeds {max_bytes}")
        return None
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        drops.drop(kind, validation_summary(exc))
        return None
    except Exception as exc:  # noqa: BLE001 - a callback must never raise
        drops.drop(kind, f"{type(exc).__name__}: {exc}")
        return None


def error_field(exc: ValidationError) -> str:
    """The dotted location of the first error (`targets.0.1`), or `body` for the whole input."""
    errors = exc.errors(include_input=False)
    return ".".join(str(p) for p in errors[0]["loc"]) if errors and errors[0]["loc"] else "body"


def validation_summary(exc: ValidationError, limit: int = 3, whole: str = "body") -> str:
    """`field.path: message; ...` without echoing the (possibly huge or hostile) input; an error of
    the whole object (no field path) is named `whole`, or only by its message where that already
    starts with the field it is about."""
    parts = []
    for error in exc.errors(include_input=False)[:limit]:
        where = ".".join(str(p) for p in error["loc"])
        message = error["msg"].removeprefix("Value error, ")
        parts.append(
            f"{where}: {message}"
            if where
            else message
            if ": " in message
            else f"{whole}: {message}"
        )
    return "; ".join(parts)
