"""The robot as ROS sees it, without transport: the URDF `robot_description` carries, and the
frames of `/tf` + `/tf_static` composed as a tf listener composes them, against the kinematics'
own forward kinematics (planar 2R, the bundled arms, a random URDF chain) to 1e-9; and their
messages' CDR read back by rosbags."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from services.common.messages import CameraIntrinsics, RobotDescription
from services.kinematics import arms
from services.kinematics.planar2r import Planar2R
from services.kinematics.random_arm import random_chain_urdf
from services.kinematics.urdf_arm import parse_urdf_arm
from services.ros2_bridge import convert, ros_keys
from services.ros2_bridge.robot_model import (
    WORLD,
    LinkTree,
    RobotModel,
    Transform,
    compose,
    planar_urdf,
    urdf_of,
)
from services.ros2_bridge.wire import CLOCK, STRING, TF_MESSAGE, Codec
from services.sim_robot.arm import ArmGeometry, arm_urdf

CODEC = Codec("jazzy")
RNG = np.random.default_rng(27)


def planar_description(
    l1: float = 0.5, l2: float = 0.4, depth: float = 0.3, robot: str = "arm0"
) -> RobotDescription:
    return RobotDescription(
        robot=robot,
        arm="planar2r",
        link_lengths=[l1, l2],
        joint_names=["joint1", "joint2"],
        joint_limits=[[-2.9, 2.9], [-2.5, 2.5]],
        camera=CameraIntrinsics(width=64, height_px=48, fx=50, fy=50, cx=32, cy=24, depth=depth),
    )


def spatial_description(arm: str, urdf: str = "", tip: str = "") -> RobotDescription:
    return RobotDescription(
        robot="arm0", arm=arm, joint_names=[], joint_limits=[], urdf=urdf, tip_link=tip
    )


def all_frames(model: RobotModel, names: list[str], q) -> list[Transform]:
    return [*model.static_transforms(), *model.transforms(names, list(map(float, q)))]


def test_tf_of_the_planar_arm_is_its_fk() -> None:
    arm = Planar2R(0.5, 0.4)
    model = RobotModel.of(planar_description(), several=False)
    for q in RNG.uniform(-2.5, 2.5, size=(20, 2)):
        camera = compose(all_frames(model, ["joint1", "joint2"], q), WORLD, "camera_link")
        assert np.allclose(camera[:2, 3], arm.fk(q), atol=1e-9, rtol=0)
        assert abs(camera[2, 3] - 0.3) < 1e-9  # the camera eye at its height above the table
        heading = arm.orientation(q)
        expected = np.array(
            [
                [math.cos(heading), -math.sin(heading), 0.0],
                [math.sin(heading), math.cos(heading), 0.0],
                [0.0, 0.0, 1.0],
            ]
        )
        assert np.allclose(camera[:3, :3], expected, atol=1e-9, rtol=0)


@pytest.mark.parametrize("arm", ["kuka_iiwa", "franka_panda"])
def test_tf_of_a_bundled_arm_is_its_chain_fk(arm: str) -> None:
    chain = arms.get(arm).chain
    model = RobotModel.of(spatial_description(arm), several=False)
    for q in RNG.uniform(chain.lower, chain.upper, size=(20, chain.dof)):
        tip = compose(all_frames(model, chain.joint_names, q), model.tree.root, chain.tip)
        assert np.allclose(tip, chain.fk(q), atol=1e-9, rtol=0)


def test_tf_of_a_users_urdf_arm_is_its_chain_fk() -> None:
    text = random_chain_urdf(np.random.default_rng(5), 6, prismatic=2)
    chain = parse_urdf_arm(text, "tool0").chain
    description = spatial_description("urdf-0123456789ab", urdf=text, tip="tool0")
    assert urdf_of(description) == text  # the text sim_robot loaded, as its description carries it
    model = RobotModel.of(description, several=False)
    for q in RNG.uniform(chain.lower, chain.upper, size=(20, chain.dof)):
        tip = compose(all_frames(model, chain.joint_names, q), model.tree.root, "tool0")
        assert np.allclose(tip, chain.fk(q), atol=1e-9, rtol=0)


def test_movable_joints_go_to_tf_fixed_ones_to_tf_static() -> None:
    model = RobotModel.of(spatial_description("franka_panda"), several=False)
    moving = {(t.parent, t.child) for t in model.transforms(["panda_joint1"], [0.3])}
    static = {(t.parent, t.child) for t in model.static_transforms()}
    assert ("panda_link0", "panda_link1") in moving and ("panda_hand", "panda_leftfinger") in moving
    assert ("panda_link8", "panda_hand") in static and (WORLD, "panda_link0") in static
    assert not moving & static
    # every link of the URDF is a frame, each with one parent
    children = [child for _, child in moving | static]
    assert sorted(children) == sorted([*(j.child for j in model.tree.joints), "panda_link0"])


def test_joints_the_state_does_not_name_are_where_sim_robot_holds_them() -> None:
    planar = RobotModel.of(planar_description(), several=False)
    tool = {t.child: t for t in planar.transforms(["joint1", "joint2"], [0.1, 0.2])}["tool"]
    assert tool.translation == (0.4, 0.0, 0.0)  # the tool slide at 0: the end of link 2
    panda = RobotModel.of(spatial_description("franka_panda"), several=False)
    names = arms.get("franka_panda").chain.joint_names
    fingers = {t.child: t for t in panda.transforms(names, [0.0] * len(names))}
    # panda_finger_joint2 mimics joint1, both held at 0 (closed) as sim_robot holds them
    assert fingers["panda_leftfinger"].translation == fingers["panda_rightfinger"].translation


def test_several_robots_get_prefixed_frames_under_one_world() -> None:
    model = RobotModel.of(planar_description(robot="arm1"), several=True)
    frames = all_frames(model, ["joint1", "joint2"], [0.0, 0.0])
    assert {t.parent for t in frames} - {WORLD} <= {
        f"arm1/{n}" for n in ("base_link", "link1", "link2", "tool")
    }
    assert all(t.child.startswith("arm1/") for t in frames)
    assert RobotModel.of(planar_description(robot="arm1"), several=False).prefix == ""


def test_planar_urdf_has_the_sims_kinematics_and_the_descriptions_geometry() -> None:
    description = planar_description(l1=0.45, l2=0.35, depth=0.25)
    text = planar_urdf(description)
    # the same links and joints, origins and axes as the URDF sim_robot loads for that geometry
    sims = arm_urdf(
        ArmGeometry(arm=Planar2R(0.45, 0.35, ((-2.9, 2.9), (-2.5, 2.5))), camera_height=0.25)
    )
    ours, theirs = LinkTree.from_urdf(text), LinkTree.from_urdf(sims)
    kinematics = lambda tree: [
        (j.name, j.kind, j.parent, j.child, j.translation, j.rotation, j.axis) for j in tree.joints
    ]
    assert kinematics(ours) == kinematics(theirs)
    chain = parse_urdf_arm(text, "camera_link").chain
    assert chain.joint_names == [
        "joint1",
        "joint2",
        "tool_z",
    ]  # joint1, joint2 as JointState names them
    assert chain.lower[:2].tolist() == [-2.9, -2.5] and chain.upper[:2].tolist() == [2.9, 2.5]
    q = np.array([0.7, -1.1, 0.0])
    assert np.allclose(chain.fk(q)[:2, 3], Planar2R(0.45, 0.35).fk(q[:2]), atol=1e-9, rtol=0)
    assert abs(chain.fk(q)[2, 3] - (-0.05)) < 1e-12  # the camera 5 cm below the link plane


def test_a_description_without_a_urdf_has_no_model() -> None:
    ros_robot = RobotDescription(
        robot="arm1", arm="planar2r", joint_names=["a", "b"], joint_limits=[[-1, 1], [-1, 1]]
    )  # no link lengths: a robot only ROS drives, whose URDF is ROS's own
    assert urdf_of(ros_robot) is None and RobotModel.of(ros_robot, several=False) is None


@pytest.mark.parametrize(
    "text",
    [
        "not xml",
        "<robut/>",
        '<robot><link name="a"/><link name="b"/></robot>',  # two roots
        '<robot><link name="a"/><link name="b"/><joint name="j" type="fixed"><parent link="a"/></joint></robot>',
    ],
)
def test_a_bad_urdf_is_a_value_error(text: str) -> None:
    with pytest.raises(ValueError, match="robot_description"):
        LinkTree.from_urdf(text)


def test_messages_read_back_with_rosbags() -> None:
    reference = get_typestore(Stores.ROS2_JAZZY)
    frames = [Transform("world", "base_link", (0.0, 0.0, 0.35), (0.0, 0.0, 0.0, 1.0))]
    message = reference.deserialize_cdr(
        CODEC.serialize(convert.tf_message(CODEC, 12.25, frames)), TF_MESSAGE
    )
    (t,) = message.transforms
    assert (t.header.frame_id, t.child_frame_id, t.header.stamp.sec, t.header.stamp.nanosec) == (
        "world",
        "base_link",
        12,
        250_000_000,
    )
    assert (t.transform.translation.z, t.transform.rotation.w) == (0.35, 1.0)
    urdf = planar_urdf(planar_description())
    assert (
        reference.deserialize_cdr(CODEC.serialize(convert.string(CODEC, urdf)), STRING).data == urdf
    )
    clock = reference.deserialize_cdr(CODEC.serialize(convert.clock(CODEC, 3.5)), CLOCK).clock
    assert (clock.sec, clock.nanosec) == (3, 500_000_000)


def test_latched_topics_tokens_say_transient_local_as_rmw_zenoh_does() -> None:
    # tf2_ros' static_transform_publisher on rmw_zenoh_cpp 0.2.13 (ROS 2 Jazzy), as captured in a
    # public repository's tests: .../%tf_static/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369…f087/:1:,1:,:,:,,
    token = ros_keys.endpoint_token(
        87,
        "35014fbe89d585c32f08f47d73e62323",
        0,
        11,
        ros_keys.PUBLISHER,
        "static_transform_publisher_QjRTOJWJVsBx8onc",
        ros_keys.TF_STATIC,
        TF_MESSAGE,
        CODEC.type_hash(TF_MESSAGE),
        ros_keys.QOS_LATCHED,
    )
    assert token == (
        "@ros2_lv/87/35014fbe89d585c32f08f47d73e62323/0/11/MP/%/%/static_transform_publisher_QjRTOJWJVsBx8onc/"
        "%tf_static/tf2_msgs::msg::dds_::TFMessage_/"
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087/:1:,1:,:,:,,"
    )
    assert ros_keys.robot_description("arm0", root=True) == "/robot_description"
    assert ros_keys.robot_description("arm0") == "/arm0/robot_description"
    assert ros_keys.joint_states("arm0", root=True) == "/joint_states"
