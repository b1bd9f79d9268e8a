"""How the gateway asks the other services over the bus: the first answer of a key (`query`),
every answer (`every_reply`, `query_every`: every pinn replica, every sim_robot), and the answer
read as its message (`decode`).

Calls are blocking (a Zenoh query with a timeout), but for `query_async`, which an `async def`
route awaits on the event loop: the reply, handed over on Zenoh's own thread, resolves an asyncio
future (no thread of the pool waits for it). An error answer (`{"error", "field", "status"}`
JSON, or plain text) raises `RemoteError`; no answer in time `ServiceUnavailable`, also when a
queryable matched but Zenoh itself answered with its timeout (a frozen process).
"""

from __future__ import annotations

import asyncio
import contextlib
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


MAX_QUERIERS = 64
"""At most this many queriers are kept (`BusQueries.query_async`)."""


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
        self._queriers: dict[tuple[str, float], zenoh.Querier] = {}
        """`query_async`'s, by key and timeout: declared once, they spare each query the
        declaration `Session.get` makes (≈0.1 ms of the gateway's CPU per single-target call)."""

    def close(self) -> None:
        """Undeclare the queriers (before the session closes)."""
        queriers, self._queriers = list(self._queriers.values()), {}
        for querier in queriers:
            with contextlib.suppress(Exception):  # the session may be closed already
                querier.undeclare()

    def query(
        self, service: str, key: str, message: BaseModel | dict | bytes | None, timeout_s: float
    ) -> bytes:
        """The payload of the first answer; `RemoteError` for an error answer, `ServiceUnavailable` for none."""
        payload = _payload(message)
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

    async def query_async(
        self, service: str, key: str, message: BaseModel | dict | bytes | None, timeout_s: float
    ) -> bytes:
        """`query`, awaited on the running event loop: the same answer, the same errors."""
        loop = asyncio.get_running_loop()
        future: asyncio.Future[tuple[bool, bytes] | None] = loop.create_future()

        def settle(outcome: tuple[bool, bytes] | None) -> None:
            if not future.done():
                future.set_result(outcome)

        def hand_over(outcome: tuple[bool, bytes] | None) -> None:
            try:
                loop.call_soon_threadsafe(settle, outcome)
            except RuntimeError:  # the loop has closed: nobody waits any more
                pass

        def on_reply(reply: zenoh.Reply) -> None:
            # On Zenoh's thread (indirect=False: no Python thread of its own in between); the
            # first reply settles the future, later ones are ignored as `query` ignores them.
            try:
                if reply.ok is not None:
                    hand_over((True, to_bytes(reply.ok.payload)))
                else:
                    hand_over((False, to_bytes(reply.err.payload)))
            except Exception as exc:  # noqa: BLE001 - a callback never raises
                log.warning("reply on %s unreadable: %s", key, exc)

        try:
            self._querier(key, timeout_s).get(
                zenoh.handlers.Callback(on_reply, lambda: hand_over(None), indirect=False),
                payload=_payload(message),
            )
        except Exception as exc:  # noqa: BLE001 - a closed or broken session means "not reachable"
            log.warning("query %s failed: %s", key, exc)
            raise ServiceUnavailable(service, key, timeout_s) from None
        # Zenoh ends the query at its timeout (the drop callback); this guard only against a
        # session closed under the query (cheaper than `asyncio.wait_for`'s task).
        guard = loop.call_later(timeout_s + 1.0, settle, None)
        try:
            outcome = await future
        finally:
            guard.cancel()
        if outcome is None:
            raise ServiceUnavailable(service, key, timeout_s)
        ok, raw = outcome
        if ok:
            return raw
        if raw == ZENOH_TIMEOUT_REPLY:
            raise ServiceUnavailable(service, key, timeout_s)
        raise RemoteError.from_payload(service, raw)

    def _querier(self, key: str, timeout_s: float) -> zenoh.Querier:
        # Called on the event loop's thread only, hence no lock; a handful of keys (one per pinn
        # replica) and timeouts in practice, bounded in case a caller varies them. At the
        # interactive priority (pinn answers IK at it too): Zenoh queues each priority apart, so
        # a small query neither waits behind a big batch's chunks on the same link nor blocks the
        # event loop while their queue is full.
        querier = self._queriers.get((key, timeout_s))
        if querier is None:
            if len(self._queriers) >= MAX_QUERIERS:
                self.close()
            querier = self.session.declare_querier(
                key, timeout=timeout_s, priority=zenoh.Priority.INTERACTIVE_HIGH
            )
            self._queriers[(key, timeout_s)] = querier
        return querier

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


def _payload(message: BaseModel | dict | bytes | None) -> bytes | None:
    if isinstance(message, BaseModel):
        return encode(message)
    if isinstance(message, bytes) or message is None:
        return message
    return json.dumps(message).encode()
