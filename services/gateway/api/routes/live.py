"""The console's live streams: a robot's camera as MJPEG and its table's top view as SSE.

Both end at once when the gateway stops (`app.state.stopping`) and when the client goes away
(Starlette cancels the generator: the feed's watcher count drops, and with the last one the
gateway unsubscribes from the camera and the joint states). They are left out of the OpenAPI
schema: a stream that never ends is no operation a schema fuzzer can call.
"""

from __future__ import annotations

import asyncio
import json
import threading

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from services.gateway.api.deps import KnownRobot, SettingsDep
from services.gateway.live.feeds import RobotFeed
from services.gateway.live.frames import MJPEG_MEDIA_TYPE, Decimator, mjpeg_part

router = APIRouter(prefix="/robots", tags=["console"])

CAMERA_POLL_S = 0.01
"""How often a camera stream looks for a new frame (the camera gives one every 33 ms)."""
SSE_KEEPALIVE_S = 15.0
NO_CACHE = {"Cache-Control": "no-cache, no-store", "X-Accel-Buffering": "no"}


def _feed(request: Request, robot_id: str) -> RobotFeed:
    return request.app.state.live[robot_id]


def _sse(event: str, data: object) -> bytes:
    return f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n".encode()


async def _camera_parts(feed: RobotFeed, stopping: threading.Event):
    with feed.camera.watch():
        seq = 0
        while not stopping.is_set():
            frame = feed.jpeg_after(seq)
            if frame is None:
                await asyncio.sleep(CAMERA_POLL_S)
                continue
            seq = frame.seq
            yield mjpeg_part(frame.jpeg)


@router.get("/{robot_id}/camera.mjpeg", include_in_schema=False)
async def stream_camera(robot_id: KnownRobot, request: Request) -> StreamingResponse:
    """The robot's camera, each frame annotated (detected objects, the chosen target) and JPEG-encoded
    in the gateway: `multipart/x-mixed-replace`, one part per camera image (30 a second by default)."""
    return StreamingResponse(
        _camera_parts(_feed(request, robot_id), request.app.state.stopping),
        media_type=MJPEG_MEDIA_TYPE,
        headers=NO_CACHE,
    )


async def _top_view_events(
    feed: RobotFeed, stopping: threading.Event, state_hz: float, scene_hz: float
):
    with feed.events.watch():
        state_gate, scene_gate = Decimator(state_hz), Decimator(scene_hz)
        last_stamp = None
        last_sent = asyncio.get_running_loop().time()
        yield b"retry: 1000\n\n"
        while not stopping.is_set():
            sent = False
            if state_gate.due():
                view = feed.top_view()
                if view is not None and view["stamp"] != last_stamp:
                    last_stamp = view["stamp"]
                    yield _sse("state", view)
                    sent = True
            if scene_gate.due():
                yield _sse("scene", feed.scene())
                sent = True
            now = asyncio.get_running_loop().time()
            if sent:
                last_sent = now
            elif now - last_sent > SSE_KEEPALIVE_S:
                yield b": keep-alive\n\n"
                last_sent = now
            await asyncio.sleep(state_gate.period / 4)
        yield _sse("shutdown", {"reason": "the gateway is stopping"})


@router.get("/{robot_id}/events", include_in_schema=False)
async def stream_top_view(
    robot_id: KnownRobot, request: Request, settings: SettingsDep
) -> StreamingResponse:
    """Server-Sent Events of the table's top view: `state` (the arm's joints seen from above, the
    end effector, the joints; `console_events_hz` a second) and `scene` (objects, link lengths, the
    loop's current world target and outcomes, the end effector's recent path; `console_scene_hz`)."""
    return StreamingResponse(
        _top_view_events(
            _feed(request, robot_id),
            request.app.state.stopping,
            settings.console_events_hz,
            settings.console_scene_hz,
        ),
        media_type="text/event-stream",
        headers=NO_CACHE,
    )
