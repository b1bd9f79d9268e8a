"""How the gateway asks the other services over the bus: the first answer of a key (`query`),
every answer (`every_reply`, `query_every`: every pinn replica, every sim_robot), and the answer
read as its message (`decode`).

Calls are blocking (a Zenoh query with a timeout). An error answer (`{"error", "field", "status"}`
JSON, or plain text) raises `RemoteError`; no answer in time `ServiceUnavailable`, also when a
queryable matched but Zenoh itself answered with its timeout (a frozen process).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator

import zenoh
from pydantic import BaseModel, ValidationError

from services.common.codec import DropCounter, encode, to_bytes, validation_summary

log = logging.getLogger(__name__)

ZENOH_TIMEOUT_REPLY = b"Timeout"
"""The error reply Zenoh itself delivers when a matching queryable did not answer within the
query's timeout: the service is unavailable (503), not an error of the service (502)."""


class ServiceUnavailable(Exception):
    """No service answered the query in time."""

    def __init__(self, service: str, what: str, timeout_s: float) -> None:
        super().__init__(f"the {service} service did not answer {what} within {timeout_s:g} s")
        self.service = service


class RemoteError(Exception):
    """A service answered with an error (`{"error", "field", "status"}` JSON, or plain text)."""

    def __init__(
        self, service: str, message: str, field: str | None = None, status: int | None = None
    ) -> None:
        super().__init__(message)
        self.service = service
        self.message = message
        self.field = field
        self.status = status

    @classmethod
    def from_payload(cls, service: str, payload: bytes) -> RemoteError:
        try:
            body = json.loads(payload)
        except ValueError:
            body = None
        if not isinstance(body, dict):
            return cls(service, payload.decode(errors="replace")[:500] or "error")
        status = body.get("status")
        return cls(
            service,
            str(body.get("error") or body.get("detail") or "error")[:500],
            field=str(body["field"]) if body.get("field") else None,
            status=status if isinstance(status, int) else None,
        )


class BusQueries:
    """Queries on one session; a malformed answer is counted in `drops`."""

    def __init__(self, session: zenoh.Session, drops: DropCounter) -> None:
        self.session = session
        self.drops = drops

    def query(
        self, service: str, key: str, message: BaseModel | dict | bytes | None, timeout_s: float
    ) -> bytes:
        """The payload of the first answer; `RemoteError` for an error answer, `ServiceUnavailable` for none."""
        if isinstance(message, BaseModel):
            payload = encode(message)
        elif isinstance(message, bytes):
            payload = message
        elif message is None:
            payload = None
        else:
            payload = json.dumps(message).encode()
        try:
            replies = self.session.get(key, payload=payload, timeout=timeout_s)
            for reply in replies:
                if reply.ok is not None:
                    return to_bytes(reply.ok.payload)
                error = to_bytes(reply.err.payload)
                if error == ZENOH_TIMEOUT_REPLY:
                    break  # a queryable matched but did not answer in time (e.g. a frozen process)
                raise RemoteError.from_payload(service, error)
        except (RemoteError, ServiceUnavailable):
            raise
        except Exception as exc:  # noqa: BLE001 - a closed or broken session means "not reachable"
            log.warning("query %s failed: %s", key, exc)
        raise ServiceUnavailable(service, key, timeout_s)

    def every_reply(
        self, key: str, payload: bytes | None, timeout_s: float
    ) -> Iterator[tuple[bool, bytes]]:
        """(ok, payload) of each reply of every queryable on `key` (every pinn replica, every
        sim_robot, every service), as they come; nothing more once the session fails. Without
        consolidation NONE the replies on one (wildcard) key would be merged into one."""
        try:
            replies = self.session.get(
                key,
                payload=payload,
                timeout=timeout_s,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            for reply in replies:
                if reply.ok is not None:
                    yield True, to_bytes(reply.ok.payload)
                else:
                    yield False, to_bytes(reply.err.payload)
        except Exception as exc:  # noqa: BLE001 - a closed or broken session: nobody answers
            log.warning("query %s failed: %s", key, exc)

    def query_every(
        self, service: str, key: str, message: BaseModel, timeout_s: float
    ) -> bytes | None:
        """Ask every queryable on `key` (every pinn replica): the first answer; None when every
        one that answered said 404; `RemoteError` for another error; `ServiceUnavailable` for no
        answer at all."""
        errors: list[RemoteError] = []
        for ok, raw in self.every_reply(key, encode(message), timeout_s):
            if ok:
                return raw
            if raw != ZENOH_TIMEOUT_REPLY:
                errors.append(RemoteError.from_payload(service, raw))
        if not errors:
            raise ServiceUnavailable(service, key, timeout_s)
        other = next((e for e in errors if e.status != 404), None)
        if other is not None:
            raise other
        return None

    def decode(self, service: str, model: type[BaseModel], raw: bytes, kind: str):
        try:
            return model.model_validate_json(raw)
        except ValidationError as exc:
            self.drops.drop(kind, validation_summary(exc))
            raise RemoteError(
                service, f"malformed {kind} answer: {validation_summary(exc)}"
            ) from exc
