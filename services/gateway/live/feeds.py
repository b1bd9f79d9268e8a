"""The Zenoh side of the console's streams: per robot, the camera, its detections and its joint
states, subscribed only while some client watches (so that sim_robot sends its images to the
gateway only then), and a poller of the scene and the loop's state at a low rate.

A camera watcher starts an encoder thread of the robot's: it annotates and JPEG-encodes each new
image once, whatever the number of clients, and stops with the last watcher. The routes read the
newest JPEG (`jpeg_after`) and the newest top view (`top_view`) from here; nothing of this runs in
the loop's processes. A bad message is dropped and counted (`camera_image`, `detection`,
`joint_state`), never raised.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import zenoh

from services.common import keys
from services.common.codec import DropCounter, decode, to_bytes
from services.common.messages import Detection, ImageHeader, JointState
from services.gateway.live.frames import Decimator, annotate, encode_jpeg, rgb_from_payload
from services.gateway.live.topview import Trail, arm_points, obstacle_footprint

log = logging.getLogger(__name__)

TRAIL_RATE_HZ = 50.0
"""The end effector's path keeps at most this many points a second of the 200 Hz joint states."""


class Watchers:
    """A count of clients: `on_first` runs when it goes 0 → 1, `on_last` when it goes 1 → 0."""

    def __init__(self, on_first: Callable[[], None], on_last: Callable[[], None]) -> None:
        self._on_first, self._on_last = on_first, on_last
        self._lock = threading.Lock()
        self.count = 0

    @contextmanager
    def watch(self) -> Iterator[None]:
        with self._lock:
            self.count += 1
            if self.count == 1:
                self._on_first()
        try:
            yield
        finally:
            with self._lock:
                self.count -= 1
                if self.count == 0:
                    self._on_last()


@dataclass
class Frame:
    seq: int
    jpeg: bytes
    stamp: float


def _undeclare(*entities) -> None:
    for entity in entities:
        if entity is not None:
            with contextlib.suppress(Exception):  # the session may already be closing
                entity.undeclare()


class RobotFeed:
    """The console's live data of one robot."""

    def __init__(
        self,
        session: zenoh.Session,
        robot: str,
        scene_poll: Callable[[str], dict],
        drops: DropCounter,
        *,
        scale: int = 4,
        jpeg_quality: int = 80,
        scene_hz: float = 2.0,
    ) -> None:
        self.session, self.robot = session, robot
        self._scene_poll, self.drops = scene_poll, drops
        self.scale, self.jpeg_quality, self.scene_period = scale, jpeg_quality, 1.0 / scene_hz
        self._lock = threading.Lock()
        self._image: tuple[bytes, ImageHeader] | None = None
        self._image_ready = threading.Condition(self._lock)
        self._image_seq = 0
        self._detection: Detection | None = None
        self._joint: JointState | None = None
        self._trail = Trail()
        self._trail_gate = Decimator(TRAIL_RATE_HZ)
        self._scene: dict = {}
        self._frame: Frame | None = None
        self.frames_encoded = 0
        self._subs: dict[str, object] = {}
        self._camera_stop = threading.Event()
        self._events_stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.camera = Watchers(self._start_camera, self._stop_camera)
        self.events = Watchers(self._start_events, self._stop_events)
        self._detection_users = 0
        self._subs_lock = threading.RLock()

    # ------------------------------------------------------------ subscriptions

    def _subscribe(self, name: str, key: str, callback) -> None:
        with self._subs_lock:
            self._subs[name] = self.session.declare_subscriber(key, callback)

    def _unsubscribe(self, name: str) -> None:
        with self._subs_lock:
            _undeclare(self._subs.pop(name, None))

    def _need_detections(self, delta: int) -> None:
        # The camera (for its annotation) and the top view (for the arm's kind) both read them.
        with self._subs_lock:
            self._detection_users += delta
            if self._detection_users > 0 and "detections" not in self._subs:
                self._subscribe("detections", keys.detections(self.robot), self._on_detection)
            elif self._detection_users == 0:
                self._unsubscribe("detections")

    def _start_camera(self) -> None:
        # A stop event of each start's own: an encoder of an earlier watcher still winding down
        # must not see the new start as its own.
        self._camera_stop = stop = threading.Event()
        self._need_detections(+1)
        self._subscribe("camera", keys.camera_image(self.robot), self._on_image)
        self._spawn(lambda: self._encode_forever(stop), f"mjpeg-{self.robot}")

    def _stop_camera(self) -> None:
        self._camera_stop.set()
        with self._image_ready:
            self._image_ready.notify_all()
        self._unsubscribe("camera")
        self._need_detections(-1)
        with self._lock:
            self._image, self._frame = None, None

    def _start_events(self) -> None:
        self._events_stop = stop = threading.Event()
        self._need_detections(+1)
        self._subscribe("joint_states", keys.joint_states(self.robot), self._on_joint_state)
        self._spawn(lambda: self._poll_scene_forever(stop), f"scene-{self.robot}")

    def _stop_events(self) -> None:
        self._events_stop.set()
        self._unsubscribe("joint_states")
        self._need_detections(-1)

    def _spawn(self, target, name: str) -> None:
        self._threads = [t for t in self._threads if t.is_alive()]
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    def close(self) -> None:
        self._camera_stop.set()
        self._events_stop.set()
        with self._image_ready:
            self._image_ready.notify_all()
        for name in list(self._subs):
            self._unsubscribe(name)
        for thread in self._threads:
            thread.join(timeout=2.0)

    # ------------------------------------------------------------ callbacks (Zenoh's threads)

    def _on_image(self, sample: zenoh.Sample) -> None:
        if sample.attachment is None:
            self.drops.drop("camera_image", "missing ImageHeader attachment")
            return
        header = decode(ImageHeader, sample.attachment, "camera_image", self.drops)
        if header is None:
            return
        payload = to_bytes(sample.payload)
        if len(payload) != header.intrinsics.width * header.intrinsics.height_px * 3:
            self.drops.drop("camera_image", f"{len(payload)} bytes do not match the header's size")
            return
        with self._image_ready:
            self._image = (payload, header)
            self._image_seq += 1
            self._image_ready.notify_all()

    def _on_detection(self, sample: zenoh.Sample) -> None:
        detection = decode(Detection, sample.payload, "detection", self.drops)
        if detection is not None:
            with self._lock:
                self._detection = detection

    def _on_joint_state(self, sample: zenoh.Sample) -> None:
        state = decode(JointState, sample.payload, "joint_state", self.drops)
        if state is None:
            return
        with self._lock:
            self._joint = state
            if len(state.end_effector) >= 2 and self._trail_gate.due():
                self._trail.add(state.end_effector[0], state.end_effector[1])

    # ------------------------------------------------------------ workers

    def _encode_forever(self, stop: threading.Event) -> None:
        seen = 0
        while not stop.is_set():
            with self._image_ready:
                self._image_ready.wait_for(
                    lambda: self._image_seq != seen or stop.is_set(),  # noqa: B023 - wait_for calls it now
                    timeout=0.5,
                )
                if stop.is_set() or self._image is None or self._image_seq == seen:
                    continue
                seen = self._image_seq
                (payload, header), detection = self._image, self._detection
            try:
                rgb = rgb_from_payload(
                    payload, header.intrinsics.width, header.intrinsics.height_px
                )
                jpeg = encode_jpeg(annotate(rgb, detection, self.scale), self.jpeg_quality)
            except Exception as exc:  # noqa: BLE001 - one bad frame must not end the stream
                self.drops.drop("camera_image", f"{type(exc).__name__}: {exc}")
                continue
            with self._lock:
                previous = self._frame.seq if self._frame else 0
                self._frame = Frame(previous + 1, jpeg, header.stamp)
                self.frames_encoded += 1

    def _poll_scene_forever(self, stop: threading.Event) -> None:
        while not stop.is_set():
            started = time.monotonic()
            try:
                scene = self._scene_poll(self.robot)
            except Exception as exc:  # noqa: BLE001 - a service restarting: keep the last scene
                log.debug("scene of %s: %s", self.robot, exc)
            else:
                with self._lock:
                    self._scene = scene
            stop.wait(max(0.0, self.scene_period - (time.monotonic() - started)))

    # ------------------------------------------------------------ what the routes read

    def jpeg_after(self, seq: int) -> Frame | None:
        """The newest encoded frame if it is newer than `seq`."""
        with self._lock:
            frame = self._frame
        return frame if frame is not None and frame.seq != seq else None

    def top_view(self) -> dict | None:
        """The arm's joints seen from above, the end effector, the joints; None before a joint state."""
        with self._lock:
            joint, detection, scene = self._joint, self._detection, self._scene
        if joint is None:
            return None
        arm = (
            detection.arm
            if detection is not None
            else ("planar2r" if len(joint.position) == 2 else None)
        )
        points = None
        if arm is not None:
            try:
                points = arm_points(arm, joint.position, scene.get("link_lengths") or ())
            except ValueError:
                points = None
        ee = (
            list(joint.end_effector[:2])
            if len(joint.end_effector) >= 2
            else (points[-1] if points else None)
        )
        return {
            "stamp": joint.stamp,
            "q": list(joint.position),
            "arm": points,
            "arm_kind": arm,
            "ee": ee,
            "holding": joint.holding,
        }

    def scene(self) -> dict:
        with self._lock:
            return {**self._scene, "path": self._trail.as_list()}


class LiveFeeds:
    """One `RobotFeed` per robot the gateway serves."""

    def __init__(
        self,
        session: zenoh.Session,
        robots: list[str],
        scene_poll: Callable[[str], dict],
        drops: DropCounter,
        **options,
    ) -> None:
        self.feeds = {
            robot: RobotFeed(session, robot, scene_poll, drops, **options) for robot in robots
        }

    def __getitem__(self, robot: str) -> RobotFeed:
        return self.feeds[robot]

    def close(self) -> None:
        for feed in self.feeds.values():
            feed.close()


def scene_snapshot(bus, robot: str) -> dict:
    """What the top view shows besides the arm, from sim_robot (objects, link lengths, the
    obstacles' footprints, the arm's contacts with them) and the loop (its current world target,
    the outcomes, where it reached, gave up and was blocked); the loop's part is left empty while
    it does not answer."""
    scene = bus.scene_state(robot)
    out = {
        "objects": [
            {"object_id": o.object_id, "position": list(o.position)} for o in scene.objects
        ],
        "link_lengths": list(scene.link_lengths),
        "obstacles": [obstacle_footprint(o) for o in scene.obstacles],
        "arm_contacts": scene.arm_contacts,
        "target": None,
        "outcomes": {},
        "done": [],
        "unreachable": [],
        "blocked": [],
        "loop_available": False,
    }
    try:
        loop = bus.loop_state(robot)
    except Exception as exc:  # noqa: BLE001 - ServiceUnavailable, RemoteError: the loop restarting
        log.debug("loop state of %s: %s", robot, exc)
        return out
    target = loop.last_world_target
    out.update(
        target=list(target) if target is not None else None,
        outcomes=dict(loop.outcomes),
        done=[list(p) for p in loop.done],
        unreachable=[list(p) for p in loop.unreachable],
        blocked=[list(p) for p in loop.blocked],
        loop_available=True,
    )
    return out
