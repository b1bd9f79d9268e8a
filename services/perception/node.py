"""The perception node: camera_image(robot) → detections(robot), one Detection per image.

An image whose ImageHeader attachment is missing or malformed, or whose byte count does not match
the header's size, is dropped and counted under `camera_image`; the node keeps running.

With the CNN locator, a `LocatorNotice` (`keys.PERCEPTION_LOCATORS`: a locator job made a new
locator current) is loaded on a thread of its own and then served from the next image on, with
no restart; one that cannot be loaded is dropped and counted under `locators`, and the old one
stays. `keys.perception_locator(robot)` answers the `LocatorState` (which locator is served).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh

from services.common import keys
from services.common.codec import decode, encode, to_bytes
from services.common.messages import ImageHeader, LocatorNotice, LocatorState
from services.common.runtime import ServiceRuntime
from services.perception.config import PerceptionSettings
from services.perception.locator import Locator, detect, image_from_bytes

log = logging.getLogger(__name__)

SERVICE = "perception"
KIND = "camera_image"


class PerceptionNode:
    def __init__(
        self,
        settings: PerceptionSettings,
        session: zenoh.Session,
        runtime: ServiceRuntime,
        locator=None,
    ) -> None:
        self.settings = settings
        self.session = session
        self.runtime = runtime
        self.robot = settings.robot_id
        self.locator = locator if locator is not None else locator_for(settings)
        self.publisher: zenoh.Publisher | None = None
        self.reloads = 0
        self._loader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="locator-load")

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
                rgb = image_from_bytes(
                    to_bytes(sample.payload), header.intrinsics.width, header.intrinsics.height_px
                )
            except ValueError as exc:
                self.runtime.drops.drop(KIND, str(exc))
                return
            started = time.perf_counter()
            oversized = self.locator.oversized
            detection = detect(rgb, header, self.locator, received)
            detect_ms = (time.perf_counter() - started) * 1000.0
            if self.locator.oversized != oversized:
                self.runtime.count("blobs_oversized", self.locator.oversized - oversized)
            if self.publisher is not None:
                self.publisher.put(encode(detection))
            self.runtime.count("detections")
            if detection.objects:
                self.runtime.count("detections_with_objects")
            self.runtime.record_latency("detect", detect_ms)
            self.runtime.record_latency("image_transit", (received - header.stamp) * 1000.0)
        except Exception as exc:  # noqa: BLE001 - a callback must never raise
            self.runtime.drops.drop(KIND, f"{type(exc).__name__}: {exc}")

    def on_locator_notice(self, sample: zenoh.Sample) -> None:
        notice = decode(LocatorNotice, sample.payload, "locators", self.runtime.drops)
        if notice is not None and self.settings.locator == "cnn":
            # Loading takes tens of milliseconds: not on the thread that delivers the images.
            self._loader.submit(self.reload, notice.locator_id)

    def reload(self, locator_id: str) -> bool:
        """Serve the stored locator `locator_id` from the next image on; False (counted) when it
        cannot be loaded, and the current one stays."""
        try:
            fresh = locator_for(self.settings, locator_id)
        except Exception as exc:  # noqa: BLE001 - a bad locator must not stop the node
            self.runtime.drops.drop(
                "locators", f"locator {locator_id}: {type(exc).__name__}: {exc}"
            )
            log.error("cannot serve locator %s: %s", locator_id, exc)
            return False
        self.locator = fresh  # one assignment: each image reads the attribute once
        self.reloads += 1
        self.runtime.count("locator_reloads")
        log.info("perception %s now serves locator %s", self.robot, locator_id)
        return True

    def state(self) -> LocatorState:
        locator = self.locator
        return LocatorState(
            robot=self.robot,
            kind=self.settings.locator,
            locator_id=getattr(locator, "locator_id", None),
            threshold=getattr(locator, "threshold", None),
            reloads=self.reloads,
        )

    def _on_state(self, query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, encode(self.state()))
        except Exception as exc:  # noqa: BLE001
            log.warning("locator state reply failed: %s", exc)

    def run(self, stop: threading.Event) -> None:
        # express: a detection is latency-critical and small, so it goes out unbatched.
        self.publisher = self.session.declare_publisher(keys.detections(self.robot), express=True)
        # indirect=False: the callback runs on Zenoh's receiving thread, with no hand-off to another.
        subscriber = self.session.declare_subscriber(
            keys.camera_image(self.robot), zenoh.handlers.Callback(self.on_image, indirect=False)
        )
        notices = self.session.declare_subscriber(keys.PERCEPTION_LOCATORS, self.on_locator_notice)
        queryable = self.session.declare_queryable(
            keys.perception_locator(self.robot), self._on_state
        )
        log.info("perception %s running", self.robot)
        self.runtime.freeze_startup_heap()
        try:
            stop.wait()
        finally:
            self._loader.shutdown(wait=False, cancel_futures=True)
            for entity in (subscriber, notices, queryable, self.publisher):
                with contextlib.suppress(Exception):  # the session may be closing
                    entity.undeclare()
            self.publisher = None


def locator_for(settings: PerceptionSettings, locator_id: str | None = None):
    """The locator `settings.locator` names; for `cnn` the stored one `locator_id` (default: the
    current one; LookupError when none is stored, ValueError when it does not match its JSON)."""
    if settings.locator == "blob":
        return Locator(settings.colour_range(), settings.min_area_px, settings.object_radius_m)
    # torch and onnxruntime: only when needed
    from services.perception.cnn_locator import CnnLocator

    return CnnLocator(
        settings.locators(),
        threshold=settings.cnn_threshold,
        object_radius_m=settings.object_radius_m,
        runtime=settings.cnn_runtime,
        locator_id=locator_id,
    )


def run(
    settings: PerceptionSettings, session: zenoh.Session, stop: threading.Event, locator=None
) -> None:
    """The node until `stop` is set."""
    with ServiceRuntime(session, SERVICE, settings.instance) as runtime:
        PerceptionNode(settings, session, runtime, locator).run(stop)
