"""The HTTP gateway: FastAPI app over the Zenoh gateway and the job store (OpenAPI at `/docs`).

`create_app(settings, session, runtime, loop)` builds the app; the orchestrator's `__main__` runs
it under uvicorn next to the control loop, after `check_bind(host, token)`.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI

from services.common import keys
from services.orchestrator.api.deps import ApiOptions
from services.orchestrator.api.errors import BodySizeLimit, SafeJSONResponse, install_error_handlers
from services.orchestrator.api.routes import health, infer, metrics, models, robots, train
from services.orchestrator.gateway import Gateway, GatewayOptions
from services.orchestrator.jobstore import JobStore

log = logging.getLogger(__name__)

__all__ = ["InsecureBindError", "begin_shutdown", "check_bind", "create_app", "is_loopback"]


class InsecureBindError(ValueError):
    """Listening beyond loopback without an API token."""


def is_loopback(host: str) -> bool:
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False


def _secret(value: Any) -> str | None:
    if value is None:
        return None
    if hasattr(value, "get_secret_value"):
        value = value.get_secret_value()
    value = str(value)
    return value or None


def check_bind(host: str, api_token: Any = None) -> None:
    """Refuse (`InsecureBindError`) to listen on a non-loopback address without `PINNBOT_API_TOKEN`.

    Call before starting uvicorn; `api_token` may be a str or a pydantic `SecretStr`.
    """
    if not is_loopback(host) and not _secret(api_token):
        raise InsecureBindError(
            f"refusing to listen on {host!r} without PINNBOT_API_TOKEN: the gateway accepts training and "
            "scene changes; set a token (then POST/DELETE need 'Authorization: Bearer <token>') or listen on 127.0.0.1"
        )


def begin_shutdown(app: FastAPI) -> None:
    """End the open SSE streams, so that uvicorn's graceful shutdown need not wait for the jobs
    they follow to finish. Call before `server.should_exit = True`."""
    app.state.stopping.set()


def _setting(settings: Any, name: str, default: Any) -> Any:
    value = getattr(settings, name, None)
    return default if value is None else value


def create_app(settings: Any, session: Any, runtime: Any = None, loop: Any = None) -> FastAPI:
    """The gateway app.

    settings: `OrchestratorSettings` (fields read: robots, api_token, max_body_bytes, data_dir,
        max_epochs, max_train_points, infer_timeout_s, gateway_timeout_s, job_grace_s, job_poll_s,
        ready_debounce_s, http_host); session: an open Zenoh session; runtime: the orchestrator's
        `ServiceRuntime` (its drop counters count malformed messages the gateway receives), or None;
        loop: the control loop (`last_detection(robot)`, `latency_summary()`), or None.

    The job store opens at once; the Zenoh subscriptions and the job reconciler start with the
    app's lifespan and stop with it (before the caller closes the session).
    """
    http_host = str(_setting(settings, "http_host", "127.0.0.1"))
    token = _secret(getattr(settings, "api_token", None))
    check_bind(http_host, token)
    robot_ids = tuple(_setting(settings, "robots", [keys.DEFAULT_ROBOT]))
    options = ApiOptions(
        robots=robot_ids,
        api_token=token,
        max_body_bytes=int(_setting(settings, "max_body_bytes", 4 * 1024 * 1024)),
        max_epochs=int(_setting(settings, "max_epochs", 100_000)),
        max_train_points=int(_setting(settings, "max_train_points", 2_000_000)),
    )
    store = JobStore(Path(_setting(settings, "data_dir", "out/data")) / "jobs.sqlite")
    gateway = Gateway(
        session,
        store,
        GatewayOptions(
            robots=robot_ids,
            ik_timeout_s=float(_setting(settings, "infer_timeout_s", 5.0)),
            query_timeout_s=float(_setting(settings, "gateway_timeout_s", 3.0)),
            job_grace_s=float(_setting(settings, "job_grace_s", 30.0)),
            reconcile_interval_s=float(_setting(settings, "job_poll_s", 2.0)),
            readiness_debounce_s=float(_setting(settings, "ready_debounce_s", 3.0)),
        ),
        drops=runtime.drops if runtime is not None else None,
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        gateway.start()
        log.info("gateway up: %d jobs in %s", sum(store.counts_by_status().values()), store.path)
        try:
            yield
        finally:
            app.state.stopping.set()
            gateway.stop()
            store.close()

    app = FastAPI(
        title="pinnbot gateway",
        version="0.1.0",
        summary="Physics-informed neural IK for robot arms: training jobs, inference, the robot loop, health",
        description=(
            "Training runs in the pinn service; jobs persist in SQLite. Units are SI (m, rad, s). "
            "With PINNBOT_API_TOKEN set, POST and DELETE routes need `Authorization: Bearer <token>`."
        ),
        lifespan=lifespan,
        default_response_class=SafeJSONResponse,
    )
    app.state.options = options
    app.state.store = store
    app.state.gateway = gateway
    app.state.loop = loop
    app.state.runtime = runtime
    app.state.stopping = threading.Event()
    app.state.metrics = metrics.ApiMetrics(gateway, store, loop)
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=options.max_body_bytes)
    for module in (health, train, infer, models, robots, metrics):
        app.include_router(module.router)
    return app
