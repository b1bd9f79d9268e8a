"""A URDF arm's views planned from its own IK: the ready pose looks straight down from the view
height, the planned ring is reachable looking down at every heading, an arm of five joints is
planned with its camera aimed (obliquely where straight down it sees only from a few centimetres
up), and a chain that cannot look down anywhere falls back to the eye's position."""

import math
from pathlib import Path

import numpy as np
import pytest

from services.kinematics import arms, tool_camera, workspace
from services.kinematics.random_arm import random_chain_urdf
from services.kinematics.spatial_ik import DLSOptions, SpatialIK
from services.kinematics.urdf_arm import parse_urdf_arm

ARMS_DIR = Path(__file__).resolve().parents[1] / "data" / "arms"
COS_1_DEG = math.cos(math.radians(1.0))
HEADINGS = np.linspace(-math.pi, math.pi, workspace.HEADINGS, endpoint=False)
FALLBACK_SEED = 3
"""random_chain_urdf(default_rng(3), 6): its first axis lies along the base's −x, not vertical,
and its wrist cannot hold the camera level anywhere above the table."""


def planned(name: str):
    model = arms.register_urdf((ARMS_DIR / name).read_text(), "tool0")
    return model, workspace.plan_views(model.chain, model.camera_in_tip)


@pytest.fixture(scope="module")
def six_axis():
    return planned("six_axis_arm.urdf")


@pytest.fixture(scope="module")
def five_axis():
    return planned("five_axis_gripper_arm.urdf")


def test_the_ready_pose_looks_straight_down_from_the_view_height(six_axis):
    model, plan = six_axis
    assert not plan.position_only and len(plan.ready_pose) == 6
    q = np.array(plan.ready_pose)
    assert model.chain.within_limits(q)
    eye, rotation = tool_camera.camera_pose(model.key, q)
    assert float(rotation[:, 2] @ [0.0, 0.0, 1.0]) > COS_1_DEG
    assert eye[2] == pytest.approx(plan.view_height_m, abs=1e-3)
    assert plan.view_height_m in workspace.HEIGHTS_M
    # Over the ring's middle, with the reach the random samples saw beyond the ring.
    near, far = plan.object_reach_m
    assert 0.0 < near < math.hypot(eye[0], eye[1]) < far < plan.reach_m
    assert tool_camera.camera_depth(eye, rotation) == pytest.approx(plan.view_height_m, abs=1e-3)


def test_every_point_of_the_ring_is_reached_looking_down(six_axis):
    model, plan = six_axis
    near, far = plan.object_reach_m
    assert far - near > 0.1
    radii = np.linspace(near, far, 4)
    eyes = [[r * math.cos(a), r * math.sin(a), plan.view_height_m] for r in radii for a in HEADINGS]
    targets = np.stack([tool_camera.tip_pose_for_camera(model.key, eye, 0.0) for eye in eyes])
    ik = SpatialIK(model.chain)
    found = ik.solve_batch(targets, restarts=128, rng=np.random.default_rng(1))
    assert found.ok.all(), [eyes[i] for i in np.flatnonzero(~found.ok)]
    for q, eye in zip(found.q, eyes):
        seen, rotation = tool_camera.camera_pose(model.key, q)
        assert seen == pytest.approx(eye, abs=1e-4)
        assert float(rotation[2, 2]) > COS_1_DEG
        assert model.chain.within_limits(q)


@pytest.mark.parametrize("arm", ["six_axis", "five_axis"])
def test_the_ring_lies_one_grid_step_inside_the_reachable_run(arm, request):
    """The documented margin: one grid step beyond either edge of the ring is still reached at
    every heading (the ring does not end where the arm does)."""
    model, plan = request.getfixturevalue(arm)
    step = plan.reach_m * 0.95 / (workspace.RING_STEPS - 1)  # the planning grid's radii step
    near, far = plan.object_reach_m
    eyes = [
        [r * math.cos(a), r * math.sin(a), plan.view_height_m]
        for r in (near - step, far + step)
        for a in HEADINGS
    ]
    eye_chain = workspace._eye_chain(model.chain, model.camera_in_tip)
    ik = SpatialIK(
        eye_chain,
        DLSOptions(tol_position=1e-4, tol_orientation=1e-3, position_only=plan.position_only),
    )
    targets = np.stack([tool_camera.looking_down(e, 0.0) for e in eyes])
    found = ik.solve_batch(targets, restarts=128, rng=np.random.default_rng(3))
    assert found.ok.all(), [eyes[i] for i in np.flatnonzero(~found.ok)]


def test_the_plan_is_the_same_for_the_same_seed(six_axis):
    model, plan = six_axis
    assert workspace.plan_views(model.chain, model.camera_in_tip) == plan


def test_five_joints_are_planned_with_the_camera_aimed_down_and_get_a_ring(five_axis):
    model, plan = five_axis
    assert model.chain.dof == 5 and plan.aim and not plan.position_only
    q = np.array(plan.ready_pose)
    assert len(q) == 5 and model.chain.within_limits(q)
    eye, rotation = tool_camera.camera_pose(model.key, q)
    assert eye[2] == pytest.approx(plan.view_height_m, abs=1e-3)
    assert rotation[2, 2] == pytest.approx(1.0, abs=1e-5)  # the camera looks straight down
    near, far = plan.object_reach_m
    assert 0.0 < near < math.hypot(eye[0], eye[1]) < far < plan.reach_m
    # The ring: the camera is aimed down over every point of it at the view height, at every heading.
    eyes = np.array(
        [
            [r * math.cos(a), r * math.sin(a), plan.view_height_m]
            for r in np.linspace(near, far, 4)
            for a in HEADINGS
        ]
    )
    eye_chain = workspace._eye_chain(model.chain, model.camera_in_tip)
    ik = SpatialIK(eye_chain, DLSOptions(aim=True))
    targets = np.stack([tool_camera.looking_down(e, 0.0) for e in eyes])
    found = ik.solve_batch(targets, restarts=64, rng=np.random.default_rng(2))
    assert found.ok.all(), eyes[~found.ok]


@pytest.mark.parametrize("arm", ["tipped six-joint chain", "random four-joint chain"])
def test_an_arm_that_aims_its_camera_nowhere_is_planned_looking_at_points(arm):
    """Documented (`plan_views`): an arm that cannot look straight down anywhere (a six-joint
    chain whose first axis is nearly horizontal) or aim its camera at all (four joints) is planned
    by position IK of the point `look_distance_m` along its optical axis: its ready pose looks
    down at a table point of its ring from that far, from above the table, its arm out of view."""
    if arm == "random four-joint chain":  # bench.ik_urdf's: random_chain_urdf(rng(104), 4)
        text = random_chain_urdf(np.random.default_rng(104), 4, name="random_chain_4dof")
        model = arms.register_urdf(text, None)
        chain, mount = model.chain, model.camera_in_tip
    else:
        chain = parse_urdf_arm(
            random_chain_urdf(np.random.default_rng(FALLBACK_SEED), 6), "tool0"
        ).chain
        assert abs(chain.joints[0].axis[2]) < 0.1  # the first axis is nearly horizontal
        mount = arms.camera_mount(0.05, 0.0)
    plan = workspace.plan_views(chain, mount)
    assert plan.position_only and plan.look_distance_m in workspace.LOOK_DISTANCES_M
    documented = " ".join(workspace.__doc__.split())
    assert "the arm is planned by looking at points" in documented
    q = np.array(plan.ready_pose)
    assert chain.within_limits(q)
    camera = chain.fk(q) @ mount
    assert camera[2, 2] >= workspace.LOOK_DOWN_MIN and camera[2, 3] == pytest.approx(
        plan.view_height_m, abs=1e-9
    )
    looked_at = camera[:3, 3] - plan.look_distance_m * camera[:3, 2]
    assert looked_at[2] == pytest.approx(0.0, abs=2e-4)
    near, far = plan.object_reach_m
    # (a ring of the least width has its middle at its far edge)
    assert 0.0 < near < math.hypot(looked_at[0], looked_at[1]) <= far + 1e-6
    # Its own links out of the view: looking at points near its base over its first link, the
    # random four-joint chain hid the objects placed there.
    eye_chain = workspace._eye_chain(chain, mount)
    assert not workspace._in_view(SpatialIK(eye_chain, DLSOptions(position_only=True)), q)
    tip_point = tool_camera.look_point(mount, plan.look_distance_m)
    assert np.allclose(chain.fk(q)[:3, :3] @ tip_point + chain.fk(q)[:3, 3], looked_at)


def test_a_chain_that_cannot_hold_the_camera_above_the_table_is_a_value_error():
    """Documented (`plan_views`): ValueError, naming the chain, when the eye cannot be put anywhere."""
    # One joint turning the tool about its own axis: the eye never leaves the base's z axis.
    text = """<robot name="spinner">
      <link name="base_link"/><link name="tool0"/>
      <joint name="spin" type="revolute">
        <parent link="base_link"/><child link="tool0"/><origin xyz="0 0 0.3"/>
        <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="1"/>
      </joint>
    </robot>"""
    chain = parse_urdf_arm(text, "tool0").chain
    assert (
        "ValueError when the camera eye cannot be put anywhere above the table"
        in workspace.plan_views.__doc__
    )
    with pytest.raises(
        ValueError, match="chain 'spinner': the camera cannot be held above the table"
    ):
        workspace.plan_views(chain, arms.camera_mount(0.05, 0.0))


def test_the_ready_pose_keeps_the_arm_out_of_the_cameras_view(six_axis):
    """Documented (`_ready_pose`): of the solutions looking down from the ring's middle, one whose
    arm stays out of the camera's view cone. The same view with the elbow folded down under the
    camera (a solution the IK also finds there) is one the camera would see its arm from."""
    model, plan = six_axis
    ik = SpatialIK(workspace._eye_chain(model.chain, model.camera_in_tip))
    ready = np.array(plan.ready_pose)
    assert not workspace._in_view(ik, ready)
    elbow_down = np.array([-0.225, -0.031, -1.648, 0.109, -1.571, -1.796])
    camera = ik.fk(elbow_down)
    assert camera[:3, 2] == pytest.approx([0, 0, 1], abs=1e-3)  # it looks straight down too
    elbow = model.chain.joint_frames(elbow_down)[0][2, :3, 3]
    assert elbow[2] < 0.15 and np.hypot(*(elbow[:2] - camera[:2, 3])) < 0.12  # under the camera
    assert workspace._in_view(ik, elbow_down)
    assert plan.view_yaw_rad in (0.0, math.pi)


def test_an_arm_that_looks_down_only_near_the_table_views_its_ring_obliquely():
    """The desk arm points its gripper straight down only a few centimetres above the table: it
    is planned at a tilt of `TILTS_RAD`, leaning away from its pan axis, and every point of the
    ring is viewed so from the view height at every heading its pan turns to."""
    model = arms.register_urdf((ARMS_DIR / "desk_arm_5dof.urdf").read_text(), None)
    eye_chain = workspace._eye_chain(model.chain, model.camera_in_tip)
    straight_down = workspace._plan(eye_chain, "aim", np.random.default_rng(0))
    assert straight_down is None or straight_down.view_depth_m < workspace.GOOD_VIEW_DEPTH_M
    plan = workspace.plan_views(model.chain, model.camera_in_tip)
    assert plan.aim and not plan.position_only
    assert plan.view_tilt_rad in workspace.TILTS_RAD and plan.view_tilt_rad > 0
    if straight_down is not None:
        assert plan.view_depth_m > straight_down.view_depth_m
    # The ready pose views a point of the ring at the tilt, from the view height.
    q = np.array(plan.ready_pose)
    assert model.chain.within_limits(q)
    eye, rotation = tool_camera.camera_pose(model.key, q)
    assert eye[2] == pytest.approx(plan.view_height_m, abs=1e-3)
    assert rotation[2, 2] == pytest.approx(math.cos(plan.view_tilt_rad), abs=1e-3)
    viewed = tool_camera.table_point(
        eye, rotation, [0.0, 0.0], tool_camera.camera_depth(eye, rotation)
    )
    near, far = plan.object_reach_m
    assert near < math.hypot(viewed[0], viewed[1]) < far
    # The ring, at every heading within the pan's ±1.9 rad.
    centre = tool_camera.lean_centre(model.chain)
    points = [
        (r * math.cos(a), r * math.sin(a), 0.0)
        for r in np.linspace(near, far, 4)
        for a in HEADINGS
        if abs(a) < 1.9
    ]
    targets = np.stack(
        [
            tool_camera.viewing(p, plan.view_height_m, plan.view_tilt_rad, 0.0, centre)
            for p in points
        ]
    )
    ik = SpatialIK(eye_chain, DLSOptions(aim=True))
    found = ik.solve_batch(targets, restarts=64, rng=np.random.default_rng(2))
    assert len(points) == 20 and found.ok.all(), np.array(points)[~found.ok]
    # Its pan does not turn it all round: objects go within the arc its ±1.9 rad turn the ready
    # view through, not behind it.
    assert plan.object_headings_rad is not None
    start, end = plan.object_headings_rad
    assert -1.9 - 1e-4 <= start < 0 < end <= 1.9 + 1e-4
    assert workspace.within_headings(plan.object_headings_rad, *viewed[:2])
    assert not workspace.within_headings(plan.object_headings_rad, -0.3, 0.0)


def test_the_headings_arc_is_the_ready_view_turned_through_the_pans_range():
    """`_base_arc`: an arm whose first joint turns about the vertical with less than a full turn
    reaches the ready view's ring point over the headings that joint turns it through; an arm
    turning all round, or whose first axis is not vertical, gets none (all round)."""
    model = arms.register_urdf((ARMS_DIR / "desk_arm_5dof.urdf").read_text(), None)
    chain = model.chain
    ready = np.zeros(chain.dof)
    ready[0] = 0.4
    point = (0.3 * math.cos(0.4), 0.3 * math.sin(0.4))  # the view turns with the pan
    arc = workspace._base_arc(chain, ready, point)
    assert arc == pytest.approx((chain.lower[0], chain.upper[0]))
    assert workspace.within_headings(arc, math.cos(1.8), math.sin(1.8))
    assert not workspace.within_headings(arc, math.cos(2.0), math.sin(2.0))
    assert not workspace.within_headings(arc, -1.0, 0.0)
    assert workspace.within_headings(None, -1.0, -1.0)
    # A full turn: no arc.
    from dataclasses import replace

    full = replace(
        chain,
        joints=(replace(chain.joints[0], lower=-math.pi, upper=math.pi), *chain.joints[1:]),
    )
    assert workspace._base_arc(full, ready, point) is None
    iiwa = arms.get("kuka_iiwa").chain  # ±170°, but the ring reached all round: the plan's
    assert (
        workspace.plan_views(iiwa, arms.get("kuka_iiwa").camera_in_tip).object_headings_rad is None
    )
