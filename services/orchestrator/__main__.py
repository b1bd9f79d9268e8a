"""`python -m services.orchestrator`: the control loop and, when present, the HTTP gateway.

Settings → Zenoh session → `ServiceRuntime("orchestrator")` → `LoopNode` → uvicorn serving
`services.orchestrator.api.create_app(...)` in a thread, until SIGINT/SIGTERM; then the server,
the loop, the runtime and the session are closed in that order.
"""

from __future__ import annotations

import importlib.util
import ipaddress
import logging
import sys
import threading

from services.common.bus import open_session
from services.common.runtime import ServiceRuntime, configure_logging, load_settings, stop_event_on_signals
from services.common.stall import StallWatch
from services.orchestrator.config import OrchestratorSettings
from services.orchestrator.node import LoopNode

log = logging.getLogger("services.orchestrator")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def gateway_available() -> bool:
    """The gateway package is there (a folder without `__init__.py` is work in progress)."""
    spec = importlib.util.find_spec("services.orchestrator.api")
    return spec is not None and spec.origin is not None and spec.origin.endswith("__init__.py")


def _start_gateway(settings: OrchestratorSettings, session, runtime, loop):
    """A running uvicorn server in a thread, or None when the gateway package is absent."""
    if not gateway_available():
        log.info("no services.orchestrator.api: running the loop without the HTTP gateway")
        return None, None
    import uvicorn

    from services.orchestrator.api import create_app

    app = create_app(settings=settings, session=session, runtime=runtime, loop=loop)
    config = uvicorn.Config(
        app,
        host=settings.http_host,
        port=settings.http_port,
        log_level=settings.log_level.lower(),
        access_log=False,
        lifespan="on",
    )
    server = uvicorn.Server(config)
    # Signals stay with the main thread (stop_event_on_signals); uvicorn skips its own handlers
    # outside the main thread.
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    return server, thread


def run(settings: OrchestratorSettings, stop: threading.Event) -> int:
    if not _is_loopback(settings.http_host) and settings.api_token is None:
        log.error("refusing to listen on %s without PINNBOT_API_TOKEN", settings.http_host)
        return 2
    with open_session(settings) as session:
        with ServiceRuntime(session, "orchestrator", settings.instance) as runtime, LoopNode(session, runtime, settings) as loop:
            server, thread = _start_gateway(settings, session, runtime, loop)
            if server is not None:
                log.info("gateway on http://%s:%d", settings.http_host, settings.http_port)
            while not stop.wait(0.5):
                if thread is not None and not thread.is_alive():
                    log.error("the HTTP gateway stopped (port %d taken?)", settings.http_port)
                    return 1
            if server is not None:
                server.should_exit = True
                thread.join(10.0)
    return 0


def main() -> int:
    settings = load_settings(OrchestratorSettings, "orchestrator")
    configure_logging(settings.log_level)
    stop = stop_event_on_signals()
    with StallWatch(settings.stall_restart_s, stop, name="orchestrator"):
        return run(settings, stop)


if __name__ == "__main__":
    sys.exit(main())
