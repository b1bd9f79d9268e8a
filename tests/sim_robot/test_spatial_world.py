"""Pure tier: the spatial arms in PyBullet (DIRECT, one BulletClient per world), without Zenoh."""

import math
import time

import numpy as np
import pytest

from services.kinematics import tool_camera
from services.kinematics.spatial_ik import SpatialIK
from services.perception.camera_model import project
from services.perception.locator import Locator, detect
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.planar_world import ArmWorld
from services.sim_robot.spatial_world import DEFAULT_ACCELERATION, SpatialArmWorld, world_for
from services.sim_robot.world import SceneError
from tests.sim_robot.test_world import settle_time

ARMS = ("kuka_iiwa", "franka_panda")
# Moves of 0.5–1 rad on every joint from the ready pose (signs chosen inside both arms' limits).
MOVES = (
    np.array([0.6, -0.5, 0.8, 0.7, -0.9, 0.5, 1.0]),
    np.array([-0.9, 0.7, -0.6, 0.5, 0.8, -0.7, -0.5]),
)


@pytest.fixture(scope="module", params=ARMS)
def world(request):
    with SpatialArmWorld(SimRobotSettings(arm=request.param, watchdog_s=0)) as w:
        yield w


def ready(world: SpatialArmWorld) -> np.ndarray:
    return np.array(world.tuning.ready_pose)


def ready_eye(world: SpatialArmWorld) -> np.ndarray:
    return world.kinematic_eye(ready(world))


def look_down_from(world: SpatialArmWorld, eye, yaw: float) -> np.ndarray:
    """Joints that put the camera at `eye` looking straight down, x at heading `yaw`."""
    solution = SpatialIK(world.chain).solve(
        tool_camera.tip_pose_for_camera(world.arm_name, eye, yaw),
        seeds=[ready(world)],
        rng=np.random.default_rng(0),
    )
    assert solution.ok
    return solution.q


def test_the_ready_pose_is_planned_looking_straight_down_over_the_object_ring(world):
    """Nothing stored per arm: the start pose is the plan's (`workspace.plan_views`), the camera
    at the view height over the middle of the ring, looking straight down, image up along the
    heading planned (0 or π: along the reach, or back at the base)."""
    world.reset_joints(ready(world))
    eye, rotation = world.camera_pose()  # from the simulated links
    assert eye == pytest.approx(ready_eye(world), abs=1e-6)
    assert (
        eye[2] == pytest.approx(world.tuning.view_height_m, abs=1e-4)
        and world.tuning.view_height_m > 0.1
    )
    assert world.near_reach < math.hypot(eye[0], eye[1]) < world.far_reach
    assert (world.near_reach, world.far_reach) == world.plan.object_reach_m
    assert rotation[:, 2] == pytest.approx([0, 0, 1], abs=1e-4)
    yaw = world.plan.view_yaw_rad
    assert yaw in (0.0, math.pi)
    assert math.cos(tool_camera.camera_yaw(rotation) - yaw) == pytest.approx(1.0, abs=1e-6)
    assert world.chain.within_limits(ready(world))
    assert world.dof == 7 and len(world.joint_names) == 7


def test_a_fresh_world_starts_at_the_ready_pose_holding(world):
    with SpatialArmWorld(SimRobotSettings(arm=world.arm_name)) as fresh:
        assert fresh.holding
        assert fresh.joint_positions() == pytest.approx(ready(world), abs=1e-12)
        fresh.step(200)  # held there against gravity
        assert np.linalg.norm(fresh.measured_eye() - ready_eye(world)) < 1e-4


@pytest.mark.parametrize("move", MOVES, ids=["move1", "move2"])
def test_pid_settles_a_move_on_every_joint_to_1mm_in_1_5s_without_oscillation(world, move):
    # Each joint moves by the move's amount, away from its nearer limit (the ready pose is planned).
    start = ready(world)
    target = np.where(
        (start + move <= world.chain.upper) & (start + move >= world.chain.lower),
        start + move,
        start - move,
    )
    assert world.chain.within_limits(target)
    settled, info = settle_time(world, start, target, duration=2.0)
    errors = info["errors"]
    print(
        f"{world.arm_name}: within 1 mm after {settled:.3f} s, final error {info['final_error'] * 1e3:.4f} mm"
    )
    assert settled <= 1.5
    # No oscillation: once within 1 mm it stays there (the first entry is the last), and rests.
    assert (
        np.all(errors[round(settled / world.dt) :] <= 1e-3)
        and errors[: round(settled / world.dt)].min() > 1e-3
    )
    assert info["final_error"] < 1e-5 and np.all(np.abs(world.joint_velocities()) < 1e-3)
    gains = world.pid.gains
    assert np.all(info["peak_velocity"] <= np.array(gains.max_velocity) * 1.02), info[
        "peak_velocity"
    ]
    assert np.all(info["peak_effort"] <= np.array(gains.max_effort) + 1e-9), info["peak_effort"]


def test_gains_and_limits_come_from_the_urdf_alone(world):
    """The same gains per unit of inertia for every joint of every arm, and the URDF's own
    velocity and effort limits (no table of values per arm)."""
    gains = world.pid.gains
    for j, joint in enumerate(world.chain.joints):
        assert gains.max_velocity[j] == joint.velocity and gains.max_effort[j] == joint.effort
    assert len(set(gains.kp)) == len(set(gains.kd)) == 1 and gains.kp[0] == 40.0**2
    assert gains.max_acceleration == (DEFAULT_ACCELERATION,) * world.dof
    assert world.pid.lower == pytest.approx(world.chain.lower) and world.pid.upper == pytest.approx(
        world.chain.upper
    )
    # The Panda's file gives every link the same 0.1 kg·m² tensor: a placeholder, estimated instead.
    assert world.tuning.inertia_from_file == (world.arm_name == "kuka_iiwa")


def test_step_until_settled_answers_the_time_or_none(world):
    world.reset_joints(ready(world))
    world.set_target(ready(world) + MOVES[0] / 2)
    took = world.step_until_settled(tolerance_m=1e-3, timeout_s=2.0)
    assert took is not None and 0.1 < took < 1.5
    world.set_target(ready(world))
    assert world.step_until_settled(timeout_s=0.05) is None


def test_watchdog_holds_position_when_targets_stop(world):
    with SpatialArmWorld(SimRobotSettings(arm=world.arm_name, watchdog_s=0.3)) as w:
        q0 = ready(w)
        w.set_target(q0 + MOVES[1])
        assert not w.holding
        w.step(round(0.2 / w.dt))
        assert not w.holding
        w.step(round(0.15 / w.dt))  # 0.35 s since the target: tripped after 0.3 s
        assert w.holding
        held = w.target
        w.step(round(1.0 / w.dt))
        assert w.holding and w.target == pytest.approx(held)
        assert np.all(np.abs(w.joint_positions() - held) < 1e-3)  # stays where it tripped...
        assert (
            np.abs(w.joint_positions() - (q0 + MOVES[1])).max() > 0.2
        )  # ...far from the stale target


def test_bad_joint_targets_raise_naming_the_field(world):
    with pytest.raises(ValueError, match="position: expected 7 joint values, got 2"):
        world.set_target([0.1, 0.2])
    with pytest.raises(ValueError, match="position: joint values must be finite"):
        world.set_target([0.0] * 6 + [float("nan")])
    with pytest.raises(ValueError, match="position: expected 7"):
        world.reset_joints([0.0] * 8)


def test_joint_state_and_scene_state_describe_the_spatial_arm(world):
    world.reset_joints(ready(world))
    state = world.joint_state()
    assert state.name == world.chain.joint_names and len(state.position) == len(state.effort) == 7
    assert state.end_effector == pytest.approx(ready_eye(world), abs=1e-6)  # the camera eye, xyz
    placed = world.place_object([0.5, 0.2])
    scene = world.scene_state()
    assert len(scene.joint_positions) == 7 and scene.end_effector == pytest.approx(
        ready_eye(world)[:2], abs=1e-6
    )
    assert scene.link_lengths == [] and [o.object_id for o in scene.objects] == [placed.object_id]
    for r in (world.near_reach - 0.03, world.far_reach + 0.03):  # nearer and farther than the ring
        with pytest.raises(SceneError) as error:
            world.place_object([r * math.cos(0.4), r * math.sin(0.4)])
        assert error.value.field == "position" and "reach" in str(error.value)
    world.remove_object(placed.object_id)


def test_the_camera_sees_no_part_of_the_arm(world):
    """Blank table: every image is the one table colour, from the ready pose and from poses that
    look down at the ends of the reach, and tilted (the view of operating poses)."""
    poses = [
        ready(world),
        look_down_from(world, [0.4 * math.cos(0.8), 0.4 * math.sin(0.8), 0.35], 0.8),
        look_down_from(world, [0.75 * math.cos(-2.0), 0.75 * math.sin(-2.0), 0.35], 0.5),
        look_down_from(world, [0.5, 0.3, 0.25], -1.5),
        ready(world) + np.array([0.2, 0.1, -0.1, 0.15, 0.1, -0.2, 0.5]),  # tilted 10–15°
    ]
    table = None
    for q in poses:
        world.reset_joints(q)
        rgb, _header = world.render()
        colours = np.unique(rgb.reshape(-1, 3), axis=0)
        assert len(colours) == 1, (
            f"{world.arm_name} at {np.round(q, 3)}: something besides the table is in view"
        )
        table = colours[0] if table is None else table
        assert np.array_equal(colours[0], table)


def test_header_carries_the_arm_and_the_depth_along_the_optical_axis(world):
    tilted = ready(world) + np.array([0.2, 0.1, -0.1, 0.15, 0.1, -0.2, 0.5])
    for q in (ready(world), tilted):
        world.reset_joints(q)
        rgb, header = world.render()
        eye, rotation = world.camera_pose()
        assert header.arm == world.arm_name and header.joint_position == pytest.approx(q, abs=1e-9)
        assert rgb.shape == (128, 128, 3)
        assert header.intrinsics.depth == pytest.approx(
            tool_camera.camera_depth(eye, rotation), abs=1e-12
        )
    assert (
        header.intrinsics.depth > eye[2] + 0.002
    )  # the tilted view's axis meets the table farther away


def render_one_object(world: SpatialArmWorld, q, position):
    world.reset_joints(q)
    placed = world.place_object(position)
    try:
        rgb, header = world.render()
    finally:
        world.remove_object(placed.object_id)
    return rgb, header


def test_an_object_below_the_camera_is_seen_where_the_camera_model_projects_it(world):
    q = ready(world)
    position = ready_eye(world)[:2] + np.array([0.05, -0.04])
    rgb, header = render_one_object(world, q, position)
    eye, rotation = world.camera_pose()
    in_camera = rotation.T @ (np.array([*position, 0.0]) - eye)
    assert -in_camera[2] == pytest.approx(
        header.intrinsics.depth, abs=1e-6
    )  # looking straight down
    expected = project(in_camera[:2], header.intrinsics)
    blobs = Locator().locate(rgb)
    assert len(blobs) == 1
    assert np.linalg.norm(np.array(blobs[0].pixel) - expected) < 0.5, (blobs[0].pixel, expected)
    # 5 cm farther from the base is higher in the image (image up = camera x = away from the base).
    assert expected[1] < header.intrinsics.cy


def test_detection_and_table_point_from_the_header_joints_find_the_object_within_2mm(world):
    """The chain the loop runs: render → perception's detect → tool_camera.table_point at the
    header's joint_position, looking straight down and tilted."""
    locator = Locator()
    tilted = ready(world) + np.array([0.2, 0.1, -0.1, 0.15, 0.1, -0.2, 0.5])
    cases = [
        (ready(world), ready_eye(world)[:2]),
        (ready(world), ready_eye(world)[:2] + np.array([0.07, 0.07])),
        (look_down_from(world, [0.45 * math.cos(1.0), 0.45 * math.sin(1.0), 0.35], 2.0), None),
        (tilted, None),
    ]
    for q, position in cases:
        if position is None:  # 4 cm beside where the optical axis meets the table
            world.reset_joints(q)
            eye, rotation = world.camera_pose()
            centre = tool_camera.table_point(eye, rotation, [0.0, 0.0], 1.0)
            position = centre[:2] + np.array([-0.03, 0.025])
        rgb, header = render_one_object(world, q, position)
        detection = detect(rgb, header, locator, time.time())
        assert detection.arm == world.arm_name and len(detection.objects) == 1
        eye, rotation = tool_camera.camera_pose(header.arm, header.joint_position)
        found = tool_camera.table_point(
            eye, rotation, detection.objects[0].position, detection.depth
        )
        error = np.linalg.norm(found[:2] - np.asarray(position))
        print(f"{world.arm_name}: object at {np.round(position, 3)} found {error * 1e3:.3f} mm off")
        assert error < 2e-3


def test_world_for_picks_the_world_by_arm():
    with world_for(SimRobotSettings(arm="franka_panda")) as panda:
        assert (
            isinstance(panda, SpatialArmWorld)
            and panda.arm_name == "franka_panda"
            and panda.dof == 7
        )
        # The fingers are held closed by their motors while the arm moves.
        panda.set_target(ready(panda) + MOVES[0] / 2)
        panda.step(200)
        fingers = [panda.client.getJointState(panda.body, j)[0] for j in panda.passive]
        assert len(fingers) == 2 and np.all(np.abs(fingers) < 1e-3)
    with world_for(SimRobotSettings()) as planar:
        assert (
            isinstance(planar, ArmWorld)
            and planar.dof == 2
            and planar.render()[1].arm == "planar2r"
        )


def test_spatial_settings_are_validated():
    with pytest.raises(
        ValueError, match="spatial_initial_joint_positions: kuka_iiwa has 7 joints, got 2"
    ):
        SimRobotSettings(arm="kuka_iiwa", spatial_initial_joint_positions=[0.0, 1.0])
    with pytest.raises(ValueError, match="spatial_object_reach_m"):
        SimRobotSettings(spatial_object_reach_m=[0.8, 0.4])
    with pytest.raises(ValueError, match="arm"):
        SimRobotSettings(arm="ur5")
    start = [0.1, 0.5, 0.0, -1.5, 0.0, 1.0, 0.2]
    with SpatialArmWorld(
        SimRobotSettings(arm="kuka_iiwa", spatial_initial_joint_positions=start)
    ) as w:
        assert w.joint_positions() == pytest.approx(start, abs=1e-12)
    with pytest.raises(ValueError, match="arm: 'planar2r' is not a spatial arm"):
        SpatialArmWorld(SimRobotSettings())
