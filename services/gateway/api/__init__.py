"""The HTTP API: FastAPI app over the bus client and the job store (OpenAPI at `/docs`).

`create_app(settings, session, drops)` builds the app; `python -m services.gateway` runs it under
uvicorn in a process of its own, which shares neither a process nor a GIL with the loop.
"""

from __future__ import annotations

import logging
import threading
from contextlib import asynccontextmanager

import zenoh
from fastapi import FastAPI

from services.common.codec import DropCounter
from services.gateway.api.errors import BodySizeLimit, SafeJSONResponse, install_error_handlers
from services.gateway.api.routes import console, health, infer, live, metrics, models, robots, train
from services.gateway.bus_client import BusClient
from services.gateway.config import GatewaySettings
from services.gateway.jobstore import JobStore
from services.gateway.live.feeds import LiveFeeds, scene_snapshot

log = logging.getLogger(__name__)

__all__ = ["begin_shutdown", "create_app"]


def begin_shutdown(app: FastAPI) -> None:
    """End the open SSE and MJPEG streams, so that uvicorn's graceful shutdown need not wait for the jobs
    they follow to finish. Call before `server.should_exit = True`."""
    app.state.stopping.set()


def create_app(
    settings: GatewaySettings, session: zenoh.Session, drops: DropCounter | None = None
) -> FastAPI:
    """The gateway app: `settings` as loaded (the token beyond loopback already checked by
    `GatewaySettings`), an open Zenoh session, and the drop counters of the gateway's
    `ServiceRuntime` (malformed answers it receives are counted there).

    The job store opens at once; the Zenoh subscriptions and the job reconciler start with the
    app's lifespan and stop with it (before the caller closes the session).
    """
    store = JobStore(settings.data_dir / "jobs.sqlite")
    bus = BusClient(session, store, settings, drops=drops)
    feeds = LiveFeeds(
        session,
        list(settings.robots),
        lambda robot: scene_snapshot(bus, robot),
        bus.drops,
        scale=settings.console_camera_scale,
        jpeg_quality=settings.console_jpeg_quality,
        scene_hz=settings.console_scene_hz,
    )

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        bus.start()
        log.info("gateway up: %d jobs in %s", sum(store.counts_by_status().values()), store.path)
        try:
            yield
        finally:
            app.state.stopping.set()
            feeds.close()
            bus.stop()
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
    app.state.settings = settings
    app.state.store = store
    app.state.bus = bus
    app.state.live = feeds
    app.state.stopping = threading.Event()
    app.state.metrics = metrics.ApiMetrics(bus, store, settings.robots)
    install_error_handlers(app)
    app.add_middleware(
        BodySizeLimit,
        max_bytes=settings.max_body_bytes,
        binary_max_bytes=settings.max_binary_body_bytes,
    )
    for module in (health, train, infer, models, robots, metrics, console, live):
        app.include_router(module.router)
    return app
