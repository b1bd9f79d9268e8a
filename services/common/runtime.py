"""What every service node does besides its own work: a liveliness token, a stats queryable,
dropped-message counters, bounded latency samples, and a stop path on SIGINT/SIGTERM.
"""

from __future__ import annotations

import contextlib
import faulthandler
import logging
import signal
import sys
import threading
import time
from collections import Counter, deque
from typing import Self, TypeVar

import zenoh
from pydantic import ValidationError
from pydantic_settings import BaseSettings

from services.common import keys
from services.common.bus import bus_problems
from services.common.codec import DropCounter, encode, validation_summary
from services.common.messages import ServiceStats
from services.common.settings import ServiceSettings

S = TypeVar("S", bound=BaseSettings)

log = logging.getLogger(__name__)

LATENCY_SAMPLES = 4096


class ServiceRuntime:
    """Declares `pinnbot/alive/<service>/<instance>` and `pinnbot/stats/<service>/<instance>`.

    Use as a context manager inside the session's: the token and queryable are undeclared before
    the session closes.
    """

    def __init__(
        self, session: zenoh.Session, service: str, instance: str = "0", announce: bool = True
    ) -> None:
        """`announce=False`: the liveliness token waits for `announce()`, for a service whose
        clients pick it by its token and must find its queryables declared (a pinn replica)."""
        self.session = session
        self._announce_on_enter = announce
        self.service = service
        self.instance = instance
        self.drops = DropCounter()
        self._lock = threading.Lock()
        self._counters: Counter[str] = Counter()
        self._latency: dict[str, deque[float]] = {}
        self._token: zenoh.LivelinessToken | None = None
        self._stats_queryable: zenoh.Queryable | None = None

    def __enter__(self) -> Self:
        self._stats_queryable = self.session.declare_queryable(
            keys.stats(self.service, self.instance), self._on_stats
        )
        if self._announce_on_enter:
            self.announce()
        return self

    def freeze_startup_heap(self) -> None:
        """Once the service is set up: its start-up objects out of the collector's full passes
        (`services.common.heap`); how many is in its stats (`heap_frozen_objects`)."""
        from services.common.heap import freeze_startup_heap

        frozen = freeze_startup_heap()
        if frozen is not None:
            self.count("heap_frozen_objects", frozen)

    def announce(self) -> None:
        """Declare the liveliness token (once)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                keys.alive(self.service, self.instance)
            )
            log.info("%s/%s alive", self.service, self.instance)

    def __exit__(self, *exc: object) -> None:
        for entity in (self._token, self._stats_queryable):
            if entity is not None:
                with contextlib.suppress(Exception):  # session may already be closing
                    entity.undeclare()
        self._token = self._stats_queryable = None

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] += n

    def record_latency(self, stage: str, ms: float) -> None:
        with self._lock:
            self._latency.setdefault(stage, deque(maxlen=LATENCY_SAMPLES)).append(ms)

    def stats(self) -> ServiceStats:
        with self._lock:
            return ServiceStats(
                service=self.service,
                instance=self.instance,
                stamp=time.time(),
                dropped=self.drops.snapshot(),
                counters=dict(self._counters),
                latency_ms={k: list(v) for k, v in self._latency.items()},
            )

    def _on_stats(self, query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, encode(self.stats()))
        except Exception as exc:  # noqa: BLE001
            log.warning("stats reply failed: %s", exc)


SHUTDOWN_STACKS_AFTER_S = 5.0
"""After a stop signal, the threads' stacks go to stderr if the process has not exited by then."""


def stop_event_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so that `main` leaves its loop and closes the session."""
    stop = threading.Event()

    def _handler(signum: int, _frame: object) -> None:
        log.info("signal %s: stopping", signum)
        if not stop.is_set():
            # A process still here some seconds later writes every thread's stack to its log:
            # where a shutdown hangs says itself.
            faulthandler.dump_traceback_later(SHUTDOWN_STACKS_AFTER_S, exit=False)
        # Set from another thread, never from the handler itself: the handler runs in the main
        # thread between two bytecodes, and if those are inside `stop.wait()` before it released
        # the event's (non-reentrant) condition lock, `stop.set()` here waits for that lock
        # for ever. Seen: a process stuck in `stop.wait()` after SIGTERM, the dump half a second
        # later showing it there (tests/common/test_shutdown_stacks.py, on a loaded machine).
        threading.Thread(target=stop.set, name="stop-signal", daemon=True).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)
    return stop


def load_settings(cls: type[S], service: str) -> S:
    """`cls()` from the environment; bad settings end the process with exit code 2 and one line
    on stderr naming each bad field (not a traceback). The bus settings are checked here too
    (`services.common.bus.bus_problems`: endpoints, and with TLS the certificate files), so that
    a service that could never join the bus says why at once instead of retrying for ever; a
    `ServiceSettings` without its own TLS identity presents the service's kind (`service`)."""
    try:
        settings = cls()
    except ValidationError as exc:
        prefix = cls.model_config.get("env_prefix", "PINNBOT_")
        print(
            f"{service}: bad settings ({prefix}*): {validation_summary(exc, limit=10)}",
            file=sys.stderr,
        )
        raise SystemExit(2) from None
    if isinstance(settings, ServiceSettings):
        if settings.zenoh_tls_identity is None:
            settings.zenoh_tls_identity = service
        problems = bus_problems(settings)
        if problems:
            print(
                f"{service}: bad settings (PINNBOT_ZENOH_*): {'; '.join(problems)}", file=sys.stderr
            )
            raise SystemExit(2)
    return settings


def configure_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
