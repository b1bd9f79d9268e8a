"""One way to open a Zenoh session, from `ServiceSettings`.

Clients connect with `connect/timeout_ms: -1`, so a service may start before the router and
reconnects by itself when the router restarts. Multicast scouting stays off unless asked for.
"""

from __future__ import annotations

import json
import logging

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
    return conf


def open_session(settings: ServiceSettings) -> zenoh.Session:
    """Open a session; use it as a context manager so that it is closed on every exit path."""
    zenoh.try_init_log_from_env()
    log.info("zenoh %s connect=%s listen=%s", settings.zenoh_mode, settings.zenoh_connect, settings.zenoh_listen)
    return zenoh.open(zenoh_config(settings))
