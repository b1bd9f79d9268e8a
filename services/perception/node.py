"""The perception node: camera_image(robot) → detections(robot), one Detection per image.

An image whose ImageHeader attachment is missing or malformed, or whose byte count does not match
the header's size, is dropped and counted under `camera_image`; the node keeps running.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from services.common import keys
from services.common.codec import decode, encode, to_bytes
from services.common.messages import ImageHeader
from services.common.runtime import ServiceRuntime
from services.perception.config import PerceptionSettings
from services.perception.locator import Locator, detect, image_from_bytes

log = logging.getLogger(__name__)

SERVICE = "perception"
KIND = "camera_image"


class PerceptionNode:
    def __init__(self, settings: PerceptionSettings, session: zenoh.Session, runtime: ServiceRuntime, locator=None) -> None:
        self.settings = settings
        self.session = session
        self.runtime = runtime
        self.robot = settings.robot_id
        self.locator = locator if locator is not None else locator_for(settings)
        self.publisher: zenoh.Publisher | None = None

    def on_image(self, sample: zenoh.Sample) -> None:
        received = time.time()
        try:
            if sample.attachment is None:
                self.runtime.drops.drop(KIND, "missing ImageHeader attachment")
                return
            header = decode(ImageHeader, sample.attachment, KIND, self.runtime.drops)
            if header is None:
                return
            if header.robot != self.robot:
                self.runtime.count("camera_image_other_robot")
                return
            try:
                rgb = image_from_bytes(to_bytes(sample.payload), header.intrinsics.width, header.intrinsics.height_px)
            except ValueError as exc:
                self.runtime.drops.drop(KIND, str(exc))
                return
            started = time.perf_counter()
            detection = detect(rgb, header, self.locator, received)
            detect_ms = (time.perf_counter() - started) * 1000.0
            if self.publisher is not None:
                self.publisher.put(encode(detection))
            self.runtime.count("detections")
            if detection.objects:
                self.runtime.count("detections_with_objects")
            self.runtime.record_latency("detect", detect_ms)
            self.runtime.record_latency("image_transit", (received - header.stamp) * 1000.0)
        except Exception as exc:  # noqa: BLE001 - a callback must never raise
            self.runtime.drops.drop(KIND, f"{type(exc).__name__}: {exc}")

    def run(self, stop: threading.Event) -> None:
        # express: a detection is latency-critical and small, so it goes out unbatched.
        self.publisher = self.session.declare_publisher(keys.detections(self.robot), express=True)
        # indirect=False: the callback runs on Zenoh's receiving thread, with no hand-off to another.
        subscriber = self.session.declare_subscriber(
            keys.camera_image(self.robot), zenoh.handlers.Callback(self.on_image, indirect=False)
        )
        log.info("perception %s running", self.robot)
        self.runtime.freeze_startup_heap()
        try:
            stop.wait()
        finally:
            for entity in (subscriber, self.publisher):
                try:
                    entity.undeclare()
                except Exception:  # noqa: BLE001 - the session may be closing
                    pass
            self.publisher = None


def locator_for(settings: PerceptionSettings):
    """The locator `settings.locator` names; for `cnn` the current stored one (LookupError when
    none is stored, ValueError when it does not match its JSON)."""
    if settings.locator == "blob":
        return Locator(settings.colour_range(), settings.min_area_px)
    from services.perception.cnn_locator import CnnLocator  # torch and onnxruntime: only when needed
    return CnnLocator(
        settings.locators(),
        threshold=settings.cnn_threshold,
        object_radius_m=settings.object_radius_m,
        runtime=settings.cnn_runtime,
    )


def run(settings: PerceptionSettings, session: zenoh.Session, stop: threading.Event, locator=None) -> None:
    """The node until `stop` is set."""
    with ServiceRuntime(session, SERVICE, settings.instance) as runtime:
        PerceptionNode(settings, session, runtime, locator).run(stop)
