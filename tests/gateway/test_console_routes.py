"""The console's routes on a real uvicorn server in front of a real Zenoh router, the test playing
sim_robot and perception (it publishes camera images, detections and joint states): the page and
its assets, the MJPEG camera (annotated JPEG parts at the camera's rate), the top view's SSE
(decimated from 200 Hz to the configured rate), and shutdown ending both streams at once. Then
real sim_robots (PyBullet DIRECT, a planar and a spatial arm) with the loop's state played by the
test: each robot's obstacles and blocked objects reach its own top view, live."""

from __future__ import annotations

import math
import re
import threading
import time
from contextlib import contextmanager
from typing import Self

import cv2
import httpx
import numpy as np
import pytest
import uvicorn

from services.common import keys
from services.common.bus import open_session
from services.common.messages import (
    CameraIntrinsics,
    DetectedObject,
    Detection,
    ImageHeader,
    JointState,
    Obstacle,
)
from services.gateway.api import begin_shutdown, create_app
from services.gateway.config import GatewaySettings
from services.gateway.live.frames import MJPEG_BOUNDARY
from services.gateway.live.topview import obstacle_footprint
from tests.conftest import free_port, wait_until
from tests.gateway.console_cell import SceneEvents, cell

pytestmark = pytest.mark.transport

W = H = 64


@contextmanager
def gateway(router_endpoint: str, tmp_path, **fields):
    settings = GatewaySettings(
        zenoh_mode="client",
        zenoh_connect=[router_endpoint],
        http_port=free_port(),
        data_dir=tmp_path / "data",
        **fields,
    )
    with open_session(settings) as session:
        app = create_app(settings, session)
        server = uvicorn.Server(
            uvicorn.Config(
                app, host="127.0.0.1", port=settings.http_port, log_level="warning", lifespan="on"
            )
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            with httpx.Client(
                base_url=f"http://127.0.0.1:{settings.http_port}", timeout=10
            ) as client:
                wait_until(lambda: _up(client), what="gateway up")
                yield client, app, server, thread
        finally:
            begin_shutdown(app)
            server.should_exit = True
            thread.join(10)


def _up(client: httpx.Client) -> bool:
    try:
        return client.get("/healthz").status_code == 200
    except httpx.HTTPError:
        return False


class FakeRobot:
    """Publishes what sim_robot and perception would: a 30 Hz camera with one red disc and its
    detection, and 200 Hz joint states, until stopped."""

    def __init__(self, session) -> None:
        self.camera = session.declare_publisher(keys.camera_image("arm0"))
        self.detections = session.declare_publisher(keys.detections("arm0"))
        self.joints = session.declare_publisher(keys.joint_states("arm0"))
        self.stop = threading.Event()
        self.threads = [
            threading.Thread(target=self._images, daemon=True),
            threading.Thread(target=self._joint_states, daemon=True),
        ]

    def _images(self) -> None:
        rgb = np.full((H, W, 3), 200, np.uint8)
        cv2.circle(rgb, (20, 30), 5, (255, 0, 0), -1)
        intrinsics = CameraIntrinsics(width=W, height_px=H, fx=100, fy=100, cx=32, cy=32, depth=0.3)
        while not self.stop.wait(1 / 30):
            now = time.time()
            header = ImageHeader(
                stamp=now,
                render_started=now,
                trace_id="t",
                robot="arm0",
                joint_position=[0.1, 0.2],
                intrinsics=intrinsics,
            )
            self.camera.put(rgb.tobytes(), attachment=header.model_dump_json().encode())
            detection = Detection(
                stamp=now,
                render_started=now,
                received=now,
                detected=now,
                trace_id="t",
                robot="arm0",
                joint_position=[0.1, 0.2],
                objects=[DetectedObject(position=[0.01, 0.02], pixel=[20.0, 30.0], area_px=80.0)],
            )
            self.detections.put(detection.model_dump_json().encode())

    def _joint_states(self) -> None:
        q = 0.0
        while not self.stop.wait(1 / 200):
            q += 0.001
            state = JointState(
                stamp=time.time(),
                robot="arm0",
                name=["j1", "j2"],
                position=[q, 0.5],
                end_effector=[0.9 * np.cos(q), 0.9 * np.sin(q)],
            )
            self.joints.put(state.model_dump_json().encode())

    def __enter__(self) -> Self:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(2)
        for p in (self.camera, self.detections, self.joints):
            p.undeclare()


def test_the_page_and_its_assets_are_served_from_the_package_with_no_outside_url(
    router_endpoint, tmp_path
):
    with gateway(router_endpoint, tmp_path) as (client, *_):
        page = client.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert '<canvas id="camera"' in page.text and '<canvas id="table"' in page.text
        assets = re.findall(r'(?:src|href)="(/console/[^"]+)"', page.text)
        assert sorted(assets) == [
            "/console/console.css",
            "/console/console.js",
            "/console/table.js",
        ]
        for asset in assets:
            answer = client.get(asset)
            assert answer.status_code == 200 and answer.content
            assert not re.search(r"https?://", answer.text), (
                f"{asset} must not load anything from outside"
            )
        assert not re.search(r"(?:src|href)=\"https?://", page.text)
        assert client.get("/console/../config.py").status_code == 404
        assert client.get("/console/info").json() == {"robots": ["arm0"], "token_required": False}


def test_the_page_learns_that_a_token_is_needed_and_get_routes_need_none(router_endpoint, tmp_path):
    with gateway(router_endpoint, tmp_path, api_token="s3cret") as (client, *_):
        assert client.get("/console/info").json()["token_required"] is True
        assert client.get("/").status_code == 200
        answer = client.post("/robots/arm0/objects", json={"position": [0.5, 0.2]})
        assert answer.status_code == 401 and answer.json()["field"] == "authorization"
        # The token goes as a header, never in a URL: the page's script builds none with it.
        script = client.get("/console/console.js").text
        assert "Authorization = `Bearer ${token()}`" in script and "?token" not in script


def _mjpeg_frames(
    client: httpx.Client, seconds: float, path: str = "/robots/arm0/camera.mjpeg"
) -> list[tuple[float, bytes]]:
    frames: list[tuple[float, bytes]] = []
    with client.stream("GET", path, timeout=10) as stream:
        assert (
            stream.headers["content-type"]
            == f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}"
        )
        buffer = b""
        started = time.monotonic()
        for chunk in stream.iter_bytes():
            buffer += chunk
            while (end := buffer.find(b"\r\n\r\n")) >= 0:
                length = int(re.search(rb"Content-Length: (\d+)", buffer[:end]).group(1))
                if len(buffer) < end + 4 + length + 2:
                    break
                frames.append((time.monotonic(), buffer[end + 4 : end + 4 + length]))
                buffer = buffer[end + 4 + length + 2 :]
            if time.monotonic() - started > seconds:
                break
    return frames


def test_the_camera_streams_annotated_jpeg_at_the_cameras_rate_and_only_while_watched(
    router_endpoint, tmp_path, session
):
    with (
        gateway(router_endpoint, tmp_path, console_camera_scale=4) as (client, app, *_),
        FakeRobot(session),
    ):
        feed = app.state.live["arm0"]
        time.sleep(0.5)
        assert feed.frames_encoded == 0  # nobody watches: nothing encoded
        frames = _mjpeg_frames(client, 3.0)
        span = frames[-1][0] - frames[1][0]
        fps = (len(frames) - 2) / span
        assert fps >= 20, f"{fps:.1f} frames/s"
        image = cv2.imdecode(np.frombuffer(frames[-1][1], np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (H * 4, W * 4, 3)
        # The target ring is red around the disc at pixel (20, 30), i.e. (82, 122) upscaled.
        ring = image[122 - 40 : 122 + 40, 82 - 40 : 82 + 40]
        assert ((ring[..., 2] > 180) & (ring[..., 1] < 80) & (ring[..., 0] < 80)).sum() > 50
        encoded = feed.frames_encoded
        wait_until(lambda: feed.camera.count == 0, timeout=5, what="the watcher gone")
        time.sleep(0.5)
        assert feed.frames_encoded - encoded <= 1, "encoding stopped with the last watcher"
        assert client.get("/robots/arm9/camera.mjpeg").status_code == 404


def _sse_events(client: httpx.Client, seconds: float) -> list[tuple[float, str, str]]:
    events, event = [], None
    started = time.monotonic()
    with client.stream("GET", "/robots/arm0/events", timeout=10) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        for line in stream.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: ") and event:
                events.append((time.monotonic(), event, line[6:]))
            if time.monotonic() - started > seconds:
                break
    return events


def test_the_top_view_is_decimated_to_its_rate_with_the_scene_at_a_lower_one(
    router_endpoint, tmp_path, session
):
    import json

    with (
        gateway(router_endpoint, tmp_path, console_events_hz=30, console_scene_hz=2) as (
            client,
            *_,
        ),
        FakeRobot(session),
    ):
        # Measured once the joint states flow: in one CI run none reached the gateway within
        # the first 3 s (the suite's load), and the rate had no samples to be taken from.
        wait_until(
            lambda: any(e == "state" for _, e, _ in _sse_events(client, 0.5)),
            timeout=20,
            what="the first top-view state",
        )
        events = _sse_events(client, 3.0)
    states = [(t, json.loads(d)) for t, e, d in events if e == "state"]
    scenes = [json.loads(d) for _, e, d in events if e == "scene"]
    rate = (len(states) - 1) / (states[-1][0] - states[0][0])
    # Decimated to at most 30 Hz (+10 %), and not starved: the lower bound leaves room for a
    # loaded 2-core box (19.7 Hz seen with the test tier running beside it), far above 2 Hz.
    assert 12 <= rate <= 33, f"{rate:.1f} updates/s of the 200 Hz joint states"
    last = states[-1][1]
    assert last["arm_kind"] == "planar2r" and len(last["q"]) == 2 and len(last["ee"]) == 2
    assert (
        last["arm"] is None
    )  # sim_robot is not there to tell the link lengths: no arm drawn, no crash
    assert 4 <= len(scenes) <= 8 and len(scenes[-1]["path"]) > 10  # the end effector's recent path


def test_shutdown_ends_open_camera_and_top_view_streams_at_once(router_endpoint, tmp_path, session):
    with gateway(router_endpoint, tmp_path) as (client, app, server, thread), FakeRobot(session):
        seen = {"camera": 0, "events": []}

        def camera() -> None:
            with client.stream("GET", "/robots/arm0/camera.mjpeg") as stream:
                for _ in stream.iter_bytes():
                    seen["camera"] += 1

        def events() -> None:
            with client.stream("GET", "/robots/arm0/events") as stream:
                for line in stream.iter_lines():
                    seen["events"].append(line)

        readers = [threading.Thread(target=camera), threading.Thread(target=events)]
        for reader in readers:
            reader.start()
        wait_until(
            lambda: (
                seen["camera"] > 3 and any(x.startswith("event: state") for x in seen["events"])
            ),
            timeout=10,
            what="both streams flowing",
        )
        stopped = time.monotonic()
        begin_shutdown(app)
        server.should_exit = True
        for reader in readers:
            reader.join(5)
        thread.join(5)
        assert not any(r.is_alive() for r in readers) and not thread.is_alive()
        assert time.monotonic() - stopped < 2.0, "the streams held up the shutdown"
        assert "event: shutdown" in seen["events"]


# ---------------------------------------------------------------- obstacles and blocked objects


def _ids(scene: dict) -> list[str]:
    return [o["obstacle_id"] for o in scene.get("obstacles", [])]


SCENE_HZ = 2.0
LIVE_S = 2 / SCENE_HZ + 0.5
"""A change reaches an open top view within two scene periods (the feed's poll, then the
stream's own gate), and some slack for the sim's answer."""


def test_each_robots_top_view_gets_its_obstacles_and_blocked_objects_live(
    router_endpoint, tmp_path, client_settings, session
):
    with (
        cell(client_settings, session) as loop,
        gateway(router_endpoint, tmp_path, robots=["arm0", "arm1"], console_scene_hz=SCENE_HZ) as (
            client,
            *_,
        ),
        SceneEvents(str(client.base_url), "arm0") as arm0,
        SceneEvents(str(client.base_url), "arm1") as arm1,
    ):
        arm0.first(lambda s: s.get("loop_available"), after=0)
        arm1.first(lambda s: s.get("loop_available"), after=0)

        turned = [0.0, 0.0, math.sin(math.pi / 12), math.cos(math.pi / 12)]  # 30° about z
        box = {"shape": "box", "position": [0.5, -0.3, 0.1], "size": [0.1, 0.2, 0.2]}
        added = client.post("/robots/arm1/obstacles", json={**box, "orientation": turned})
        assert added.status_code == 201, added.text
        box_id, posted = added.json()["obstacle_id"], time.monotonic()
        seen, scene = arm1.first(lambda s: _ids(s) == [box_id], after=posted)
        assert seen - posted <= LIVE_S, f"{seen - posted:.2f} s to the open top view"
        footprint = scene["obstacles"][0]
        assert footprint == obstacle_footprint(Obstacle(**added.json()))
        assert footprint["kind"] == "polygon" and len(footprint["points"]) == 4

        sphere = {"shape": "sphere", "position": [-0.4, 0.4, 0.1], "radius": 0.05}
        added = client.post("/robots/arm0/obstacles", json=sphere)
        assert added.status_code == 201, added.text
        sphere_id, posted = added.json()["obstacle_id"], time.monotonic()
        _, scene = arm0.first(lambda s: _ids(s) == [sphere_id], after=posted)
        assert scene["obstacles"][0]["kind"] == "circle"
        assert scene["obstacles"][0]["centre"] == [-0.4, 0.4]
        # Each robot its own cell (whose ids are its own: both may be obs1): the planar arm's top
        # view never showed the iiwa's box, nor the iiwa's the sphere.
        assert all(o["shape"] == "sphere" for _, s in arm0.scenes for o in s.get("obstacles", []))
        assert all(o["shape"] == "box" for _, s in arm1.scenes for o in s.get("obstacles", []))

        placed = client.post("/robots/arm1/objects", json={"position": [0.4, 0.2]})
        assert placed.status_code == 201, placed.text
        loop.blocked["arm1"] = [[0.4, 0.2]]
        changed = time.monotonic()
        # The objects come from the sim and the blocked list from the loop, each read at the
        # scene's rate: the first scene with the one may still lack the other.
        seen, scene = arm1.first(
            lambda s: (
                s["blocked"] == [[0.4, 0.2]]
                and [o["position"] for o in s["objects"]] == [[0.4, 0.2]]
            ),
            after=changed,
        )
        assert seen - changed <= LIVE_S
        assert scene["unreachable"] == [[0.4, 0.2]] and _ids(scene) == [box_id]
        assert arm0.first(lambda s: True, after=seen)[1]["blocked"] == []

        removed = client.delete(f"/robots/arm1/obstacles/{box_id}")
        assert removed.status_code == 200, removed.text
        deleted = time.monotonic()
        seen, scene = arm1.first(lambda s: _ids(s) == [], after=deleted)
        assert seen - deleted <= LIVE_S and scene["blocked"] == [[0.4, 0.2]]
        assert _ids(arm0.first(lambda s: True, after=seen)[1]) == [sphere_id]
