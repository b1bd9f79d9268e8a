"""`python -m services.gateway`: the HTTP gateway until SIGINT/SIGTERM.

Settings (bad ones, or a missing token beyond loopback, exit 2 naming the field) → a lower CPU
priority (`nice`: the loop's processes come first) → Zenoh session → `ServiceRuntime("gateway")` →
uvicorn serving `create_app(...)` in a thread; on a signal the SSE streams are ended at once, then
the server, the runtime and the session are closed in that order.
"""

from __future__ import annotations

import logging
import sys
import threading

import uvicorn

from services.common.bus import session_unless_stopped
from services.common.heap import freeze_when_started
from services.common.priority import lower_priority
from services.common.runtime import (
    ServiceRuntime,
    configure_logging,
    load_settings,
    stop_event_on_signals,
)
from services.common.stall import StallWatch
from services.gateway.api import begin_shutdown, create_app
from services.gateway.config import GatewaySettings

log = logging.getLogger("services.gateway")

SERVER_STOP_S = 10.0


def serve(
    settings: GatewaySettings, session, runtime: ServiceRuntime, stop: threading.Event
) -> int:
    app = create_app(settings, session, drops=runtime.drops)
    runtime.freeze_startup_heap()
    server = uvicorn.Server(
        uvicorn.Config(
            app,
            host=settings.http_host,
            port=settings.http_port,
            log_level=settings.log_level.lower(),
            access_log=False,
            lifespan="on",
        )
    )
    # Signals stay with the main thread (stop_event_on_signals); uvicorn skips its own handlers
    # outside the main thread.
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    log.info("gateway on http://%s:%d", settings.http_host, settings.http_port)
    code = 0
    while not stop.wait(0.25):
        if not thread.is_alive():
            log.error("the HTTP server stopped (port %d taken?)", settings.http_port)
            code = 1
            break
    begin_shutdown(app)
    server.should_exit = True
    thread.join(SERVER_STOP_S)
    return code


def run(settings: GatewaySettings, stop: threading.Event) -> int:
    with session_unless_stopped(settings, stop) as session:
        if session is None:
            return 0
        with ServiceRuntime(session, "gateway", settings.instance) as runtime:
            return serve(settings, session, runtime, stop)


def main() -> int:
    settings = load_settings(GatewaySettings, "gateway")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    # Relative to what the process has (a stall restart, exec in place, must not nice it again),
    # and for its whole scheduling group (services/common/priority.py says why).
    lower_priority(settings.nice)
    stop = stop_event_on_signals()
    with StallWatch(settings.stall_restart_s, stop, name="gateway"):
        return run(settings, stop)


if __name__ == "__main__":
    sys.exit(main())
