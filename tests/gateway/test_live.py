"""The console's live streams: the pure parts (annotation, JPEG, MJPEG framing, decimation, the
arm's top view), then a robot's feed on a real Zenoh session (transport tier): it subscribes only
while watched, encodes each image once, and drops and counts what it cannot read."""

from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np
import pytest

from services.common import keys
from services.common.codec import DropCounter
from services.common.messages import (
    CameraIntrinsics,
    DetectedObject,
    Detection,
    ImageHeader,
    JointState,
    LoopState,
    Obstacle,
    SceneObject,
    SceneState,
)
from services.gateway.bus_query import ServiceUnavailable
from services.gateway.live.feeds import RobotFeed, scene_snapshot
from services.gateway.live.frames import (
    MJPEG_BOUNDARY,
    Decimator,
    annotate,
    encode_jpeg,
    mjpeg_part,
    rgb_from_payload,
)
from services.gateway.live.topview import Trail, arm_points, obstacle_footprint
from services.kinematics.planar2r import Planar2R
from services.kinematics.tool_camera import arm_chain
from tests.conftest import wait_until

W = H = 32


def detection(pixels: list[tuple[float, float]], arm: str = "planar2r", q=(0.1, 0.2)) -> Detection:
    return Detection(
        stamp=1.0,
        render_started=0.99,
        received=1.001,
        detected=1.002,
        trace_id="t",
        robot="arm0",
        joint_position=list(q),
        arm=arm,
        objects=[DetectedObject(position=[0.0, 0.0], pixel=list(p), area_px=12.0) for p in pixels],
    )


def header(stamp: float = 1.0, width: int = W, height: int = H) -> ImageHeader:
    return ImageHeader(
        stamp=stamp,
        render_started=stamp - 0.001,
        trace_id="t",
        robot="arm0",
        joint_position=[0.1, 0.2],
        intrinsics=CameraIntrinsics(
            width=width, height_px=height, fx=100, fy=100, cx=16, cy=16, depth=0.3
        ),
    )


# ---------------------------------------------------------------- frames


def test_the_payload_becomes_an_image_of_the_headers_size_or_is_refused():
    rgb = rgb_from_payload(bytes(range(256)) * (W * H * 3 // 256), W, H)
    assert rgb.shape == (H, W, 3) and rgb[0, 0].tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="bytes, expected 32×32×3"):
        rgb_from_payload(b"\x00" * 10, W, H)


def test_annotation_rings_every_object_and_marks_the_target_in_red():
    rgb = np.zeros((H, W, 3), np.uint8)
    out = annotate(rgb, detection([(8.0, 8.0), (24.0, 20.0)]), scale=4)
    assert out.shape == (H * 4, W * 4, 3)
    # The target (objects[0]) is ringed red (BGR), the other cyan; the centres stay dark.
    ring_target = out[int(8.5 * 4) - 9 : int(8.5 * 4) + 10, int(8.5 * 4) - 9 : int(8.5 * 4) + 10]
    assert (ring_target[..., 2] > 200).any() and not (ring_target[..., 0] > 200).any()
    ring_other = out[int(20.5 * 4) - 9 : int(20.5 * 4) + 10, int(24.5 * 4) - 9 : int(24.5 * 4) + 10]
    assert (ring_other[..., 0] > 200).any()
    assert out[int(20.5 * 4), int(24.5 * 4)].tolist() == [0, 0, 0]


def test_without_a_detection_the_frame_is_the_camera_image_upscaled_in_bgr():
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[3, 5] = (255, 0, 0)
    out = annotate(rgb, None, scale=2)
    assert out.shape == (2 * H, 2 * W, 3)
    assert out[6:8, 10:12].reshape(-1, 3).tolist() == [[0, 0, 255]] * 4


def test_jpeg_decodes_back_to_the_frame_and_the_mjpeg_part_frames_it():
    bgr = np.full((64, 64, 3), (10, 120, 240), np.uint8)
    jpeg = encode_jpeg(bgr, quality=90)
    back = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(back.astype(int) - bgr).max() <= 4
    part = mjpeg_part(jpeg)
    head, body = part.split(b"\r\n\r\n", 1)
    assert (
        head.startswith(f"--{MJPEG_BOUNDARY}\r\n".encode()) and b"Content-Type: image/jpeg" in head
    )
    assert f"Content-Length: {len(jpeg)}".encode() in head and body == jpeg + b"\r\n"


def test_the_decimator_passes_the_rate_asked_for_and_no_burst_after_a_pause():
    now = [0.0]
    gate = Decimator(25.0, clock=lambda: now[0])
    passed = 0
    for _ in range(1000):  # 200 Hz for 5 s
        passed += gate.due()
        now[0] += 0.005
    assert passed == pytest.approx(125, abs=1)
    now[0] += 3.0  # a pause, then the 200 Hz again
    burst = 0
    for _ in range(8):  # 40 ms: one period of 25 Hz and a bit
        burst += gate.due()
        now[0] += 0.005
    assert burst == 1
    with pytest.raises(ValueError, match="rate_hz"):
        Decimator(0)


# ---------------------------------------------------------------- top view


def test_the_planar_arm_is_base_elbow_and_the_fk_end_effector():
    q = [0.4, -0.9]
    points = arm_points("planar2r", q, [0.5, 0.4])
    arm = Planar2R(0.5, 0.4)
    assert points[0] == [0.0, 0.0]
    assert points[1] == pytest.approx(list(arm.elbow(np.array(q))))
    assert points[2] == pytest.approx(list(arm.fk(np.array(q))))
    with pytest.raises(ValueError, match="2 joints"):
        arm_points("planar2r", [0.1, 0.2, 0.3], [0.5, 0.4])


def test_a_spatial_arm_is_the_top_projection_of_its_joint_frames():
    chain = arm_chain("kuka_iiwa")
    q = chain.mid_pose() + 0.3
    points = arm_points("kuka_iiwa", q)
    assert len(points) == chain.dof + 2
    tip = chain.fk(q)
    assert points[-1] == pytest.approx([tip[0, 3], tip[1, 3]])
    frames, _ = chain.joint_frames(q)
    assert points[3] == pytest.approx([frames[2][0, 3], frames[2][1, 3]])
    with pytest.raises(ValueError, match="7 joints"):
        arm_points("kuka_iiwa", [0.0, 0.0])
    with pytest.raises(ValueError, match="unknown"):
        arm_points("scara", [0.0, 0.0])


def test_the_trail_keeps_points_that_moved_and_only_the_newest():
    trail = Trail(keep=3, min_step_m=0.01)
    assert trail.add(0.0, 0.0) and not trail.add(0.005, 0.0) and trail.add(0.02, 0.0)
    assert not trail.add(math.nan, 0.0)
    trail.add(0.04, 0.0)
    trail.add(0.06, 0.0)
    assert trail.as_list() == [[0.02, 0.0], [0.04, 0.0], [0.06, 0.0]]


# ---------------------------------------------------------------- obstacles seen from above


def _yaw(angle: float) -> list[float]:
    return [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)]


def _about(axis: str, angle: float) -> list[float]:
    q = [0.0, 0.0, 0.0, math.cos(angle / 2)]
    q["xyz".index(axis)] = math.sin(angle / 2)
    return q


def _signed_area(points) -> float:
    return 0.5 * sum(
        x0 * y1 - x1 * y0
        for (x0, y0), (x1, y1) in zip(points, points[1:] + points[:1], strict=True)
    )


def test_an_upright_box_is_its_rectangle_turned_by_its_yaw_counter_clockwise():
    box = Obstacle(
        shape="box",
        position=[0.4, -0.2, 0.15],
        size=[0.2, 0.1, 0.3],
        orientation=_yaw(math.radians(30)),
        obstacle_id="obs1",
    )
    footprint = obstacle_footprint(box)
    assert footprint["kind"] == "polygon" and footprint["obstacle_id"] == "obs1"
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    # Hand-turned corners: (±0.1, ±0.05) by 30°, about the centre.
    expected = sorted(
        (round(0.4 + c * dx - s * dy, 6), round(-0.2 + s * dx + c * dy, 6))
        for dx in (-0.1, 0.1)
        for dy in (-0.05, 0.05)
    )
    assert sorted((round(x, 6), round(y, 6)) for x, y in footprint["points"]) == expected
    assert _signed_area(footprint["points"]) == pytest.approx(0.2 * 0.1)  # > 0: counter-clockwise
    assert footprint["z"] == pytest.approx([0.0, 0.3])
    assert footprint["position"] == [0.4, -0.2, 0.15] and footprint["size"] == [0.2, 0.1, 0.3]


def test_a_box_on_its_side_shows_another_face_and_a_tilted_one_its_outline():
    side = obstacle_footprint(
        Obstacle(
            shape="box",
            position=[0.0, 0.5, 0.2],
            size=[0.2, 0.1, 0.4],
            orientation=_about("x", math.pi / 2),
        )
    )
    xs, ys = zip(*side["points"], strict=True)
    # Turned about x: its 0.4 m height now lies along y, its 0.1 m depth stands up.
    assert (min(xs), max(xs)) == pytest.approx((-0.1, 0.1))
    assert (min(ys), max(ys)) == pytest.approx((0.3, 0.7))
    assert side["z"] == pytest.approx([0.15, 0.25])
    cube = obstacle_footprint(
        Obstacle(
            shape="box",
            position=[0.0, 0.0, 0.5],
            size=[0.2, 0.2, 0.2],
            orientation=_about("x", math.pi / 4),
        )
    )
    assert len(cube["points"]) == 4  # tilted about x only: still a rectangle from above...
    xs, ys = zip(*cube["points"], strict=True)
    assert max(ys) == pytest.approx(0.1 * math.sqrt(2))  # ... widened to its diagonal
    corner = obstacle_footprint(
        Obstacle(
            shape="box",
            position=[0.0, 0.0, 0.5],
            size=[0.2, 0.2, 0.2],
            orientation=[0.2798, 0.3647, 0.1159, 0.8805],  # on a corner: a hexagon
        )
    )
    assert len(corner["points"]) == 6 and _signed_area(corner["points"]) > 0


def test_spheres_and_upright_cylinders_are_circles_and_a_lying_cylinder_its_rectangle():
    sphere = obstacle_footprint(Obstacle(shape="sphere", position=[0.3, 0.1, 0.2], radius=0.05))
    assert sphere["kind"] == "circle" and sphere["centre"] == [0.3, 0.1]
    assert sphere["radius"] == 0.05 and sphere["z"] == pytest.approx([0.15, 0.25])
    upright = obstacle_footprint(
        Obstacle(
            shape="cylinder",
            position=[-0.3, 0.1, 0.2],
            radius=0.04,
            height=0.4,
            orientation=_yaw(1.0),  # a turn about its own axis changes nothing seen from above
        )
    )
    assert upright["kind"] == "circle" and upright["centre"] == [-0.3, 0.1]
    assert upright["radius"] == 0.04 and upright["z"] == pytest.approx([0.0, 0.4])
    lying = obstacle_footprint(
        Obstacle(
            shape="cylinder",
            position=[0.0, 0.0, 0.1],
            radius=0.05,
            height=0.4,
            orientation=_about("y", math.pi / 2),
        )
    )
    assert lying["kind"] == "polygon" and lying["height"] == 0.4
    xs, ys = zip(*lying["points"], strict=True)
    assert (min(xs), max(xs)) == pytest.approx((-0.2, 0.2))
    assert (min(ys), max(ys)) == pytest.approx((-0.05, 0.05))
    assert lying["z"] == pytest.approx([0.05, 0.15])
    leaning = obstacle_footprint(
        Obstacle(
            shape="cylinder",
            position=[0.0, 0.0, 0.5],
            radius=0.05,
            height=0.4,
            orientation=_about("y", math.pi / 6),
        )
    )
    # Its top rim's highest point: h/2·cos 30° + r·sin 30° above the centre.
    top = 0.2 * math.cos(math.pi / 6) + 0.05 * math.sin(math.pi / 6)
    assert leaning["z"] == pytest.approx([0.5 - top, 0.5 + top])
    xs, _ = zip(*leaning["points"], strict=True)
    assert max(xs) == pytest.approx(0.2 * math.sin(math.pi / 6) + 0.05 * math.cos(math.pi / 6))


class _Bus:
    """What `scene_snapshot` asks of the gateway's bus client: a scene, and a loop state or the
    loop's absence."""

    def __init__(self, scene: SceneState, loop: LoopState | None) -> None:
        self.scene, self.loop = scene, loop

    def scene_state(self, robot: str) -> SceneState:
        return self.scene

    def loop_state(self, robot: str) -> LoopState:
        if self.loop is None:
            raise ServiceUnavailable("orchestrator", "loop/state", 3.0)
        return self.loop


def test_the_scene_carries_the_obstacles_footprints_and_what_the_loop_found_blocked():
    box = Obstacle(shape="box", position=[0.5, 0.0, 0.1], size=[0.1, 0.2, 0.2], obstacle_id="obs1")
    scene = SceneState(
        robot="arm1",
        joint_positions=[0.0] * 7,
        end_effector=[0.4, 0.0],
        objects=[SceneObject(object_id="obj1", position=[0.5, 0.0])],
        obstacles=[box],
        arm_contacts=2,
    )
    loop = LoopState(
        robot="arm1",
        stamp=1.0,
        done=[[0.1, 0.2]],
        unreachable=[[0.5, 0.0], [0.9, 0.9]],
        blocked=[[0.5, 0.0]],
    )
    out = scene_snapshot(_Bus(scene, loop), "arm1")
    assert out["obstacles"] == [obstacle_footprint(box)] and out["arm_contacts"] == 2
    assert out["blocked"] == [[0.5, 0.0]] and out["unreachable"] == [[0.5, 0.0], [0.9, 0.9]]
    assert out["done"] == [[0.1, 0.2]] and out["loop_available"]
    json.dumps(out)  # what the SSE sends
    alone = scene_snapshot(_Bus(scene, None), "arm1")
    # The loop restarting: the sim's obstacles still drawn, nothing said blocked.
    assert alone["obstacles"] == out["obstacles"] and alone["blocked"] == []
    assert not alone["loop_available"]


# ---------------------------------------------------------------- the feed on a real session


def _rgb_with_dot() -> bytes:
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[10:13, 10:13] = (255, 0, 0)
    return rgb.tobytes()


@pytest.mark.transport
def test_the_feed_subscribes_while_watched_encodes_each_image_and_counts_bad_ones(session):
    drops = DropCounter()
    scene_calls = []
    feed = RobotFeed(
        session,
        "arm0",
        lambda robot: scene_calls.append(robot) or {"link_lengths": [0.5, 0.4]},
        drops,
        scale=2,
        scene_hz=20,
    )
    camera = session.declare_publisher(keys.camera_image("arm0"))
    joints = session.declare_publisher(keys.joint_states("arm0"))
    dets = session.declare_publisher(keys.detections("arm0"))
    try:
        camera.put(_rgb_with_dot(), attachment=header().model_dump_json().encode())
        time.sleep(0.2)
        assert (
            feed.frames_encoded == 0 and feed.jpeg_after(0) is None
        )  # nobody watches: not even subscribed
        with feed.camera.watch():
            time.sleep(0.3)  # the subscription reaches the publisher
            dets.put(detection([(11.0, 11.0)]).model_dump_json().encode())
            for i in range(5):
                camera.put(
                    _rgb_with_dot(), attachment=header(stamp=2.0 + i).model_dump_json().encode()
                )
                time.sleep(0.05)
            frame = wait_until(
                lambda: (f := feed.jpeg_after(0)) and f.stamp == 6.0 and f,
                timeout=5,
                what="the last frame",
            )
            image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
            assert image.shape == (2 * H, 2 * W, 3)
            assert feed.jpeg_after(frame.seq) is None  # each image once
            encoded = feed.frames_encoded
            assert 1 <= encoded <= 5
            camera.put(b"\x00" * 7, attachment=header().model_dump_json().encode())
            camera.put(_rgb_with_dot(), attachment=b"{not json")
            camera.put(_rgb_with_dot())
            wait_until(
                lambda: drops.snapshot().get("camera_image", 0) == 3,
                timeout=5,
                what="3 dropped images",
            )
        camera.put(_rgb_with_dot(), attachment=header(stamp=9.0).model_dump_json().encode())
        time.sleep(0.3)
        assert feed.frames_encoded == encoded and feed.jpeg_after(0) is None  # unsubscribed again

        with feed.events.watch():
            time.sleep(0.3)
            for i in range(3):
                state = JointState(
                    stamp=10.0 + i,
                    robot="arm0",
                    name=["j1", "j2"],
                    position=[0.1 * i, 0.2],
                    end_effector=[0.5 + 0.1 * i, 0.1],
                )
                joints.put(state.model_dump_json().encode())
                time.sleep(0.05)
            joints.put(json.dumps({"stamp": "late"}).encode())
            view = wait_until(
                lambda: (v := feed.top_view()) and v["stamp"] == 12.0 and v["arm"] and v,
                timeout=5,
                what="the last joint state with the arm drawn",
            )
            assert view["arm"][-1] == pytest.approx(
                list(Planar2R(0.5, 0.4).fk(np.array([0.2, 0.2])))
            )
            assert view["ee"] == [0.7, 0.1] and view["arm_kind"] == "planar2r"
            wait_until(
                lambda: drops.snapshot().get("joint_state") == 1,
                timeout=5,
                what="the bad joint state counted",
            )
            assert feed.scene()["path"][0] == [0.5, 0.1] and scene_calls
    finally:
        feed.close()
        for p in (camera, joints, dets):
            p.undeclare()
