"""Finds objects of one colour in an rgb8 image: HSV threshold, blobs, subpixel centroids.

Defined answers: no object → an empty list; several → all of them, largest first; an object cut
by the image border → reported with `partial=True` (its centroid is the visible part's, so biased).
Given the objects' size (`Locator(object_radius_m=...)`), a blob of the colour far larger than an
object can look from the camera's depth is not one (`OVERSIZE_AREA`): a part of the arm itself in
that colour, as the xArm6's red links are in view when it looks down near its base.

Each blob is an outer contour of the colour mask; its centroid is the ratio of first to zeroth
image moments (m10/m00, m01/m00) over the blob's pixels (the contour's filled interior, less any
holes). Moments of the contour polygon itself would pass through the boundary pixels' centres and
lose about half a pixel all around: too much area for the 7-pixel-radius discs the camera sees.
Contours and per-blob moments cost a few µs; OpenCV's connected components with statistics, which
answers the same numbers, took 110 µs on a 128×128 image here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.common.messages import DetectedObject, Detection, ImageHeader
from services.perception.camera_model import back_project, outline_centroid


@dataclass(frozen=True)
class ColourRange:
    """OpenCV HSV bounds (hue 0..179, saturation and value 0..255); hue ranges may wrap red."""

    hue_ranges: tuple[tuple[int, int], ...] = ((0, 10), (170, 179))
    saturation_min: int = 120
    value_min: int = 60

    def __post_init__(self) -> None:
        if not self.hue_ranges:
            raise ValueError("hue_ranges: at least one range is needed")
        for lo, hi in self.hue_ranges:
            if not 0 <= lo <= hi <= 179:
                raise ValueError(f"hue_ranges: ({lo}, {hi}) must satisfy 0 ≤ low ≤ high ≤ 179")
        if not (0 <= self.saturation_min <= 255 and 0 <= self.value_min <= 255):
            raise ValueError("saturation_min and value_min must be within 0..255")


@dataclass(frozen=True)
class Blob:
    pixel: tuple[float, float]
    """Subpixel centroid (u, v) in pixel-index coordinates (column, row)."""
    area_px: float
    partial: bool
    """The blob touches the image border."""
    bbox: tuple[int, int, int, int]
    """(u, v, width, height) in pixels."""
    outline: np.ndarray | None = field(default=None, compare=False, repr=False)
    """(K, 2) pixels (u, v) of its outer contour, where the locator traced one."""


OVERSIZE_AREA = 4.0
"""A blob above this many times an object's area as seen straight down from the camera's depth
(π (r fx / depth)(r fy / depth); the largest of the scene's shapes covers about that much) is not
an object. The margin covers an object nearer the camera in an oblique view (twice as large
across). Taken for an object, such a blob — the arm's own link — would be the loop's next goal
once the real one is reached, and the camera would chase the arm that carries it."""


class Locator:
    def __init__(
        self,
        colour: ColourRange | None = None,
        min_area_px: float = 4.0,
        object_radius_m: float | None = None,
    ) -> None:
        self.colour = colour or ColourRange()
        self.min_area_px = min_area_px
        self.object_radius_m = object_radius_m
        """The objects' radius (m), for `OVERSIZE_AREA`; None: blobs of any size are objects."""
        self.oversized = 0
        """Blobs left out by `detect` for their size, since this locator was made."""
        self._bounds = [
            (
                np.array([lo, self.colour.saturation_min, self.colour.value_min], np.uint8),
                np.array([hi, 255, 255], np.uint8),
            )
            for lo, hi in self.colour.hue_ranges
        ]

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        """255 where the pixel has the object's colour, else 0."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"image: expected H×W×3 uint8, got {rgb.shape} {rgb.dtype}")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        lo, hi = self._bounds[0]
        mask = cv2.inRange(hsv, lo, hi)
        for lo, hi in self._bounds[1:]:
            mask |= cv2.inRange(hsv, lo, hi)
        return mask

    def largest_area_px(self, intrinsics) -> float:
        """The area above which a blob is not an object, for a camera with these intrinsics."""
        if self.object_radius_m is None:
            return math.inf
        r = self.object_radius_m / intrinsics.depth
        return OVERSIZE_AREA * math.pi * (r * intrinsics.fx) * (r * intrinsics.fy)

    def locate(self, rgb: np.ndarray) -> list[Blob]:
        """Every blob of at least `min_area_px` pixels, largest first."""
        mask = self.mask(rgb)
        height, width = mask.shape
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        blobs = []
        for contour in contours:
            u0, v0, w, h = cv2.boundingRect(contour)
            region = np.zeros((h, w), np.uint8)
            cv2.drawContours(region, [contour], -1, 255, thickness=cv2.FILLED, offset=(-u0, -v0))
            region &= mask[v0 : v0 + h, u0 : u0 + w]  # holes stay holes
            m = cv2.moments(region, binaryImage=True)
            area = m["m00"]
            if area < self.min_area_px or area <= 0:
                continue
            partial = u0 == 0 or v0 == 0 or u0 + w == width or v0 + h == height
            pixel = (u0 + m["m10"] / area, v0 + m["m01"] / area)
            blobs.append(
                Blob(
                    pixel=pixel,
                    area_px=float(area),
                    partial=partial,
                    bbox=(u0, v0, w, h),
                    outline=contour[:, 0, :],
                )
            )
        blobs.sort(key=lambda b: (-b.area_px, b.pixel[1], b.pixel[0]))
        return blobs


# ---------------------------------------------------------------- one image → one Detection


def image_from_bytes(raw: bytes, width: int, height: int) -> np.ndarray:
    """The H×W×3 uint8 view of raw rgb8 bytes; ValueError when the byte count does not match."""
    expected = width * height * 3
    if len(raw) != expected:
        raise ValueError(
            f"payload: {len(raw)} bytes, expected {expected} for {width}×{height} rgb8"
        )
    return np.frombuffer(raw, dtype=np.uint8).reshape(height, width, 3)


def detect(rgb: np.ndarray, header: ImageHeader, locator: Locator, received: float) -> Detection:
    """The Detection of one image: every blob back-projected to camera-frame (x, y) on the table."""
    intrinsics = header.intrinsics
    if rgb.shape != (intrinsics.height_px, intrinsics.width, 3):
        raise ValueError(
            f"image: shape {rgb.shape} does not match the header's {intrinsics.width}×{intrinsics.height_px}"
        )
    blobs = locator.locate(rgb)
    if blobs and blobs[0].area_px > (largest := locator.largest_area_px(intrinsics)):
        kept = [b for b in blobs if b.area_px <= largest]
        locator.oversized += len(blobs) - len(kept)
        blobs = kept
    objects = []
    if blobs:
        positions = back_project(np.array([b.pixel for b in blobs]), intrinsics)
        for i, blob in enumerate(blobs):
            # An oblique view: the centroid on the table, not the image's (`outline_centroid`);
            # a blob cut by the image border has no whole outline to take it from.
            if blob.outline is not None and not blob.partial:
                on_table = outline_centroid(blob.outline, intrinsics)
                if on_table is not None:
                    positions[i] = on_table
        objects = [
            DetectedObject(
                position=positions[i].tolist(),
                pixel=list(b.pixel),
                area_px=b.area_px,
                partial=b.partial,
            )
            for i, b in enumerate(blobs)
        ]
    return Detection(
        stamp=header.stamp,
        render_started=header.render_started,
        received=received,
        detected=time.time(),
        trace_id=header.trace_id,
        robot=header.robot,
        joint_position=header.joint_position,
        objects=objects,
        arm=header.arm,
        depth=header.intrinsics.depth,
    )
