"""Which instances of one service are alive, from their liveliness tokens (`keys.alive`).

A token vanishes when its process closes its session or dies (the router sees the TCP link
close: a SIGKILLed replica is gone in milliseconds), and appears when one starts: the set is
always the processes that can answer now. Used by the loop to pick each robot's pinn replica.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Self

import zenoh

from services.common import keys

log = logging.getLogger(__name__)


class Presence:
    """Use as a context manager inside the session's: the subscriber is undeclared on exit."""

    def __init__(
        self,
        session: zenoh.Session,
        service: str,
        on_change: Callable[[list[str]], None] | None = None,
    ) -> None:
        self.session = session
        self.service = service
        self.on_change = on_change
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._subscriber: zenoh.Subscriber | None = None

    def __enter__(self) -> Self:
        # history: the tokens declared before this subscriber are delivered too.
        self._subscriber = self.session.liveliness().declare_subscriber(
            keys.alive(self.service, "*"), self._on_sample, history=True
        )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._subscriber is not None:
            with contextlib.suppress(Exception):  # the session may already be closing
                self._subscriber.undeclare()
            self._subscriber = None

    def alive(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        prefix = keys.alive(self.service, "")
        key = str(sample.key_expr)
        if not key.startswith(prefix):
            return
        instance = key[len(prefix) :]
        with self._lock:
            before = set(self._alive)
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(instance)
            else:
                self._alive.discard(instance)
            now = sorted(self._alive)
            changed = set(now) != before
        if changed:
            log.info("%s replicas alive: %s", self.service, now or "none")
            if self.on_change is not None:
                try:
                    self.on_change(now)
                except Exception:  # a callback never raises
                    log.exception("presence callback failed")
