"""Pure tier: the pinhole model agrees with how sim_robot renders.

An object placed at a known world (x, y), rendered from a known pose, located, back-projected and
taken to the world with `Planar2R.camera_to_world` (paper eq. 9–10) lands within 1 mm of where it
was placed.
"""

import time

import numpy as np
import pytest

from services.common.messages import CameraIntrinsics
from services.perception.camera_model import back_project, project
from services.perception.locator import Locator, detect
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.planar_world import ArmWorld

POSES = [[0.0, 1.0], [0.8, -1.4], [-2.5, 2.2], [2.9, 0.4], [-1.0, -0.3]]
OFFSETS = [[0.0, 0.0], [0.1, 0.0], [0.0, -0.1], [-0.12, 0.09], [0.07, 0.13], [-0.05, -0.14]]


def test_back_projection_inverts_projection_and_follows_the_frame_convention():
    k = CameraIntrinsics(width=128, height_px=128, fx=110.0, fy=112.0, cx=64.0, cy=63.0, depth=0.3)
    points = np.array([[0.1, 0.0], [0.0, 0.1], [-0.05, 0.07]])
    assert back_project(project(points, k), k) == pytest.approx(points)
    # Camera x (along link 2) is up in the image, camera y (left of link 2) is left in the image.
    u, v = project([0.1, 0.0], k)
    assert u == pytest.approx(64.0) and v < 63.0
    u, v = project([0.0, 0.1], k)
    assert u < 64.0 and v == pytest.approx(63.0)


@pytest.mark.parametrize("width,height,fov", [(128, 128, 60.0), (96, 96, 60.0), (160, 120, 50.0)])
def test_render_locate_back_project_lands_within_1mm(width, height, fov):
    settings = SimRobotSettings(watchdog_s=0, image_width=width, image_height=height, fov_deg=fov)
    locator = Locator()
    errors = []
    with ArmWorld(settings) as world:
        for q in POSES:
            world.reset_joints(q)
            for offset in OFFSETS:
                truth = world.arm.camera_to_world(np.array(offset), np.array(q))
                placed = world.place_object(truth)
                rgb, header = world.render()
                world.remove_object(placed.object_id)
                detection = detect(rgb, header, locator, received=time.time())
                assert len(detection.objects) == 1, f"pose {q}, offset {offset}"
                seen = detection.objects[0]
                world_xy = world.arm.camera_to_world(
                    np.array(seen.position), np.array(detection.joint_position)
                )
                errors.append(np.linalg.norm(world_xy - truth))
                assert seen.position == pytest.approx(offset, abs=1e-3)
    errors = np.array(errors) * 1000
    print(
        f"{width}x{height} fov {fov}: back-projection error max {errors.max():.3f} mm, mean {errors.mean():.3f} mm"
    )
    assert errors.max() <= 1.0


def test_detection_of_a_rendered_image_finds_the_object_in_view_and_carries_its_identity():
    with ArmWorld(SimRobotSettings(watchdog_s=0)) as world:
        world.reset_joints([0.4, 1.1])
        world.place_object(world.arm.camera_to_world(np.array([0.05, -0.03]), np.array([0.4, 1.1])))
        world.place_object(
            world.arm.camera_to_world(np.array([-0.3, 0.0]), np.array([0.4, 1.1]))
        )  # out of view
        rgb, header = world.render()
        render_ms = world.last_render_ms
    locator = Locator()
    received = time.time()
    detection = detect(rgb, header, locator, received)
    assert detection.trace_id == header.trace_id and detection.stamp == header.stamp
    assert detection.joint_position == header.joint_position and detection.received == received
    assert detection.detected >= received and len(detection.objects) == 1
    # How long a detection takes is `python -m bench.perception`'s number, not a test's: CI's
    # machine once took 1.1 ms a detection here (a render then took 58 ms).
    print(f"render {render_ms:.2f} ms")
