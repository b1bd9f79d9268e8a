"""Pure tier: the spatial arms' tool camera (numpy only)."""

import math

import numpy as np
import pytest

from services.kinematics import arms
from services.kinematics import tool_camera as tc
from services.kinematics.spatial_ik import SpatialIK
from services.kinematics.tool_extent import CLEARANCE_M
from services.kinematics.urdf import BUNDLED

ARMS = sorted(BUNDLED)


def rotation_about(axis, angle: float) -> np.ndarray:
    """Rodrigues: rotation by `angle` about the unit vector `axis`."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def looking_down_rotation(yaw: float) -> np.ndarray:
    return tc.looking_down([0, 0, 1], yaw)[:3, :3]


# What the bundled arms carry beyond their tip frames along the tool axis, read off their meshes
# by hand: the iiwa's flange ends 0.045 m beyond link 7's frame; the Panda's closed fingertips
# 0.112 m beyond the hand's (the fingers' joint at 0.0584 m, their mesh 0.0539 m beyond it).
CARRIED_M = {"kuka_iiwa": 0.045, "franka_panda": 0.112}


def mount_of(arm: str) -> np.ndarray:
    return arms.get(arm).camera_in_tip


def offset_of(arm: str) -> float:
    return float(mount_of(arm)[2, 3])


def test_every_bundled_arm_has_its_camera_on_its_tool_axis_just_beyond_what_it_carries():
    for arm in BUNDLED:
        mount = mount_of(arm)
        r = mount[:3, :3]
        assert r @ r.T == pytest.approx(np.eye(3), abs=1e-15) and np.linalg.det(r) == pytest.approx(
            1.0
        )
        assert mount[3] == pytest.approx([0, 0, 0, 1])
        # The camera looks along the tool (its −z is the tip's +z), nothing the tip carries in front.
        assert -r[:, 2] == pytest.approx([0, 0, 1], abs=1e-15)
        assert mount[:3, 3] == pytest.approx([0, 0, CARRIED_M[arm] + CLEARANCE_M], abs=1e-3)


@pytest.mark.parametrize("arm", ARMS)
def test_tip_pose_for_camera_composed_with_the_mount_is_the_camera_looking_down(arm):
    rng = np.random.default_rng(1)
    for _ in range(20):
        eye, yaw = rng.uniform([-0.8, -0.8, 0.1], [0.8, 0.8, 0.8]), rng.uniform(-math.pi, math.pi)
        camera = tc.tip_pose_for_camera(arm, eye, yaw) @ mount_of(arm)
        assert camera[:3, 3] == pytest.approx(eye, abs=1e-12)
        assert camera[:3, 2] == pytest.approx(
            [0, 0, 1], abs=1e-12
        )  # camera z = world +z: looking down
        assert tc.camera_yaw(camera[:3, :3]) == pytest.approx(yaw, abs=1e-12)
        assert tc.camera_depth(eye, camera[:3, :3]) == pytest.approx(eye[2], abs=1e-12)


@pytest.mark.parametrize("arm", ARMS)
def test_tip_pose_for_camera_then_ik_then_camera_pose_round_trips(arm):
    ik = SpatialIK(tc.arm_chain(arm))
    rng = np.random.default_rng(2)
    for eye, yaw in (
        ([0.55, 0.0, 0.35], 0.0),
        ([0.3, 0.45, 0.35], 1.2),
        ([-0.2, -0.5, 0.45], -2.5),
    ):
        solution = ik.solve(tc.tip_pose_for_camera(arm, eye, yaw), rng=rng)
        assert solution.ok, (arm, eye, yaw, solution.position_error)
        got_eye, rotation = tc.camera_pose(arm, solution.q)
        assert got_eye == pytest.approx(eye, abs=1e-4)
        assert rotation[:, 2] == pytest.approx([0, 0, 1], abs=1e-4)
        assert tc.camera_yaw(rotation) == pytest.approx(yaw, abs=1e-4)


@pytest.mark.parametrize("arm", ARMS)
def test_camera_pose_is_the_chains_tip_composed_with_the_mount(arm):
    chain = tc.arm_chain(arm)
    q = np.random.default_rng(3).uniform(chain.lower, chain.upper)
    eye, rotation = tc.camera_pose(arm, q)
    tip = chain.fk(q)
    assert eye == pytest.approx(tip[:3, :3] @ mount_of(arm)[:3, 3] + tip[:3, 3], abs=1e-15)
    assert rotation == pytest.approx(tip[:3, :3] @ mount_of(arm)[:3, :3], abs=1e-15)
    # The eye sits on the tool axis, the offset beyond the tip.
    assert np.linalg.norm(eye - tip[:3, 3]) == pytest.approx(offset_of(arm))
    assert np.dot(eye - tip[:3, 3], tip[:3, 2]) == pytest.approx(offset_of(arm))


def test_table_point_looking_straight_down_is_eye_plus_r_times_the_point():
    eye = np.array([0.4, -0.2, 0.35])
    rotation = looking_down_rotation(0.7)
    for xy in ([0.0, 0.0], [0.05, -0.03], [-0.1, 0.12]):
        expected = eye + rotation @ np.array([xy[0], xy[1], -0.35])
        assert tc.table_point(eye, rotation, xy, 0.35) == pytest.approx(expected, abs=1e-15)
    # The camera x axis is the heading: a point ahead of the camera lies along it.
    ahead = tc.table_point(eye, rotation, [0.1, 0.0], 0.35)
    assert ahead[:2] - eye[:2] == pytest.approx([0.1 * math.cos(0.7), 0.1 * math.sin(0.7)])


def test_table_point_inverts_projecting_a_table_point_into_a_tilted_camera():
    rng = np.random.default_rng(4)
    for _ in range(50):
        table_z = rng.uniform(-0.1, 0.1)
        tilt = rotation_about(rng.normal(size=3), rng.uniform(0, 0.6))
        rotation = tilt @ looking_down_rotation(rng.uniform(-math.pi, math.pi))
        eye = np.array([*rng.uniform(-0.5, 0.5, 2), table_z + rng.uniform(0.2, 0.8)])
        depth = tc.camera_depth(eye, rotation, table_z)
        # a table point near the optical axis, as a pinhole camera sees it at that depth
        point = tc.table_point(eye, rotation, [0.0, 0.0], depth, table_z) + np.array(
            [*rng.uniform(-0.1, 0.1, 2), 0.0]
        )
        in_camera = rotation.T @ (point - eye)
        assert in_camera[2] < 0  # in front of the camera
        seen = in_camera[:2] * depth / -in_camera[2]
        assert tc.table_point(eye, rotation, seen, depth, table_z) == pytest.approx(
            point, abs=1e-12
        )
        # Any depth names the same viewing ray.
        assert tc.table_point(eye, rotation, seen * 2.0, depth * 2.0, table_z) == pytest.approx(
            point, abs=1e-12
        )


def test_camera_depth_is_along_the_optical_axis():
    eye = np.array([0.1, 0.2, 0.5])
    for angle in (0.0, 0.3, 1.0):
        rotation = rotation_about([1, 0, 0], angle) @ looking_down_rotation(0.0)
        assert tc.camera_depth(eye, rotation) == pytest.approx(0.5 / math.cos(angle))
        assert tc.camera_depth(eye, rotation, table_z=0.1) == pytest.approx(0.4 / math.cos(angle))


def test_rays_that_miss_the_table_and_bad_inputs_raise_naming_the_field():
    down = looking_down_rotation(0.0)
    up = rotation_about([1, 0, 0], math.pi) @ down  # looking at the sky
    sideways = rotation_about([0, 1, 0], math.pi / 2) @ down  # optical axis horizontal
    eye = np.array([0.5, 0.0, 0.3])
    with pytest.raises(ValueError, match="rotation: the optical axis"):
        tc.camera_depth(eye, up)
    with pytest.raises(ValueError, match="rotation: the optical axis"):
        tc.camera_depth(eye, sideways)
    with pytest.raises(ValueError, match="point_cam: the viewing ray"):
        tc.table_point(eye, up, [0.0, 0.0], 0.3)
    # Tilted 1.2 rad, rays below the horizon meet the table, those above it do not.
    tilted = rotation_about([0, 1, 0], 1.2) @ down
    far = tc.camera_depth(eye, tilted)
    assert tc.table_point(eye, tilted, [2.0, 0.0], far)[2] == 0.0
    with pytest.raises(ValueError, match="point_cam: the viewing ray"):
        tc.table_point(eye, tilted, [-2.0, 0.0], far)
    with pytest.raises(ValueError, match="eye: .* not above the table"):
        tc.table_point([0.5, 0.0, -0.1], down, [0.0, 0.0], 0.3)
    with pytest.raises(ValueError, match="eye: .* not above the table"):
        tc.camera_depth([0.5, 0.0, 0.0], down)
    with pytest.raises(ValueError, match="depth"):
        tc.table_point(eye, down, [0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="depth"):
        tc.table_point(eye, down, [0.0, 0.0], float("nan"))
    with pytest.raises(ValueError, match="point_cam"):
        tc.table_point(eye, down, [0.0, 0.0, 0.0], 0.3)
    with pytest.raises(ValueError, match="point_cam"):
        tc.table_point(eye, down, [0.0, float("inf")], 0.3)
    with pytest.raises(ValueError, match="eye"):
        tc.table_point([0.5, 0.0], down, [0.0, 0.0], 0.3)
    with pytest.raises(ValueError, match="rotation"):
        tc.table_point(eye, np.eye(2), [0.0, 0.0], 0.3)
    with pytest.raises(ValueError, match="rotation: the camera x axis is vertical"):
        tc.camera_yaw(rotation_about([0, 1, 0], math.pi / 2) @ down)
    with pytest.raises(ValueError, match="arm"):
        tc.tip_pose_for_camera("planar2r", eye, 0.0)
    with pytest.raises(ValueError, match="arm"):
        tc.camera_pose("ur5", np.zeros(6))
    with pytest.raises(ValueError, match="q: kuka_iiwa has 7 joints, got 6"):
        tc.camera_pose("kuka_iiwa", np.zeros(6))
    with pytest.raises(ValueError, match="q: joint values must be finite"):
        tc.camera_pose("franka_panda", [0.0] * 6 + [float("nan")])
    with pytest.raises(ValueError, match="yaw"):
        tc.tip_pose_for_camera("kuka_iiwa", eye, float("nan"))


# ---------------------------------------------------------------- tilted views


def test_viewing_straight_down_is_looking_down_over_the_point():
    pose = tc.viewing([0.4, -0.2, 0.0], 0.3, 0.0, 0.7)
    assert np.array_equal(pose, tc.looking_down([0.4, -0.2, 0.3], 0.7))


@pytest.mark.parametrize("tilt_deg", [15.0, 30.0, 45.0])
@pytest.mark.parametrize("centre", [(0.0, 0.0), (0.04, -0.01)])
def test_a_tilted_view_meets_the_table_at_the_point_leaning_away_from_the_centre(tilt_deg, centre):
    tilt, height = math.radians(tilt_deg), 0.15
    for point in ([0.35, 0.0, 0.0], [0.1, 0.3, 0.0], [-0.2, -0.25, 0.02]):
        pose = tc.viewing(point, height, tilt, 0.4, centre)
        rotation, eye = pose[:3, :3], pose[:3, 3]
        assert np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0)
        assert eye[2] - point[2] == pytest.approx(height)
        assert rotation[2, 2] == pytest.approx(math.cos(tilt))  # the optical axis, tilt off down
        depth = tc.camera_depth(eye, rotation, table_z=point[2])
        assert depth == pytest.approx(height / math.cos(tilt))
        seen = tc.table_point(eye, rotation, [0.0, 0.0], depth, table_z=point[2])
        assert np.allclose(seen, point, atol=1e-12)
        # The eye on the line from the centre to the point, nearer the centre by h·tan(tilt).
        outward = np.asarray(point[:2]) - centre
        towards_eye = eye[:2] - centre
        assert outward[0] * towards_eye[1] - outward[1] * towards_eye[0] == pytest.approx(0.0)
        assert np.hypot(*outward) - np.hypot(*towards_eye) == pytest.approx(height * math.tan(tilt))


def test_a_view_is_refused_naming_what_is_wrong():
    for kwargs, field in (
        ({"tilt": -0.1}, "tilt"),
        ({"tilt": math.pi / 2}, "tilt"),
        ({"tilt": float("nan")}, "tilt"),
        ({"height": 0.0}, "height"),
        ({"height": float("inf")}, "height"),
        ({"point": [0.3, float("nan"), 0.0]}, "point"),
    ):
        args = {"point": [0.3, 0.1, 0.0], "height": 0.2, "tilt": 0.3, "yaw": 0.0, **kwargs}
        with pytest.raises(ValueError, match=f"^{field}:"):
            tc.viewing(**args)


def test_the_lean_centre_is_where_a_vertical_base_axis_meets_the_table():
    from pathlib import Path

    from services.kinematics.random_arm import random_chain_urdf
    from services.kinematics.urdf_arm import parse_urdf_arm

    arms_dir = Path(__file__).resolve().parents[1] / "data" / "arms"
    # The desk arm's pan turns about a vertical axis 4 cm in front of its base, its frame written
    # upside down with π rounded to 3.14159 (the axis then 2.7e-6 off the vertical).
    desk = parse_urdf_arm((arms_dir / "desk_arm_5dof.urdf").read_text()).chain
    assert tc.lean_centre(desk) == pytest.approx((0.04, 0.0), abs=1e-9)
    six = parse_urdf_arm((arms_dir / "six_axis_arm.urdf").read_text(), "tool0").chain
    assert tc.lean_centre(six) == pytest.approx((0.0, 0.0), abs=1e-12)
    # random_chain_urdf(default_rng(3), 6): its first axis lies along the base's −x.
    tipped = parse_urdf_arm(random_chain_urdf(np.random.default_rng(3), 6)).chain
    assert tc.lean_centre(tipped) == (0.0, 0.0)


def test_the_look_point_lies_the_distance_along_the_optical_axis():
    mount = arms.camera_mount(0.05, 0.7)
    point = tc.look_point(mount, 0.3)
    # The camera looks down its −z, which the mount turns along the tip's +z.
    assert np.allclose(point, [0.0, 0.0, 0.35])
    tilted = np.eye(4)
    tilted[:3, :3] = rotation_about([1, 0, 0], 0.4)
    tilted[:3, 3] = [0.01, 0.0, 0.02]
    assert np.allclose(tc.look_point(tilted, 0.2), tilted[:3, 3] - 0.2 * tilted[:3, 2], atol=1e-15)
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="^distance:"):
            tc.look_point(mount, bad)
