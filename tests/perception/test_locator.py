"""Pure tier: colour segmentation and subpixel centroids on synthetic images."""

import cv2
import numpy as np
import pytest

from services.common.messages import CameraIntrinsics, ImageHeader
from services.perception.config import PerceptionSettings
from services.perception.locator import (
    OVERSIZE_AREA,
    ColourRange,
    Locator,
    detect,
    image_from_bytes,
)

TABLE = (198, 198, 194)


def image(width: int = 128, height: int = 128) -> np.ndarray:
    return np.full((height, width, 3), TABLE, np.uint8)


def image_header(intrinsics: CameraIntrinsics, **fields) -> ImageHeader:
    """An image's header at stamp 1.0 for arm0 (joints [0.0] unless given)."""
    values = {"stamp": 1.0, "render_started": 0.99, "trace_id": "t1", "robot": "arm0"}
    return ImageHeader(**{"joint_position": [0.0], **values, **fields}, intrinsics=intrinsics)


def disc(img: np.ndarray, centre: tuple[float, float], radius: float, colour=(200, 0, 0)) -> None:
    # Drawn at 1/16 pixel precision, so the true centroid is known to subpixel accuracy.
    shift = 4
    cv2.circle(
        img,
        (round(centre[0] * 16), round(centre[1] * 16)),
        round(radius * 16),
        colour,
        -1,
        lineType=cv2.LINE_8,
        shift=shift,
    )


def test_no_object_gives_an_empty_list():
    assert Locator().locate(image()) == []
    grey_and_blue = image()
    disc(grey_and_blue, (60, 60), 8, colour=(0, 0, 200))
    assert Locator().locate(grey_and_blue) == []


def test_two_objects_are_both_reported_largest_first_with_subpixel_centroids():
    img = image()
    disc(img, (30.25, 40.5), 5)
    disc(img, (90.75, 80.125), 9)
    blobs = Locator().locate(img)
    assert len(blobs) == 2
    assert blobs[0].area_px > blobs[1].area_px
    assert blobs[0].pixel == pytest.approx((90.75, 80.125), abs=0.15)
    assert blobs[1].pixel == pytest.approx((30.25, 40.5), abs=0.15)
    assert not blobs[0].partial and not blobs[1].partial
    assert blobs[0].area_px == pytest.approx(np.pi * 81, rel=0.1)


def test_partly_visible_object_is_reported_as_partial():
    img = image()
    disc(img, (2.0, 64.0), 7)  # cut by the left border
    disc(img, (64.0, 64.0), 7)
    blobs = Locator().locate(img)
    assert [b.partial for b in blobs] == [False, True]
    assert blobs[1].pixel[0] > 2.0  # the visible part's centroid lies inside the image


def test_a_blob_far_larger_than_an_object_can_look_is_not_one():
    # 110 px focal length at 0.35 m: a 2 cm object is a disc of ~6.3 px radius (126 px).
    k = CameraIntrinsics(width=128, height_px=128, fx=110.0, fy=110.0, cx=63.5, cy=63.5, depth=0.35)
    header = image_header(k)
    img = image()
    disc(img, (40.0, 40.0), 6.3)  # the object
    disc(img, (60.0, 64.0), 6.3 * 1.9)  # nearer the camera in an oblique view: still an object
    cv2.rectangle(img, (80, 70), (127, 127), (217, 48, 54), -1)  # an arm's red link, 48 × 58 px
    sized = Locator(object_radius_m=0.02)
    assert sized.largest_area_px(k) == pytest.approx(
        OVERSIZE_AREA * np.pi * (0.02 * 110 / 0.35) ** 2
    )
    found = detect(img, header, sized, received=1.0)
    assert [o.pixel for o in found.objects] == [
        pytest.approx([60.0, 64.0], abs=0.2),
        pytest.approx([40.0, 40.0], abs=0.2),
    ]
    assert sized.oversized == 1
    # Without the objects' size every blob of the colour is one, the link the largest.
    unsized = detect(img, header, Locator(), received=1.0)
    assert len(unsized.objects) == 3 and unsized.objects[0].partial


def test_both_ends_of_the_red_hue_range_are_found_and_specks_are_ignored():
    img = image()
    disc(img, (30, 30), 6, colour=(220, 0, 30))  # hue ≈ 176 (magenta side of red)
    disc(img, (90, 90), 6, colour=(220, 30, 0))  # hue ≈ 4
    img[5, 100] = (255, 0, 0)  # one stray red pixel
    blobs = Locator(min_area_px=4).locate(img)
    assert len(blobs) == 2


def test_settings_make_the_colour_range_and_reject_bad_bounds():
    s = PerceptionSettings(hue_ranges=[[100, 130]], saturation_min=80)
    assert s.colour_range() == ColourRange(
        hue_ranges=((100, 130),), saturation_min=80, value_min=60
    )
    img = image()
    disc(img, (64, 64), 8, colour=(0, 0, 200))  # blue: hue 120
    assert len(Locator(s.colour_range()).locate(img)) == 1
    with pytest.raises(ValueError, match="hue_ranges"):
        PerceptionSettings(hue_ranges=[[130, 100]])
    with pytest.raises(ValueError, match="hue_ranges"):
        PerceptionSettings(hue_ranges=[[0, 200]])


def test_image_from_bytes_checks_the_byte_count():
    raw = image(16, 8).tobytes()
    assert image_from_bytes(raw, 16, 8).shape == (8, 16, 3)
    with pytest.raises(ValueError, match="expected 384"):
        image_from_bytes(raw[:-1], 16, 8)
    with pytest.raises(ValueError, match="image: expected H×W×3 uint8"):
        Locator().locate(np.zeros((8, 8), np.uint8))


# ---------------------------------------------------------------- an oblique view


def _oblique_disc_image(tilt_deg: float, centre_world=(0.4, 0.05), radius=0.02):
    """A flat red disc on the table as a camera 0.12 m above it sees it, its optical axis on the
    disc's centre, `tilt_deg` off the vertical (`tool_camera.viewing`): drawn as the polygon of
    256 rim points projected into the image at 1/16 pixel. (image, header, eye, rotation)."""
    from services.kinematics import tool_camera

    pose = tool_camera.viewing([*centre_world, 0.0], 0.12, np.radians(tilt_deg), 0.0)
    eye, rotation = pose[:3, 3], pose[:3, :3]
    depth = tool_camera.camera_depth(eye, rotation)
    intrinsics = CameraIntrinsics(
        width=128,
        height_px=128,
        fx=110.85,
        fy=110.85,
        cx=63.5,
        cy=63.5,
        depth=depth,
        table_normal=rotation[2, :].tolist(),
    )
    angles = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    rim = np.column_stack(
        [
            centre_world[0] + radius * np.cos(angles),
            centre_world[1] + radius * np.sin(angles),
            np.zeros_like(angles),
        ]
    )
    cam = (rim - eye) @ rotation  # camera frame: x up in the image, y left, looking down −z
    point_cam = cam[:, :2] * (depth / -cam[:, 2:3])
    u = intrinsics.cx - intrinsics.fx * point_cam[:, 1] / depth
    v = intrinsics.cy - intrinsics.fy * point_cam[:, 0] / depth
    img = image()
    polygon = np.round(np.column_stack([u, v]) * 16).astype(np.int32)
    cv2.fillPoly(img, [polygon], (200, 0, 0), lineType=cv2.LINE_8, shift=4)
    header = image_header(intrinsics, joint_position=[0.0] * 5, arm="kuka_iiwa")
    return img, header, eye, rotation


@pytest.mark.parametrize("tilt_deg", [30.0, 45.0])
def test_an_oblique_view_reports_the_flat_objects_centre_on_the_table(tilt_deg):
    """Seen obliquely a flat disc's near half looks larger than its far half: its image centroid
    lies about a millimetre short of its centre. With the table's normal in the header the
    detection takes the centroid on the table (`outline_centroid`)."""
    from services.kinematics import tool_camera

    img, header, eye, rotation = _oblique_disc_image(tilt_deg)
    depth = header.intrinsics.depth

    def on_table(detection) -> np.ndarray:
        (found,) = detection.objects
        return tool_camera.table_point(eye, rotation, found.position, depth)[:2]

    corrected = on_table(detect(img, header, Locator(), received=1.0))
    upright = header.model_copy(
        update={"intrinsics": header.intrinsics.model_copy(update={"table_normal": None})}
    )
    image_centroid = on_table(detect(img, upright, Locator(), received=1.0))
    # 1.4 mm (30°) and 1.8 mm (45°) short from the image centroid; 0.1 and 0.17 mm from the
    # table's, what is left being the outline's pixels.
    assert np.hypot(*(image_centroid - [0.4, 0.05])) > 1e-3
    assert np.hypot(*(corrected - [0.4, 0.05])) < 2.5e-4
