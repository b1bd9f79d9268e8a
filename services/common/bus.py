"""One way to open a Zenoh session, from `ServiceSettings`.

Clients connect with `connect/timeout_ms: -1`, so a service may start before the router and
reconnects by itself when the router restarts. Multicast scouting stays off unless asked for.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from services.common.settings import ServiceSettings

log = logging.getLogger(__name__)


def zenoh_config(settings: ServiceSettings) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.zenoh_mode))
    if settings.zenoh_connect and settings.zenoh_mode != "router":
        conf.insert_json5("connect/endpoints", json.dumps(settings.zenoh_connect))
        # Retry forever in the background instead of failing at open.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if settings.zenoh_listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.zenoh_listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.zenoh_multicast))
    # Of two peers that learn of each other (from the router's gossip, or by multicast), only the
    # one with the greater Zenoh id dials. With Zenoh's default ("always") both dial and their one
    # transport carries two links, and when one side expires the other while a link survives, the
    # redial is merged into the stale transport without the declarations being sent again: the
    # pair stays split for good (eclipse-zenoh/zenoh#2806; seen here as IK queries from the
    # orchestrator timing out after pinn was frozen, until a restart). The router is always
    # dialled. What this does not cover, a process thawed after its peers dropped it, is
    # services/common/stall.py's.
    for scouting in ("gossip", "multicast"):
        conf.insert_json5(
            f"scouting/{scouting}/autoconnect_strategy",
            '{ peer: { to_router: "always", to_peer: "greater-zid" } }',
        )
    return conf


def open_session(settings: ServiceSettings) -> zenoh.Session:
    """Open a session; use it as a context manager so that it is closed on every exit path."""
    zenoh.try_init_log_from_env()
    log.info(
        "zenoh %s connect=%s listen=%s",
        settings.zenoh_mode,
        settings.zenoh_connect,
        settings.zenoh_listen,
    )
    return zenoh.open(zenoh_config(settings))


@contextmanager
def session_unless_stopped(
    settings: ServiceSettings, stop: threading.Event
) -> Iterator[zenoh.Session | None]:
    """The open session, or None when `stop` was set before it opened.

    A client waits in `zenoh.open` until its router answers (`connect/timeout_ms: -1`), which may
    be for ever; SIGTERM must stop the service all the same. So the session opens on a thread of
    its own while this one waits for either; a session that opens after the stop is closed at once.
    """
    opened: list[zenoh.Session] = []
    failed: list[BaseException] = []
    lock = threading.Lock()
    abandoned = False
    done = threading.Event()

    def _open() -> None:
        try:
            session = open_session(settings)
        except BaseException as exc:  # noqa: BLE001 - re-raised on the caller's thread
            failed.append(exc)
            done.set()
            return
        with lock:
            if abandoned:
                session.close()
                return
            opened.append(session)
        done.set()

    threading.Thread(target=_open, name="zenoh-open", daemon=True).start()
    while not done.wait(0.05):
        if stop.is_set():
            with lock:
                abandoned = not opened
            if abandoned:
                log.info("stopped while connecting to %s", settings.zenoh_connect)
                yield None
                return
            break
    if failed:
        raise failed[0]
    with opened[0] as session:
        yield session
