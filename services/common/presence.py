"""Which instances of a service are alive, from their liveliness tokens (`keys.alive`).

A token vanishes when its process closes its session or dies (the router sees the TCP link
close: a SIGKILLed replica is gone in milliseconds), and appears when one starts: the set is
always the processes that can answer now. The loop uses it to pick each robot's pinn replica;
the gateway, over every service at once (`service="*"`), for `/readyz` (`present`, with a
debounce: a service whose last token vanished less than `debounce_s` ago still counts, so that
a restart in place does not flap readiness) and for the pinn replicas it sends API work to.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Self

import zenoh

from services.common import keys

log = logging.getLogger(__name__)


class Presence:
    """Use as a context manager (or `start`/`stop`) inside the session's: the subscriber is
    undeclared on exit.

    `service`: the service whose tokens are tracked, or "*" for every service (then `alive` and
    `present` name the one asked about). `on_change(service, alive)` is called, on Zenoh's
    thread, with a service's sorted instances whenever that set changes.
    """

    def __init__(
        self,
        session: zenoh.Session,
        service: str = "*",
        on_change: Callable[[str, list[str]], None] | None = None,
        debounce_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session = session
        self.service = service
        self.on_change = on_change
        self.debounce_s = debounce_s
        self._clock = clock
        self._lock = threading.Lock()
        self._alive: dict[str, set[str]] = {}
        """service → the instances whose tokens are present."""
        self._gone_at: dict[str, dict[str, float]] = {}
        """service → instance → when its token vanished (until it comes back)."""
        self._subscriber: zenoh.Subscriber | None = None

    def start(self) -> Self:
        # history: the tokens declared before this subscriber are delivered too.
        self._subscriber = self.session.liveliness().declare_subscriber(
            keys.alive(self.service, "*"), self._on_sample, history=True
        )
        return self

    def stop(self) -> None:
        if self._subscriber is not None:
            with contextlib.suppress(Exception):  # the session may already be closing
                self._subscriber.undeclare()
            self._subscriber = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def alive(self, service: str | None = None) -> list[str]:
        """The instances of `service` (default: the one tracked) whose tokens are present now."""
        service = self._which(service)
        with self._lock:
            return sorted(self._alive.get(service, ()))

    def present(self, service: str | None = None) -> bool:
        """Whether a token of `service` is present, or one vanished less than `debounce_s` ago."""
        service = self._which(service)
        now = self._clock()
        with self._lock:
            return bool(self._alive.get(service)) or any(
                now - t < self.debounce_s for t in self._gone_at.get(service, {}).values()
            )

    def _which(self, service: str | None) -> str:
        service = service or self.service
        if service == "*":
            raise ValueError("tracking every service: name the one asked about")
        return service

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # <root>/alive/<service>/<instance>
        parts = str(sample.key_expr).split("/")
        if len(parts) < 4 or (self.service != "*" and parts[2] != self.service):
            return
        service, instance = parts[2], "/".join(parts[3:])
        with self._lock:
            alive = self._alive.setdefault(service, set())
            gone_at = self._gone_at.setdefault(service, {})
            before = set(alive)
            if sample.kind == zenoh.SampleKind.PUT:
                alive.add(instance)
                gone_at.pop(instance, None)
            else:
                alive.discard(instance)
                gone_at[instance] = self._clock()
            now = sorted(alive)
            changed = set(now) != before
        if not changed:
            return
        # The gateway's tracker sees every service come and go: the loop's replicas log louder.
        level = logging.DEBUG if self.service == "*" else logging.INFO
        log.log(level, "%s replicas alive: %s", service, now or "none")
        if self.on_change is not None:
            try:
                self.on_change(service, now)
            except Exception:  # a callback never raises
                log.exception("presence callback failed")
