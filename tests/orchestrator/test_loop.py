"""Pure core of the control loop and the latency tracker: no transport."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common.messages import (
    DetectedObject,
    Detection,
    IKRequest,
    IKResponse,
    JointTarget,
    RobotDescription,
)
from services.kinematics.planar2r import Planar2R
from services.orchestrator.latency import LatencyTracker, percentile
from services.orchestrator.loop import ControlLoop, Outcome, Pending

NOW = 1000.0


def description(link_lengths=(0.5, 0.4), robot="arm0") -> RobotDescription:
    return RobotDescription(
        robot=robot,
        arm="planar2r",
        link_lengths=list(link_lengths),
        joint_names=["joint1", "joint2"],
        joint_limits=[[-math.pi, math.pi], [-math.pi, math.pi]],
    )


def describe_default(robot: str) -> RobotDescription:
    return description(robot=robot)


def detection(
    stamp: float = NOW - 0.010, objects: list[list[float]] | None = None, q=(0.3, 0.8), trace="t1"
) -> Detection:
    objs = [[0.05, -0.02]] if objects is None else objects
    return Detection(
        stamp=stamp,
        render_started=stamp - 0.002,
        received=stamp + 0.0003,
        detected=stamp + 0.0011,
        trace_id=trace,
        robot="arm0",
        joint_position=list(q),
        objects=[DetectedObject(position=o, pixel=[10.0, 20.0], area_px=50.0) for o in objs],
    )


class FakeIK:
    """The pinn service's side: answers the analytic IK for the requested world target."""

    def __init__(self, arm: Planar2R, answer: str = "ok") -> None:
        self.arm = arm
        self.answer = answer
        self.requests: list[IKRequest] = []

    def __call__(self, request: IKRequest) -> IKResponse | None:
        self.requests.append(request)
        if self.answer == "none":
            return None
        if self.answer == "error":
            return IKResponse(ok=False, error="no model deployed for robot 'arm0'")
        q = self.arm.ik_analytic(np.asarray(request.targets[0]))
        return IKResponse(model_id="m1", joint_positions=[q.tolist()], reachable=[True])


@pytest.fixture
def rig():
    arm = Planar2R()
    ik = FakeIK(arm)
    published: list[JointTarget] = []
    tracker = LatencyTracker()
    clock = {"t": NOW}
    loop = ControlLoop(
        describe_default,
        ik,
        published.append,
        lambda robot, stage, ms: tracker.record(stage, ms),
        stale_after_s=0.5,
        clock=lambda: clock["t"],
    )
    return arm, ik, published, tracker, loop, clock


def test_a_seen_object_becomes_a_joint_target_reaching_its_world_position(rig):
    arm, ik, published, _tracker, loop, _ = rig
    det = detection()
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.PUBLISHED
    # eq. 9–10 with the joints at image time
    expected_world = arm.camera_to_world(np.array([0.05, -0.02]), np.array([0.3, 0.8]))
    assert np.allclose(step.world_target, expected_world)
    (request,) = ik.requests
    assert np.allclose(request.targets[0], expected_world)
    assert request.joint_positions == [0.3, 0.8] and request.trace_id == "t1"
    (target,) = published
    assert target.trace_id == "t1" and target.image_stamp == det.stamp and target.model_id == "m1"
    assert np.allclose(arm.fk(np.array(target.position)), expected_world, atol=1e-9)
    assert loop.last_target("arm0") == target and loop.last_detection("arm0") == det


def test_latency_of_every_stage_is_recorded_from_the_trace_stamps(rig):
    *_, tracker, loop, _ = rig
    loop.handle(detection(), received=NOW - 0.008, taken=NOW - 0.007)
    summary = tracker.summary()
    assert list(summary) == [
        "render",
        "image_transport",
        "detection",
        "detection_transport",
        "queue",
        "ik",
        "publish",
        "end_to_end",
    ]
    assert summary["render"]["p50"] == pytest.approx(2.0)
    assert summary["image_transport"]["p50"] == pytest.approx(0.3)
    assert summary["detection"]["p50"] == pytest.approx(0.8)
    assert summary["detection_transport"]["p50"] == pytest.approx(10 - 8 - 1.1)
    assert summary["queue"]["p50"] == pytest.approx(1.0)
    # The clock is frozen at NOW: image stamp → publish is 10 ms.
    assert summary["end_to_end"]["p50"] == pytest.approx(10.0)
    assert all(v["count"] == 1 for v in summary.values())


def test_nothing_seen_does_nothing(rig):
    _, ik, published, tracker, loop, _ = rig
    step = loop.handle(detection(objects=[]), received=NOW)
    assert step.outcome is Outcome.NO_OBJECT and not ik.requests and not published
    assert "end_to_end" not in tracker.summary()


def test_a_stale_detection_is_skipped(rig):
    _, ik, published, _, loop, _ = rig
    step = loop.handle(detection(stamp=NOW - 0.6), received=NOW)
    assert step.outcome is Outcome.STALE and not ik.requests and not published


def test_a_detection_older_than_the_last_acted_on_is_skipped(rig):
    _, _ik, published, _, loop, _ = rig
    assert (
        loop.handle(detection(stamp=NOW - 0.01, trace="new"), received=NOW).outcome
        is Outcome.PUBLISHED
    )
    step = loop.handle(detection(stamp=NOW - 0.02, trace="old"), received=NOW)
    assert step.outcome is Outcome.OUT_OF_ORDER and [t.trace_id for t in published] == ["new"]


def test_no_ik_answer_publishes_nothing(rig):
    arm, _, published, _, _, _ = rig
    for answer, outcome in (("none", Outcome.IK_UNAVAILABLE), ("error", Outcome.IK_ERROR)):
        loop = ControlLoop(
            describe_default,
            FakeIK(arm, answer),
            published.append,
            lambda *_: None,
            clock=lambda: NOW,
        )
        step = loop.handle(detection(), received=NOW)
        assert step.outcome is outcome and not published
    assert "no model deployed" in step.reason


def test_each_robot_is_converted_with_its_own_geometry_and_waits_for_its_description():
    arms = {"arm0": Planar2R(0.5, 0.4), "arm1": Planar2R(0.3, 0.25)}
    known = {"arm0": description((0.5, 0.4))}
    requests: list[IKRequest] = []

    def ik(request: IKRequest) -> IKResponse:
        requests.append(request)
        q = arms[request.robot].ik_analytic(np.asarray(request.targets[0]))
        return IKResponse(model_id="m", joint_positions=[q.tolist()], reachable=[True])

    loop = ControlLoop(known.get, ik, lambda target: None, lambda *_: None, clock=lambda: NOW)
    other = detection().model_copy(update={"robot": "arm1"})
    assert loop.handle(other, received=NOW).outcome is Outcome.UNDESCRIBED and not requests
    known["arm1"] = description((0.3, 0.25), "arm1")
    for det in (detection(), other):
        step = loop.handle(det, received=NOW)
        assert step.outcome is Outcome.PUBLISHED
        expected = arms[det.robot].camera_to_world(np.array([0.05, -0.02]), np.array([0.3, 0.8]))
        assert np.allclose(step.world_target, expected)
    assert not np.allclose(requests[0].targets[0], requests[1].targets[0])


def test_a_detection_with_the_wrong_joint_count_is_invalid(rig):
    _, ik, _published, _, loop, _ = rig
    step = loop.handle(detection(q=(0.1, 0.2, 0.3)), received=NOW)
    assert step.outcome is Outcome.INVALID and "joint_position" in step.reason and not ik.requests


def test_latency_tracker_percentiles_counts_and_bounds():
    tracker = LatencyTracker(max_samples=100)
    for ms in range(1, 101):
        tracker.record("ik", float(ms))
    tracker.record("ik", math.nan)  # never a sample
    s = tracker.summary()["ik"]
    assert (
        s["p50"] == pytest.approx(50.5) and s["p99"] == pytest.approx(99.01) and s["count"] == 100
    )
    for _ in range(100):
        tracker.record("ik", 1000.0)
    s = tracker.summary()["ik"]
    assert s["p50"] == 1000.0 and s["count"] == 200 and len(tracker.samples("ik")) == 100
    assert math.isnan(percentile([], 0.5))


# ---------------------------------------------------------------- spatial arms


@pytest.mark.parametrize("arm_name", ["kuka_iiwa", "franka_panda"])
def test_a_spatial_arm_gets_the_tool_pose_that_puts_its_camera_over_the_object(rig, arm_name):
    from services.kinematics import tool_camera
    from services.kinematics.rotations import quaternion_matrix
    from services.kinematics.spatial_ik import SpatialIK

    _, ik, published, _, loop, _ = rig
    chain = tool_camera.arm_chain(arm_name)
    solver = SpatialIK(chain)
    # A pose with the camera 0.4 m up, looking straight down, turned by 0.3 rad.
    start = tool_camera.tip_pose_for_camera(arm_name, [0.5, 0.1, 0.4], 0.3)
    q0 = solver.solve(start, [chain.mid_pose()], rng=np.random.default_rng(0)).q
    eye, rotation = tool_camera.camera_pose(arm_name, q0)
    depth = tool_camera.camera_depth(eye, rotation)
    seen = np.array([0.04, -0.03])
    det = detection(q=q0.tolist()).model_copy(update={"arm": arm_name, "depth": depth})
    det.objects[0].position = seen.tolist()

    def answer(request: IKRequest) -> IKResponse:
        ik.requests.append(request)
        pose = request.poses[0]
        goal = np.eye(4)
        goal[:3, :3], goal[:3, 3] = quaternion_matrix(pose.orientation), pose.position
        q = solver.solve(goal, [np.asarray(request.joint_positions)]).q
        return IKResponse(model_id="m1", joint_positions=[q.tolist()], reachable=[True])

    loop._ik = answer
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.PUBLISHED, step.reason
    world = tool_camera.table_point(eye, rotation, seen, depth)
    assert np.allclose(step.world_target, world[:2]) and abs(world[2]) < 1e-12
    (request,) = ik.requests
    assert request.targets is None and request.joint_positions == q0.tolist() and not request.aim
    # Reaching the requested pose puts the camera eye 0.35 m straight above the object,
    # looking down, turned as it was (the smallest wrist motion).
    new_eye, new_rotation = tool_camera.camera_pose(arm_name, np.asarray(published[-1].position))
    assert np.allclose(new_eye, [world[0], world[1], 0.35], atol=1e-5)
    assert np.allclose(new_rotation[:, 2], [0, 0, 1], atol=1e-5)
    assert abs(tool_camera.camera_yaw(new_rotation) - tool_camera.camera_yaw(rotation)) < 1e-5


def test_a_spatial_detection_without_its_depth_or_with_the_wrong_joints_is_invalid(rig):
    _, ik, published, _, loop, _ = rig
    q7 = [0.0, 0.5, 0.0, -1.2, 0.0, 1.4, 0.0]
    for update, field in (
        ({"depth": 0.0}, "depth"),
        ({"depth": 0.4, "joint_position": q7[:6]}, "joint_position"),
    ):
        det = detection(q=q7).model_copy(update={"arm": "kuka_iiwa", **update})
        step = loop.handle(det, received=NOW - 0.008)
        assert step.outcome is Outcome.INVALID and step.reason.startswith(field)
    assert not ik.requests and not published


def test_a_spatial_answer_that_missed_the_pose_moves_nothing_and_the_loop_aims_from_then_on(rig):
    from services.kinematics import tool_camera

    _, _, published, _, loop, _ = rig
    q0 = [0.0, 0.539, 0.0, -1.613, 0.0, 0.990, 0.0]
    eye, rotation = tool_camera.camera_pose("kuka_iiwa", q0)
    det = detection(q=q0).model_copy(
        update={"arm": "kuka_iiwa", "depth": tool_camera.camera_depth(eye, rotation)}
    )
    asked: list[IKRequest] = []

    def missed(request: IKRequest) -> IKResponse:
        asked.append(request)
        return IKResponse(model_id="m1", joint_positions=[[0.3] * 7], reachable=[False])

    loop._ik = missed
    assert not loop.aiming("arm0")
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.IK_ERROR and "not reached" in step.reason
    assert not published
    # A full camera pose out of reach: from then on the loop asks for aims (the turn free),
    # which an arm whose wrist holds only some turns at a point can meet.
    assert not asked[0].aim and loop.aiming("arm0")
    later = det.model_copy(update={"stamp": det.stamp + 0.033, "trace_id": "t2"})
    loop.handle(later, received=NOW - 0.008 + 0.033)
    assert asked[1].aim and asked[1].poses[0].orientation is not None
    assert not loop.aiming("arm1")  # another robot's requests are its own


def test_a_urdf_arm_not_described_yet_is_waited_for_not_dropped_as_malformed(rig):
    """An image of a user's arm can come before its description: the loop waits (undescribed),
    it does not count the detection as malformed."""
    _, ik, published, _, loop, _ = rig
    det = detection(q=[0.1] * 6).model_copy(update={"arm": "urdf-0123456789ab", "depth": 0.35})
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.UNDESCRIBED and "not been described" in step.reason
    assert not ik.requests and not published


def planned_loop(model, ik, published):
    """(the plan, the ready joints, the camera's depth there, a loop) for a URDF arm described
    with its planned views, as sim_robot describes it."""
    from services.kinematics import tool_camera, workspace

    chain = model.chain
    plan = workspace.plan_views(chain, model.camera_in_tip)
    q0 = np.asarray(plan.ready_pose)
    eye, rotation = tool_camera.camera_pose(model.key, q0)
    described = RobotDescription(
        robot="arm0",
        arm=model.key,
        joint_names=list(chain.joint_names),
        joint_limits=np.stack([chain.lower, chain.upper], axis=1).tolist(),
        view_height_m=plan.view_height_m,
        view_tilt_rad=plan.view_tilt_rad,
        look_distance_m=plan.look_distance_m,
    )
    loop = ControlLoop(
        lambda robot: described,
        ik,
        published.append,
        lambda *_: None,
        stale_after_s=0.5,
        clock=lambda: NOW,
    )
    return plan, q0, tool_camera.camera_depth(eye, rotation), loop


@pytest.mark.parametrize(
    ("urdf", "tip"), [("five_axis_gripper_arm.urdf", "tool0"), ("desk_arm_5dof.urdf", None)]
)
def test_an_arm_of_five_joints_aims_its_camera_at_the_object_from_its_view(rig, urdf, tip):
    """Five joints cannot also hold the camera's turn: the loop asks for an aim (`IKRequest.aim`),
    and its answer puts the camera's optical axis on the object from the view height: straight
    down (the five-axis arm), or at the described tilt, leaning away from the base (the desk arm,
    which looks straight down only from a few centimetres up)."""
    from pathlib import Path

    from services.kinematics import arms, tool_camera
    from services.kinematics.rotations import quaternion_matrix
    from services.kinematics.spatial_ik import DLSOptions, SpatialIK

    text = (Path(__file__).parents[1] / "data" / "arms" / urdf).read_text()
    model = arms.register_urdf(text, tip)
    chain = model.chain
    assert chain.dof == 5
    _, ik, published, _, _, _ = rig
    plan, q0, depth, loop = planned_loop(model, ik, published)
    eye, rotation = tool_camera.camera_pose(model.key, q0)
    assert (plan.view_tilt_rad > 0) == (urdf == "desk_arm_5dof.urdf")
    aiming = SpatialIK(chain, DLSOptions(aim=True))
    seen = np.array([0.03, 0.02])
    det = detection(q=q0.tolist()).model_copy(update={"arm": model.key, "depth": depth})
    det.objects[0].position = seen.tolist()

    def answer(request: IKRequest) -> IKResponse:
        ik.requests.append(request)
        goal = np.eye(4)
        goal[:3, :3], goal[:3, 3] = (
            quaternion_matrix(request.poses[0].orientation),
            request.poses[0].position,
        )
        found = aiming.solve(
            goal, [np.asarray(request.joint_positions)], rng=np.random.default_rng(0)
        )
        return IKResponse(model_id="m1", joint_positions=[found.q.tolist()], reachable=[found.ok])

    loop._ik = answer
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.PUBLISHED, step.reason
    (request,) = ik.requests
    assert request.aim and request.poses[0].orientation is not None
    world = tool_camera.table_point(eye, rotation, seen, depth)
    new_eye, new_rotation = tool_camera.camera_pose(model.key, np.asarray(published[-1].position))
    assert new_eye[2] == pytest.approx(plan.view_height_m, abs=1e-5)
    assert new_rotation[2, 2] == pytest.approx(math.cos(plan.view_tilt_rad), abs=1e-5)
    new_depth = tool_camera.camera_depth(new_eye, new_rotation)
    centre = tool_camera.table_point(new_eye, new_rotation, np.zeros(2), new_depth)
    assert np.allclose(centre[:2], world[:2], atol=1e-4)
    # The eye stands between the object and the base's turning axis (nearer it by h·tan tilt).
    lean = np.asarray(tool_camera.lean_centre(chain))
    assert np.hypot(*(world[:2] - lean)) - np.hypot(*(new_eye[:2] - lean)) == pytest.approx(
        plan.view_height_m * math.tan(plan.view_tilt_rad), abs=1e-4
    )


def test_an_arm_that_aims_its_camera_nowhere_asks_for_its_look_point_on_the_object(rig):
    """A four-joint arm is described with a look distance (`workspace` plans it looking at
    points): the loop asks for the position of the point that far along its optical axis
    (`IKRequest.tool_point_m`), set on the object; the answer's camera looks at the object."""
    from dataclasses import replace

    from services.kinematics import arms, tool_camera
    from services.kinematics.random_arm import random_chain_urdf
    from services.kinematics.spatial_ik import DLSOptions, SpatialIK

    text = random_chain_urdf(np.random.default_rng(104), 4, name="random_chain_4dof")
    model = arms.register_urdf(text, None)
    chain = model.chain
    _, ik, published, _, _, _ = rig
    plan, q0, depth, loop = planned_loop(model, ik, published)
    assert plan.look_distance_m > 0
    eye, rotation = tool_camera.camera_pose(model.key, q0)
    point = tool_camera.look_point(model.camera_in_tip, plan.look_distance_m)
    offset = np.eye(4)
    offset[:3, 3] = point
    looking = SpatialIK(
        replace(chain, tip_offset=chain.tip_offset @ offset), DLSOptions(position_only=True)
    )
    seen = np.array([0.01, -0.01])
    det = detection(q=q0.tolist()).model_copy(update={"arm": model.key, "depth": depth})
    det.objects[0].position = seen.tolist()

    def answer(request: IKRequest) -> IKResponse:
        ik.requests.append(request)
        goal = np.eye(4)
        goal[:3, 3] = request.poses[0].position
        found = looking.solve(goal, [np.asarray(request.joint_positions)])
        return IKResponse(model_id="m1", joint_positions=[found.q.tolist()], reachable=[found.ok])

    loop._ik = answer
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.PUBLISHED, step.reason
    (request,) = ik.requests
    world = tool_camera.table_point(eye, rotation, seen, depth)
    assert not request.aim and request.poses[0].orientation is None
    assert np.allclose(request.tool_point_m, point) and np.allclose(
        request.poses[0].position, world
    )
    new_eye, new_rotation = tool_camera.camera_pose(model.key, np.asarray(published[-1].position))
    centre = tool_camera.table_point(
        new_eye, new_rotation, np.zeros(2), tool_camera.camera_depth(new_eye, new_rotation)
    )
    assert np.allclose(centre, world, atol=1e-4)


def test_a_look_asks_pinn_to_keep_the_camera_on_the_table_and_publish(rig):
    """A look leaves four joints one to spare: an exact answer may face the camera to the horizon
    or put it under the table. The loop asks pinn to keep only answers whose camera looks down
    at the table (`IKRequest.look_down`, checked where the solutions are searched) and, as for
    any request, to publish the target itself; an answer with no such solution (`out_of_view`)
    is not acted on, and the goal counts as unreached."""
    from services.kinematics import arms
    from services.kinematics.random_arm import random_chain_urdf

    model = arms.register_urdf(
        random_chain_urdf(np.random.default_rng(104), 4, name="random_chain_4dof"), None
    )
    _, ik, published, _, _, _ = rig
    _, q0, depth, loop = planned_loop(model, ik, published)
    loop.direct_targets = True

    def answer(request: IKRequest) -> IKResponse:
        ik.requests.append(request)
        return IKResponse(
            model_id="m1",
            joint_positions=[q0.tolist()],
            reachable=[False],
            reason=["out_of_view"],
            withheld="unreached",
        )

    loop._ik = answer
    det = detection(q=q0.tolist()).model_copy(update={"arm": model.key, "depth": depth})
    det.objects[0].position = [0.01, -0.01]
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.IK_ERROR and "from the table" in step.reason
    assert not published
    (request,) = ik.requests
    assert request.tool_point_m is not None and request.look_down and request.publish_target
    assert loop._selector(det.robot).goal.unreachable_answers == 1


def test_in_a_cell_with_obstacles_the_loop_asks_for_a_free_way_and_skips_a_blocked_object(rig):
    from services.kinematics import tool_camera

    _, _, published, _, loop, _ = rig
    q0 = [0.0, 0.539, 0.0, -1.613, 0.0, 0.990, 0.0]
    eye, rotation = tool_camera.camera_pose("kuka_iiwa", q0)
    det = detection(q=q0).model_copy(
        update={"arm": "kuka_iiwa", "depth": tool_camera.camera_depth(eye, rotation)}
    )
    asked: list[IKRequest] = []

    def blocked(request: IKRequest) -> IKResponse:
        """Reachable, but only by colliding: refused when collisions are to be avoided."""
        asked.append(request)
        if not request.avoid_collisions:
            return IKResponse(model_id="m1", joint_positions=[[0.3] * 7], reachable=[True])
        return IKResponse(
            model_id="m1", joint_positions=[[0.3] * 7], reachable=[False], reason=["collision"]
        )

    loop._ik = blocked
    # Without obstacles the request is today's: one solution, no collision checks.
    loop.handle(det, received=NOW - 0.008)
    assert not asked[-1].avoid_collisions and asked[-1].solutions == 1
    loop._has_obstacles = lambda robot: robot == "arm0"
    for k in range(3):  # the selector gives a goal up after `unreachable_after` answers
        later = det.model_copy(update={"stamp": det.stamp + 0.001 * (k + 1)})
        step = loop.handle(later, received=NOW - 0.008)
        assert step.outcome is Outcome.BLOCKED and "collides" in step.reason
        request = asked[-1]
        assert request.avoid_collisions and request.check_path and request.solutions > 1
        assert request.joint_positions == q0  # the way is checked from where the arm is
    assert len(published) == 1  # only the answer without obstacles moved the arm
    goals = loop.goals("arm0")
    assert goals.goal is None and len(goals.blocked) == 1 and goals.blocked == goals.unreachable


# ---------------------------------------------------------------- holds (a ROS trajectory drives)


def test_a_held_robot_gets_no_target_and_the_loop_resumes_once_every_hold_is_released(rig):
    _, ik, published, _, loop, _ = rig
    a, b = "pinnbot/robots/arm0/held_by/ros_trajectory/g1", "pinnbot/robots/arm0/held_by/x/g2"
    loop.hold("arm0", a, "ros_trajectory")
    assert loop.held_by("arm0") == "ros_trajectory" and loop.held_by("arm1") is None
    step = loop.handle(detection(stamp=NOW - 0.03), received=NOW)
    assert step.outcome is Outcome.HELD and step.reason == "held by ros_trajectory"
    assert not ik.requests and not published
    assert loop.last_detection("arm0").stamp == NOW - 0.03  # seen, not acted on
    # A pre-empting goal's hold comes before the old one goes: still held, no gap.
    loop.hold("arm0", b, "x")
    loop.release("arm0", a)
    assert loop.handle(detection(stamp=NOW - 0.02), received=NOW).outcome is Outcome.HELD
    assert loop.held_by("arm0") == "x"
    loop.release("arm0", b)
    loop.release("arm0", b)  # twice: nothing more to release
    assert loop.held_by("arm0") is None
    step = loop.handle(detection(stamp=NOW - 0.01), received=NOW)
    assert step.outcome is Outcome.PUBLISHED and len(published) == 1


def test_an_ik_answer_that_comes_after_the_hold_began_publishes_nothing(rig):
    _, ik, published, _, loop, _ = rig
    pending = loop.begin(detection(), received=NOW)
    assert isinstance(pending, Pending)  # the IK request is on its way
    loop.hold("arm0", "h", "ros_trajectory")
    step = loop.finish(pending, ik(pending.request))
    assert step.outcome is Outcome.HELD and step.world_target == pending.world_target
    assert not published and loop.last_target("arm0") is None
    loop.release("arm0", "h")
    assert loop.handle(detection(stamp=NOW - 0.005), received=NOW).outcome is Outcome.PUBLISHED


class PinnPublishes(FakeIK):
    """A pinn that publishes the loop's target itself (`publish_target`): onto `bus`, stamped
    `published_at`, unless it withholds it (`withheld`)."""

    def __init__(self, arm: Planar2R, bus: list[JointTarget], withheld: str = "") -> None:
        super().__init__(arm)
        self.bus = bus
        self.withheld = withheld
        self.published_at = NOW + 0.0005

    def __call__(self, request: IKRequest) -> IKResponse | None:
        answer = super().__call__(request)
        assert answer is not None and request.publish_target
        if self.withheld:
            answer.withheld = self.withheld
        else:
            answer.published_stamp = self.published_at
            self.bus.append(JointTarget(**_target_fields(request, answer, self.published_at)))
        return answer


def _target_fields(request: IKRequest, answer: IKResponse, stamp: float) -> dict:
    return {
        "stamp": stamp,
        "trace_id": request.trace_id,
        "robot": request.robot,
        "position": answer.joint_positions[0],
        "model_id": answer.model_id,
        "image_stamp": request.image_stamp,
    }


def direct_rig(withheld: str = "", silent: bool = False):
    """(pinn, its targets, the loop's targets, tracker, loop); `silent`: a pinn from before
    `publish_target`, which neither publishes nor says why not."""
    arm = Planar2R()
    by_pinn: list[JointTarget] = []
    by_loop: list[JointTarget] = []
    tracker = LatencyTracker()
    ik = FakeIK(arm) if silent else PinnPublishes(arm, by_pinn, withheld)
    loop = ControlLoop(
        describe_default,
        ik,
        by_loop.append,
        lambda robot, stage, ms: tracker.record(stage, ms),
        clock=lambda: NOW,
        direct_targets=True,
    )
    return ik, by_pinn, by_loop, tracker, loop


def test_with_direct_targets_pinn_publishes_and_the_loop_only_accounts_for_it():
    ik, by_pinn, by_loop, tracker, loop = direct_rig()
    det = detection()
    step = loop.handle(det, received=NOW - 0.008)
    (request,) = ik.requests
    assert request.publish_target and request.image_stamp == det.stamp and request.trace_id == "t1"
    assert by_loop == [] and len(by_pinn) == 1
    assert step.outcome is Outcome.PUBLISHED and step.target == by_pinn[0]
    assert loop.last_target("arm0") == by_pinn[0]
    summary = tracker.summary()
    assert summary["end_to_end"]["p50"] == pytest.approx((ik.published_at - det.stamp) * 1e3)
    assert summary["ik_target"]["p50"] == pytest.approx(0.5)  # sent at NOW, out at NOW + 0.5 ms
    assert "publish" not in summary  # nothing published from the loop's process


@pytest.mark.parametrize(
    "withheld, outcome", [("held", Outcome.HELD), ("out_of_order", Outcome.OUT_OF_ORDER)]
)
def test_a_target_pinn_withheld_is_not_published_by_the_loop_either(withheld, outcome):
    _ik, by_pinn, by_loop, _tracker, loop = direct_rig(withheld)
    step = loop.handle(detection(), received=NOW - 0.008)
    assert step.outcome is outcome and withheld in step.reason
    assert by_pinn == [] and by_loop == [] and loop.last_target("arm0") is None


@pytest.mark.parametrize("silent", [False, True])
def test_a_pinn_that_publishes_no_targets_leaves_it_to_the_loop(silent):
    _ik, by_pinn, by_loop, _tracker, loop = direct_rig("unpublished", silent=silent)
    det = detection()
    step = loop.handle(det, received=NOW - 0.008)
    assert step.outcome is Outcome.PUBLISHED and by_pinn == []
    assert by_loop == [step.target] and step.target.image_stamp == det.stamp


def test_the_rule_of_what_the_loop_acts_on():
    from services.common import loop_targets

    planar = IKRequest(targets=[[0.5, 0.3]])
    spatial = IKRequest(poses=[{"position": [0.4, 0.0, 0.3]}])
    ok = IKResponse(joint_positions=[[0.1, 0.2]], reachable=[True])
    missed = IKResponse(joint_positions=[[0.1, 0.2]], reachable=[False], reason=["unreachable"])
    collides = IKResponse(joint_positions=[[0.1, 0.2]], reachable=[False], reason=["collision"])
    assert loop_targets.withheld(planar, ok) is None
    assert loop_targets.withheld(planar, missed) is None  # the nearest reachable point
    assert loop_targets.withheld(spatial, missed) == loop_targets.UNREACHED
    assert loop_targets.withheld(spatial, collides) == loop_targets.BLOCKED
    assert loop_targets.withheld(planar, IKResponse(ok=False, error="x")) == loop_targets.ERROR
    assert loop_targets.withheld(planar, IKResponse()) == loop_targets.ERROR
