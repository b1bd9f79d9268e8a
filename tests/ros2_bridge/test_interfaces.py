"""The services and actions in rosbags' store (pure): their RIHS01 hashes against published ones,
their CDR round trips, the keys rmw_zenoh gives them, the refusals of `/compute_ik` (MoveIt's
error codes) and of a trajectory goal (control_msgs' codes), and a trajectory's interpolation."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from services.common.messages import IKResponse, RobotDescription
from services.ros2_bridge import compute_ik, ros_keys, trajectory
from services.ros2_bridge.interfaces import default, register_folder, rihs01
from services.ros2_bridge.robot_model import RobotModel
from services.ros2_bridge.wire import (
    CANCEL_GOAL,
    FOLLOW_JOINT_TRAJECTORY,
    GET_POSITION_IK,
    GOAL_STATUS_ARRAY,
    Codec,
)

HERE = Path(__file__).resolve().parent
CODEC = Codec("jazzy")


@pytest.fixture(scope="module")
def store():
    s = get_typestore(Stores.ROS2_JAZZY)
    register_folder(s)
    register_folder(s, HERE / "interfaces")  # example_interfaces' AddTwoInts and Fibonacci
    return s


# Published hashes: AddTwoInts from rmw_zenoh's docs/design.md (its `add_two_ints` key and SS
# token); Fibonacci's five action entities as an rmw_zenoh_cpp action server declares them (a
# public rmw_zenoh client's tests); GoalStatusArray and CancelGoal the same source.
PUBLISHED = {
    "example_interfaces/srv/AddTwoInts": "e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a",
    "example_interfaces/action/Fibonacci_SendGoal": "d1a57fb2a4afe8c21e34fb10db206f16ce6729b28531141472df92277c55b557",
    "example_interfaces/action/Fibonacci_GetResult": "1b0de0d5d29dc955d92f546706568428632771db13ec84c15ec1c1a59f424a57",
    "example_interfaces/action/Fibonacci_FeedbackMessage": "c1de71afd52e49a89c53d8262366884185bc0a02f78ce051c4e46b0a7fe59bb2",
    "action_msgs/srv/CancelGoal": "573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a",
    "action_msgs/msg/GoalStatusArray": "6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e",
}


@pytest.mark.parametrize("type_name", sorted(PUBLISHED))
def test_service_and_action_hashes_are_the_published_ones(store, type_name) -> None:
    assert rihs01(store, type_name) == f"RIHS01_{PUBLISHED[type_name]}"


def test_rosbags_own_hash_differs_for_services_because_of_char(store) -> None:
    # rosbags hashes ServiceEventInfo's `char[16] client_gid` as char; rosidl makes it uint8
    assert store.hash_rihs01("example_interfaces/srv/AddTwoInts") != rihs01(
        store, "example_interfaces/srv/AddTwoInts"
    )
    assert rihs01(store, "sensor_msgs/msg/JointState") == store.hash_rihs01(
        "sensor_msgs/msg/JointState"
    )


def test_the_bridges_codec_hashes_its_services_and_actions() -> None:
    # pinned against our own computation (no published value found): a change of the .srv /
    # .action files or of the hashing shows here
    assert CODEC.type_hash(GET_POSITION_IK) == (
        "RIHS01_054ed6f6f71a09b01b5246c5d80beb4dacc6f444f58df039849c76292933e9e3"
    )
    assert CODEC.type_hash(f"{FOLLOW_JOINT_TRAJECTORY}_SendGoal") == (
        "RIHS01_b13789dddc325a7a962825c45e28c77d37237ec129dd0c34dc5994562938c57f"
    )
    assert CODEC.type_hash(CANCEL_GOAL) == f"RIHS01_{PUBLISHED[CANCEL_GOAL]}"
    assert Codec("humble").type_hash(GET_POSITION_IK) == "TypeHashNotSupported"


def test_service_and_action_keys_as_rmw_zenoh_names_them() -> None:
    key = ros_keys.topic_key(0, "/compute_ik", GET_POSITION_IK, "RIHS01_x")
    assert key == "0/compute_ik/moveit_msgs::srv::dds_::GetPositionIK_/RIHS01_x"
    action = ros_keys.follow_joint_trajectory("arm0", "joint_trajectory_controller", root=True)
    assert action == "/joint_trajectory_controller/follow_joint_trajectory"
    assert ros_keys.follow_joint_trajectory("arm1", "jtc") == "/arm1/jtc/follow_joint_trajectory"
    send = ros_keys.topic_key(
        0, ros_keys.action_part(action, "send_goal"), f"{FOLLOW_JOINT_TRAJECTORY}_SendGoal", "H"
    )
    assert send == (
        "0/joint_trajectory_controller/follow_joint_trajectory/_action/send_goal/"
        "control_msgs::action::dds_::FollowJointTrajectory_SendGoal_/H"
    )
    token = ros_keys.endpoint_token(
        0, "z", 0, 3, "SS", "pinnbot_bridge", "/compute_ik", GET_POSITION_IK, "H", "::,10:,:,:,,"
    )
    assert token == (
        "@ros2_lv/0/z/0/3/SS/%/%/pinnbot_bridge/%compute_ik/"
        "moveit_msgs::srv::dds_::GetPositionIK_/H/::,10:,:,:,,"
    )


@pytest.mark.parametrize(
    "type_name",
    [
        f"{GET_POSITION_IK}_Request",
        f"{GET_POSITION_IK}_Response",
        f"{FOLLOW_JOINT_TRAJECTORY}_SendGoal_Request",
        f"{FOLLOW_JOINT_TRAJECTORY}_SendGoal_Response",
        f"{FOLLOW_JOINT_TRAJECTORY}_GetResult_Response",
        f"{FOLLOW_JOINT_TRAJECTORY}_FeedbackMessage",
        f"{CANCEL_GOAL}_Request",
        f"{CANCEL_GOAL}_Response",
        GOAL_STATUS_ARRAY,
    ],
)
def test_cdr_round_trip(type_name) -> None:
    message = default(CODEC.store, type_name)
    raw = CODEC.serialize(message)
    assert CODEC.serialize(CODEC.deserialize(raw, type_name)) == raw


def test_a_get_position_ik_request_round_trips_its_fields() -> None:
    s = CODEC.store
    ik = default(
        s,
        "moveit_msgs/msg/PositionIKRequest",
        group_name="arm0",
        ik_link_name="tool",
        avoid_collisions=True,
        pose_stamped=default(s, "geometry_msgs/msg/PoseStamped"),
    )
    ik.pose_stamped.pose.position.x = 0.5
    ik.robot_state.joint_state.name = ["joint1"]
    ik.robot_state.joint_state.position = np.array([0.25])
    raw = CODEC.serialize(default(s, f"{GET_POSITION_IK}_Request", ik_request=ik))
    back = CODEC.deserialize(raw, f"{GET_POSITION_IK}_Request").ik_request
    assert (back.group_name, back.ik_link_name, back.avoid_collisions) == ("arm0", "tool", True)
    assert back.pose_stamped.pose.position.x == 0.5
    assert list(back.robot_state.joint_state.position) == [0.25]


# ---------------------------------------------------------------- /compute_ik refusals


def planar_model(several: bool = False) -> RobotModel:
    d = RobotDescription(
        robot="arm0",
        arm="planar2r",
        link_lengths=[0.5, 0.4],
        joint_names=["joint1", "joint2"],
        joint_limits=[[-3.0, 3.0], [-3.0, 3.0]],
    )
    return RobotModel.of(d, several)


def ik_message(group="arm0", frame="world", link="", x=0.5, y=0.3, seed=None, links=()):
    s = CODEC.store
    ik = default(s, "moveit_msgs/msg/PositionIKRequest", group_name=group, ik_link_name=link)
    ik.ik_link_names = list(links)
    ik.pose_stamped.header.frame_id = frame
    ik.pose_stamped.pose.position.x, ik.pose_stamped.pose.position.y = x, y
    if seed is not None:
        ik.robot_state.joint_state.name = list(seed)
        ik.robot_state.joint_state.position = np.asarray(list(seed.values()), dtype=float)
    return NS(ik_request=ik)


def resolve(message, models=None, arm="planar2r", one=True, current=None):
    models = {"arm0": planar_model()} if models is None else models
    return compute_ik.resolve(message, models, arm, one, current or {}, 1.0)


def test_the_planar_tip_is_the_tool_and_the_chain_has_its_limits() -> None:
    model = planar_model()
    assert model.tip == "tool" and model.root == "base_link"
    assert [j.limits[:2] for j in model.chain_joints()] == [(-3.0, 3.0), (-3.0, 3.0)]


@pytest.mark.parametrize(
    ("message", "code"),
    [
        (ik_message(group="manipulator"), compute_ik.INVALID_GROUP_NAME),
        (ik_message(group=""), compute_ik.INVALID_GROUP_NAME),
        (ik_message(link="link1"), compute_ik.INVALID_LINK_NAME),
        (ik_message(links=["tool", "link2"]), compute_ik.INVALID_LINK_NAME),
        (ik_message(frame="camera_link"), compute_ik.FRAME_TRANSFORM_FAILURE),
        (ik_message(frame="map"), compute_ik.FRAME_TRANSFORM_FAILURE),
        (ik_message(x=float("nan")), compute_ik.FAILURE),
    ],
)
def test_compute_ik_refusals_carry_moveits_codes(message, code) -> None:
    refused = resolve(message)
    assert isinstance(refused, compute_ik.Refused) and refused.code == code, refused


def test_an_undescribed_robot_is_a_failure_not_a_bad_group() -> None:
    refused = resolve(ik_message(), models={"arm0": None})
    assert refused.code == compute_ik.FAILURE


def test_compute_ik_groups_frames_and_seed() -> None:
    by_arm = resolve(ik_message(group="planar2r", frame="base_link", link="tool"))
    assert by_arm.robot == "arm0" and by_arm.request.targets == [[0.5, 0.3]]
    assert isinstance(resolve(ik_message(group="planar2r"), one=False), compute_ik.Refused)
    seeded = resolve(ik_message(seed={"joint2": -1.0}), current={"arm0": [0.1, 0.2]})
    assert seeded.request.joint_positions == [0.1, -1.0]
    several = {"arm0": planar_model(several=True)}
    assert resolve(ik_message(frame="arm0/base_link"), models=several).robot == "arm0"
    assert isinstance(resolve(ik_message(frame="base_link"), models=several), compute_ik.Refused)


def test_compute_ik_outcomes() -> None:
    assert compute_ik.outcome(None)[0] == compute_ik.TIMED_OUT
    assert compute_ik.outcome(IKResponse(ok=False, error="no model"))[:2] == (
        compute_ik.FAILURE,
        "no model",
    )
    unreachable = IKResponse(joint_positions=[[0.0, 0.0]], reachable=[False])
    assert compute_ik.outcome(unreachable)[0] == compute_ik.NO_IK_SOLUTION
    colliding = IKResponse(reachable=[False], reason=["collision"])
    assert "collision" in compute_ik.outcome(colliding)[1]
    assert compute_ik.outcome(IKResponse(joint_positions=[[0.1, 0.2]], reachable=[True])) == (
        compute_ik.SUCCESS,
        "",
        [0.1, 0.2],
    )


# ---------------------------------------------------------------- trajectories

JOINTS = [trajectory.Joint("j1", -3.0, 3.0, 3.0), trajectory.Joint("j2", -2.0, 2.0, 3.0)]


def point(t, *positions, velocities=()):
    return trajectory.GoalPoint(t, tuple(positions), tuple(velocities))


@pytest.mark.parametrize(
    ("names", "points", "code"),
    [
        (["j1", "j3"], [point(1, 0, 0)], trajectory.INVALID_JOINTS),
        (["j1", "j1"], [point(1, 0, 0)], trajectory.INVALID_JOINTS),
        ([], [point(1)], trajectory.INVALID_JOINTS),
        (["j1"], [], trajectory.INVALID_GOAL),
        (["j1", "j2"], [point(1, 0.1)], trajectory.INVALID_GOAL),
        (["j1"], [point(1, 0.5), point(1, 0.6)], trajectory.INVALID_GOAL),  # not increasing
        (["j1"], [point(1, float("inf"))], trajectory.INVALID_GOAL),
        (["j2"], [point(2, 2.5)], trajectory.INVALID_GOAL),  # over j2's upper limit
        (["j1"], [point(0.1, 1.0)], trajectory.INVALID_GOAL),  # 10 rad/s over the 3 rad/s limit
        (["j1"], [point(0, 1.0)], trajectory.INVALID_GOAL),  # a jump at time 0
    ],
)
def test_goals_the_controller_refuses(names, points, code) -> None:
    refused = trajectory.plan(JOINTS, [0.0, 0.0], names, points)
    assert isinstance(refused, trajectory.Refusal) and refused.code == code, refused


def test_a_trajectory_is_interpolated_from_where_the_arm_is() -> None:
    plan = trajectory.plan(JOINTS, [0.0, 0.5], ["j1"], [point(1, 1.0), point(3, -1.0)])
    assert isinstance(plan, trajectory.Plan)
    assert np.allclose(plan.at(0), [0.0, 0.5])  # j2, not named, stays
    assert np.allclose(plan.at(0.5), [0.5, 0.5])
    assert np.allclose(plan.at(2.0), [0.0, 0.5])
    assert np.allclose(plan.at(10), [-1.0, 0.5]) and plan.duration == 3.0
    assert plan.goal_order(np.array([7.0, 8.0])) == [7.0]


def test_a_first_point_at_zero_is_the_start_and_velocities_make_a_spline() -> None:
    pts = [point(0, 0.01, 0.0, velocities=(0, 0)), point(2, 1.0, -1.0, velocities=(0, 0))]
    plan = trajectory.plan(JOINTS, [0.0, 0.0], ["j1", "j2"], pts)
    assert len(plan.times) == 2 and np.allclose(plan.at(0), [0.01, 0.0])
    mid = plan.at(1.0)  # a cubic with zero end velocities: the midpoint, slower at the ends
    assert np.allclose(mid, [0.505, -0.5])
    assert plan.at(0.2)[0] - 0.01 < 0.2 * (1.0 - 0.01) / 2


def test_tolerances() -> None:
    plan = trajectory.plan(
        JOINTS,
        [0.0, 0.0],
        ["j1", "j2"],
        [point(1, 1.0, 1.0)],
        goal_tolerance={"j2": -1.0},
        path_tolerance={"j1": 0.1},
    )
    assert trajectory.goal_reached(plan, [1.0 + 0.9 * trajectory.DEFAULT_GOAL_TOLERANCE, 0.0])
    assert not trajectory.goal_reached(plan, [1.1, 1.0])
    assert trajectory.path_violation(plan, np.array([0.5, 0.5]), np.array([0.55, 0.0])) is None
    assert "j1" in trajectory.path_violation(plan, np.array([0.5, 0.5]), np.array([0.7, 0.5]))
