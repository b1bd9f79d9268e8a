"""The bridge's pure parts: the ROS robot's state (which joint state an image was taken at), the
IK request a goal becomes, and the settings."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.common.messages import CameraIntrinsics, JointState, Pose
from services.ros2_bridge.config import Ros2BridgeSettings
from services.ros2_bridge.core import RosRobot, ik_request, ros_robot_description


def _state(stamp: float, q: float) -> JointState:
    return JointState(stamp=stamp, robot="arm1", name=["a", "b"], position=[q, q])


def test_image_takes_the_joint_state_it_was_taken_at() -> None:
    robot = RosRobot("arm1", "planar2r")
    assert robot.image_header(1.0) is None
    for i in range(10):
        robot.add_state(_state(1.0 + 0.1 * i, float(i)))
    assert robot.image_header(1.35) is None  # no CameraInfo yet
    robot.intrinsics = CameraIntrinsics(
        width=64, height_px=48, fx=50, fy=50, cx=32, cy=24, depth=0.3
    )
    header = robot.image_header(1.35)
    assert (
        header.joint_position == [3.0, 3.0] and header.robot == "arm1" and header.arm == "planar2r"
    )
    assert robot.image_header(0.5).joint_position == [0.0, 0.0]  # older than all: the oldest kept
    assert robot.image_header(9.0).joint_position == [9.0, 9.0]
    assert robot.image_header(1.35).trace_id != header.trace_id


def test_a_clock_that_goes_back_starts_the_history_over() -> None:
    robot = RosRobot("arm1", "planar2r")
    robot.add_state(_state(100.0, 1.0))
    robot.add_state(_state(5.0, 2.0))
    assert robot.state_at(200.0).position == [2.0, 2.0]


def test_ik_request_per_arm_kind() -> None:
    pose = Pose(position=[0.4, 0.2, 0.1], orientation=[0, 0, 0, 1])
    planar = ik_request("arm0", "planar2r", pose, [0.0, 1.0], "t")
    assert (
        planar.targets == [[0.4, 0.2]]
        and planar.poses is None
        and planar.joint_positions == [0.0, 1.0]
    )
    spatial = ik_request("arm0", "kuka_iiwa", pose, None, "t")
    assert spatial.poses[0].position == [0.4, 0.2, 0.1] and spatial.targets is None


def test_bare_environment_names_are_not_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only `PINNBOT_`-prefixed names and ROS's own `ROS_DOMAIN_ID` are read: a shell's `ARM` or
    `DOMAIN_ID`, set for something else, must not reconfigure the bridge."""
    monkeypatch.setenv("DOMAIN_ID", "7")
    monkeypatch.setenv("ARM", "kuka_iiwa")
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    s = Ros2BridgeSettings()
    assert (s.domain_id, s.arm) == (0, "planar2r")
    assert Ros2BridgeSettings(domain_id=3, arm="kuka_iiwa").domain_id == 3  # by field name in code


def test_settings_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    monkeypatch.setenv("PINNBOT_ROS2_BRIDGE_ROBOTS", "arm0,arm1")
    monkeypatch.setenv("PINNBOT_ROS2_BRIDGE_ROS_JOINT_NAMES", '["shoulder", "elbow"]')
    s = Ros2BridgeSettings()
    assert (s.domain_id, s.robots, s.ros_joint_names, s.distro) == (
        7,
        ["arm0", "arm1"],
        ["shoulder", "elbow"],
        "jazzy",
    )


@pytest.mark.parametrize(
    "field, value",
    [
        ("domain_id", 233),
        ("distro", "foxy"),
        ("robots", ["arm0", "arm0"]),
        ("ros_controller", "bad name"),
        ("namespace", "no_slash"),
    ],
)
def test_bad_settings_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValidationError) as info:
        Ros2BridgeSettings(**{field: value})
    assert field in str(info.value)


def test_description_of_the_ros_robot() -> None:
    robot = RosRobot("arm1", "planar2r")
    assert ros_robot_description(robot, [0.5, 0.4], []) is None
    robot.add_state(_state(1.0, 0.0))
    d = ros_robot_description(robot, [0.6, 0.3], [[-1.0, 1.0], [-2.0, 2.0]])
    assert (d.joint_names, d.link_lengths, d.joint_limits, d.camera) == (
        ["a", "b"],
        [0.6, 0.3],
        [[-1.0, 1.0], [-2.0, 2.0]],
        None,
    )
    assert (
        ros_robot_description(robot, [0.6, 0.3], [[-1.0, 1.0]]).joint_limits[1][1] > 3.14
    )  # wrong count: ±π
