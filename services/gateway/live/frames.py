"""Camera frames for the console: raw rgb8 → annotated, upscaled BGR → JPEG → MJPEG part.

Pure numpy + OpenCV; no transport. The detection drawn on a frame is the newest one the gateway
has, which lags its image by the perception stage (a few ms): at 30 frames/s it is the same
image's or the one before.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from services.common.messages import Detection

MJPEG_BOUNDARY = "pinnbotframe"
MJPEG_MEDIA_TYPE = f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}"

OBJECT_BGR = (255, 200, 0)
"""Every detected object: a cyan ring."""
TARGET_BGR = (0, 0, 255)
"""The chosen target (the loop acts on the largest object, `objects[0]`): a red ring and cross."""
TEXT_BGR = (255, 255, 255)


def rgb_from_payload(payload: bytes, width: int, height: int) -> np.ndarray:
    """The H×W×3 uint8 view of an rgb8 payload; ValueError when its size does not match."""
    expected = width * height * 3
    if len(payload) != expected:
        raise ValueError(f"image: {len(payload)} bytes, expected {width}×{height}×3 = {expected}")
    return np.frombuffer(payload, dtype=np.uint8).reshape(height, width, 3)


def annotate(rgb: np.ndarray, detection: Detection | None, scale: int = 4) -> np.ndarray:
    """A BGR copy of `rgb`, `scale` times larger (nearest pixel: the camera's pixels stay sharp),
    with each detected object ringed and the chosen target marked."""
    if scale < 1:
        raise ValueError(f"scale: must be at least 1, got {scale}")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if scale > 1:
        bgr = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if detection is None:
        return bgr
    for i, obj in enumerate(detection.objects):
        # Pixel-index coordinates: the centre of pixel (u, v) is at scale·(u + ½) when upscaled.
        cx, cy = ((np.asarray(obj.pixel, dtype=float) + 0.5) * scale).round().astype(int)
        radius = max(round(np.sqrt(obj.area_px / np.pi) * scale) + 6, 8)
        colour = TARGET_BGR if i == 0 else OBJECT_BGR
        cv2.circle(bgr, (int(cx), int(cy)), radius, colour, 2, cv2.LINE_AA)
        if i == 0:
            arm = radius + 6
            cv2.line(
                bgr, (int(cx) - arm, int(cy)), (int(cx) + arm, int(cy)), colour, 1, cv2.LINE_AA
            )
            cv2.line(
                bgr, (int(cx), int(cy) - arm), (int(cx), int(cy) + arm), colour, 1, cv2.LINE_AA
            )
            cv2.putText(
                bgr,
                "target",
                (int(cx) + radius + 4, int(cy) - 4),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                colour,
                1,
                cv2.LINE_AA,
            )
    label = f"{len(detection.objects)} object{'s' if len(detection.objects) != 1 else ''}"
    cv2.putText(bgr, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, TEXT_BGR, 1, cv2.LINE_AA)
    return bgr


def encode_jpeg(bgr: np.ndarray, quality: int = 80) -> bytes:
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("image: JPEG encoding failed")
    return buf.tobytes()


def mjpeg_part(jpeg: bytes) -> bytes:
    """One part of a `multipart/x-mixed-replace` stream."""
    head = (
        f"--{MJPEG_BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
    ).encode()
    return head + jpeg + b"\r\n"


class Decimator:
    """Lets through at most `rate_hz` events a second: the console needs 25 of the 200 joint
    states a second, and anything more is CPU the shared machine does not have."""

    def __init__(self, rate_hz: float, clock=time.monotonic) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz: must be > 0, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._next = float("-inf")

    def due(self) -> bool:
        now = self._clock()
        if now < self._next:
            return False
        # From the due time, so that the rate holds when calls come a little late; after a pause
        # (more than a period late) from now, so that the pause is not followed by a burst.
        self._next = (
            now + self.period if now - self._next > self.period else self._next + self.period
        )
        return True
