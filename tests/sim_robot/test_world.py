"""Pure tier: the PyBullet world (DIRECT, one BulletClient per world) without Zenoh."""

import math

import numpy as np
import pytest

from services.sim_robot.config import SimRobotSettings
from services.sim_robot.planar_world import ArmWorld
from services.sim_robot.world import SceneError

STEPS = [
    ([0.0, 1.0], [0.5, 1.5]),
    ([0.0, 1.0], [1.5, -0.5]),
    ([-1.0, 2.0], [1.0, 0.3]),  # 2 rad on joint 1, 1.7 rad on joint 2
    ([2.5, -2.0], [0.5, -0.4]),
    ([0.0, 0.5], [0.05, 0.55]),
    ([0.3, 0.3], [-1.2, 2.4]),
]


@pytest.fixture(scope="module")
def world():
    with ArmWorld(SimRobotSettings(watchdog_s=0)) as w:
        yield w


def settle_time(world, q0, target, duration: float = 1.5, tol: float = 1e-3) -> tuple[float, dict]:
    """When the end effector was last farther than `tol` from the target's forward kinematics
    (any world: planar or spatial), and the run's errors and peaks."""
    world.reset_joints(q0)
    world.set_target(target)
    goal = world.kinematic_eye(np.array(target, float))
    n = round(duration / world.dt)
    errors = np.empty(n)
    peak_velocity, peak_effort = np.zeros(world.dof), np.zeros(world.dof)
    for i in range(n):
        world.step()
        errors[i] = np.linalg.norm(world.measured_eye() - goal)
        peak_velocity = np.maximum(peak_velocity, np.abs(world.joint_velocities()))
        peak_effort = np.maximum(peak_effort, np.abs(world.joint_efforts()))
    outside = np.flatnonzero(errors > tol)
    settled = (outside[-1] + 1) * world.dt if outside.size else 0.0
    return settled, {
        "final_error": errors[-1],
        "errors": errors,
        "peak_velocity": peak_velocity,
        "peak_effort": peak_effort,
    }


@pytest.mark.parametrize("q0,target", STEPS)
def test_step_settles_within_1mm_in_1s_and_respects_limits(world, q0, target):
    settled, info = settle_time(world, q0, target)
    assert settled <= 1.0, f"settled to 1 mm only after {settled:.3f} s"
    assert info["final_error"] < 1e-4
    s = world.settings
    assert np.all(info["peak_velocity"] <= np.array(s.max_velocity) * 1.02), info["peak_velocity"]
    assert np.all(info["peak_effort"] <= np.array(s.max_effort) + 1e-9), info["peak_effort"]


def test_low_effort_limit_is_never_exceeded_and_the_arm_still_arrives():
    with ArmWorld(SimRobotSettings(watchdog_s=0, max_effort=[4.0, 1.5])) as w:
        w.reset_joints([0.0, 1.0])
        w.set_target([1.0, 0.0])
        efforts = []
        for _ in range(round(3.0 / w.dt)):
            w.step()
            efforts.append(np.abs(w.joint_efforts()))
        efforts = np.array(efforts)
        assert efforts.max(axis=0) == pytest.approx([4.0, 1.5])  # it did saturate...
        assert np.all(efforts <= np.array([4.0, 1.5]) + 1e-12)  # ...and never beyond
        assert np.linalg.norm(w.end_effector() - w.arm.fk(np.array([1.0, 0.0]))) < 1e-3


def test_joint_limits_hold_for_targets_beyond_them():
    limits = [[-1.0, 1.0], [-1.5, 1.5]]
    with ArmWorld(
        SimRobotSettings(watchdog_s=0, joint_limits=limits, initial_joint_positions=[0.0, 0.5])
    ) as w:
        resolved = w.set_target([2.0, -2.5])
        assert resolved == pytest.approx([1.0, -1.5])
        lowest, highest = np.full(2, np.inf), np.full(2, -np.inf)
        for _ in range(round(1.5 / w.dt)):
            w.step()
            q = w.joint_positions()
            lowest, highest = np.minimum(lowest, q), np.maximum(highest, q)
        assert np.all(highest <= np.array([1.0, 1.5]) + 2e-3) and np.all(
            lowest >= np.array([-1.0, -1.5]) - 2e-3
        )
        assert w.joint_positions() == pytest.approx([1.0, -1.5], abs=1e-3)


def test_target_equivalent_mod_2pi_is_tracked_inside_the_limits(world):
    world.reset_joints([3.0, 1.0])
    assert world.set_target([3.0 + 2 * math.pi, 1.0 - 2 * math.pi]) == pytest.approx([3.0, 1.0])


def test_bad_targets_raise_naming_the_field(world):
    with pytest.raises(ValueError, match="position: expected 2"):
        world.set_target([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="position: joint values must be finite"):
        world.set_target([0.1, float("nan")])


def test_watchdog_holds_position_when_targets_stop():
    with ArmWorld(SimRobotSettings(watchdog_s=0.5)) as w:
        assert w.holding  # no target yet
        w.reset_joints([0.0, 1.0])
        w.set_target([2.5, -1.0])
        assert not w.holding
        w.step(round(0.3 / w.dt))
        assert not w.holding and 0.2 < w.joint_positions()[0] < 2.0  # on its way
        w.step(round(0.25 / w.dt))  # 0.55 s since the target: tripped after 0.5 s
        assert w.holding
        held = w.target
        w.step(round(1.0 / w.dt))
        assert w.holding and w.target == pytest.approx(held)
        # It stays near where the watchdog tripped, far from the stale target.
        assert np.all(np.abs(w.joint_positions() - held) < 1e-3)
        assert abs(w.joint_positions()[0] - 2.5) > 0.3
        w.set_target([0.0, 1.0])
        assert not w.holding


def test_watchdog_keeps_tracking_while_targets_keep_coming():
    with ArmWorld(SimRobotSettings(watchdog_s=0.5)) as w:
        w.reset_joints([0.0, 1.0])
        for _ in range(8):  # a target every 0.25 s for 2 s
            w.set_target([1.0, 0.5])
            w.step(round(0.25 / w.dt))
            assert not w.holding
        assert w.joint_positions() == pytest.approx([1.0, 0.5], abs=1e-4)


def test_end_effector_is_the_forward_kinematics_and_the_prismatic_joint_stays_at_zero(world):
    world.reset_joints([0.7, -1.2])
    world.set_target([-0.4, 2.0])
    for _ in range(5):
        world.step(40)
        assert world.end_effector() == pytest.approx(
            world.arm.fk(world.joint_positions()), abs=1e-6
        )
        assert abs(world.prismatic_position()) < 1e-4
        eye, rotation = world.camera_pose()
        assert eye[2] == pytest.approx(world.settings.camera_height_m, abs=1e-4)
        heading = world.arm.orientation(world.joint_positions())
        assert rotation[:, 0] == pytest.approx(
            [math.cos(heading), math.sin(heading), 0.0], abs=1e-6
        )


def test_scene_place_list_remove_and_errors(world):
    a = world.place_object([0.6, 0.3])
    b = world.place_object([-0.2, 0.5], object_id="cup-1")
    assert b.object_id == "cup-1" and a.object_id != b.object_id
    assert {o.object_id: o.position for o in world.objects()} == {
        a.object_id: [0.6, 0.3],
        "cup-1": [-0.2, 0.5],
    }
    with pytest.raises(SceneError) as off_table:
        world.place_object([5.0, 0.0])
    assert off_table.value.field == "position" and off_table.value.status == 422
    with pytest.raises(SceneError) as duplicate:
        world.place_object([0.1, 0.1], object_id="cup-1")
    assert duplicate.value.field == "object_id" and duplicate.value.status == 409
    assert world.remove_object("cup-1").position == [-0.2, 0.5]
    with pytest.raises(SceneError) as unknown:
        world.remove_object("cup-1")
    assert unknown.value.status == 404 and "unknown object_id" in str(unknown.value)
    state = world.scene_state()
    assert [o.object_id for o in state.objects] == [a.object_id] and state.link_lengths == [
        0.5,
        0.4,
    ]
    world.remove_object(a.object_id)


def test_render_header_and_the_arm_never_occludes_the_table(world):
    table = None
    trace_ids = set()
    # Folded poses put link 1 right above the camera's view; the links stay behind the camera.
    for q in ([0.0, 1.0], [0.3, 2.9], [-2.0, -2.9], [1.0, 0.0]):
        world.reset_joints(q)
        rgb, header = world.render()
        assert rgb.shape == (128, 128, 3) and rgb.dtype == np.uint8
        assert header.render_started <= header.stamp
        assert header.intrinsics.depth == pytest.approx(0.3) and header.intrinsics.width == 128
        assert header.joint_position == pytest.approx(q, abs=1e-9)
        trace_ids.add(header.trace_id)
        colours = np.unique(rgb.reshape(-1, 3), axis=0)
        assert len(colours) == 1, f"pose {q}: something besides the empty table is in view"
        table = colours[0] if table is None else table
        assert np.array_equal(colours[0], table)
    assert len(trace_ids) == 4


def test_step_until_settled_answers_the_time_or_none(world):
    world.reset_joints([0.0, 1.0])
    world.set_target([1.0, 0.5])
    took = world.step_until_settled(tolerance_m=1e-3, timeout_s=2.0)
    assert took is not None and 0.1 < took < 1.0
    assert np.linalg.norm(world.end_effector() - world.arm.fk(np.array([1.0, 0.5]))) <= 1e-3
    world.set_target([-1.0, 0.5])
    assert world.step_until_settled(timeout_s=0.1) is None


def test_the_arm_is_built_from_its_geometry():
    settings = SimRobotSettings(
        watchdog_s=0,
        link_lengths=[0.7, 0.25],
        camera_height_m=0.4,
        initial_joint_positions=[0.3, -0.9],
    )
    with ArmWorld(settings) as w:
        assert w.arm.link_lengths == (0.7, 0.25)
        assert w.end_effector() == pytest.approx(w.arm.fk(np.array([0.3, -0.9])), abs=1e-6)
        assert w.camera_pose()[0][2] == pytest.approx(0.4, abs=1e-6)
        _, header = w.render()
        assert header.intrinsics.depth == pytest.approx(0.4)
