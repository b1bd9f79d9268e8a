"""The bridge on real Zenoh sessions (an in-process router on a free loopback port): what a ROS 2
node on rmw_zenoh would see on the data keys and in the graph, and what reaches pinnbot's keys.
The IK queryable is a stand-in answering with the analytic planar solution (pinn is not what
these tests are about)."""

from __future__ import annotations

import queue
import time

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import (
    CameraIntrinsics,
    DetectedObject,
    Detection,
    IKRequest,
    IKResponse,
    ImageHeader,
    JointState,
    JointTarget,
    Pose,
    RobotDescription,
    ServiceStats,
)
from services.common.runtime import ServiceRuntime
from services.kinematics.planar2r import Planar2R
from services.ros2_bridge import convert, ros_keys
from services.ros2_bridge.config import Ros2BridgeSettings
from services.ros2_bridge.node import Ros2Bridge
from services.ros2_bridge.wire import Attachment, Codec
from tests.conftest import wait_until

pytestmark = pytest.mark.transport

CODEC = Codec("jazzy")


def key(topic: str, type_name: str, domain: int = 0) -> str:
    return ros_keys.topic_key(domain, topic, type_name, CODEC.type_hash(type_name))


@pytest.fixture
def bridge(router_endpoint, client_settings):
    settings = Ros2BridgeSettings(
        zenoh_mode="client",
        zenoh_connect=[router_endpoint],
        ros_robot="arm1",
        ros_joint_names=["shoulder", "elbow"],
        ros_camera_depth_m=0.3,
    )
    with (
        open_session(settings) as session,
        ServiceRuntime(session, "ros2_bridge") as runtime,
        Ros2Bridge(settings, session, runtime) as b,
    ):
        yield b


def collect(session, key_expr: str) -> queue.Queue:
    q: queue.Queue = queue.Queue()
    session.declare_subscriber(
        key_expr,
        lambda s: q.put(
            (s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else None)
        ),
    )
    return q


def keep_putting(
    session,
    key_expr: str,
    payload: bytes,
    out: queue.Queue,
    attachment: bytes | None = None,
    timeout: float = 5.0,
):
    """Publish until the first sample arrives on `out` (subscriptions take a moment to propagate)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        session.put(key_expr, payload, attachment=attachment)
        try:
            return out.get(timeout=0.1)
        except queue.Empty:
            pass
    raise AssertionError(f"nothing came back for {key_expr}")


def test_pinnbot_joint_state_on_the_ros_key_with_attachment(bridge, session) -> None:
    ros = collect(session, key("/arm0/joint_states", "sensor_msgs/msg/JointState"))
    state = JointState(
        stamp=time.time(),
        robot="arm0",
        name=["joint1", "joint2"],
        position=[0.25, 1.5],
        velocity=[0.0, 0.1],
    )
    payload, attachment = keep_putting(session, keys.joint_states("arm0"), encode(state), ros)
    message = CODEC.deserialize(payload, "sensor_msgs/msg/JointState")
    assert message.name == ["joint1", "joint2"] and message.position.tolist() == [0.25, 1.5]
    first = Attachment.decode(attachment)
    assert len(first.gid) == 16 and abs(first.timestamp_ns / 1e9 - time.time()) < 5
    session.put(keys.joint_states("arm0"), encode(state))
    second = Attachment.decode(ros.get(timeout=2)[1])
    assert second.sequence == first.sequence + 1 and second.gid == first.gid


def test_node_and_topics_are_in_the_ros_graph(bridge, session) -> None:
    tokens = wait_until(
        lambda: [
            str(r.ok.key_expr)
            for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
            if r.ok is not None
        ],
        what="liveliness tokens",
    )
    zid = bridge.zid
    assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/pinnbot_bridge" in tokens
    endpoints = {
        (f["kind"], f["topic"], f["type"])
        for f in (ros_keys.parse_endpoint_token(t) for t in tokens if "/NN/" not in t)
    }
    assert ("MP", "/arm0/joint_states", "sensor_msgs/msg/JointState") in endpoints
    assert ("MP", "/arm0/camera/image_raw", "sensor_msgs/msg/Image") in endpoints
    assert ("MP", "/arm0/joint_trajectory", "trajectory_msgs/msg/JointTrajectory") in endpoints
    assert ("MS", "/arm0/ik_goal", "geometry_msgs/msg/PoseStamped") in endpoints
    assert ("MS", "/joint_states", "sensor_msgs/msg/JointState") in endpoints
    assert (
        "MP",
        "/forward_position_controller/commands",
        "std_msgs/msg/Float64MultiArray",
    ) in endpoints
    # The ROS-driven arm's own joint states are not echoed back to ROS.
    assert ("MP", "/arm1/joint_states", "sensor_msgs/msg/JointState") not in endpoints


def _ros_joint_state(stamp: float, names: list[str], q: list[float]) -> bytes:
    T = CODEC.types
    message = T["sensor_msgs/msg/JointState"](
        header=convert.header(CODEC, stamp),
        name=names,
        position=np.array(q),
        velocity=np.array([]),
        effort=np.array([]),
    )
    return CODEC.serialize(message)


def test_a_ros_robot_in_place_of_sim_robot(bridge, session) -> None:
    states = collect(session, keys.joint_states("arm1"))
    payload, _ = keep_putting(
        session,
        key("/joint_states", "sensor_msgs/msg/JointState"),
        _ros_joint_state(10.0, ["elbow", "shoulder"], [1.0, 0.5]),
        states,
    )
    state = JointState.model_validate_json(payload)
    assert (state.robot, state.name, state.position, state.stamp) == (
        "arm1",
        ["shoulder", "elbow"],
        [0.5, 1.0],
        10.0,
    )

    # sim_robot's description contract, answered for the ROS robot from what ROS told.
    described = RobotDescription.model_validate_json(
        next(iter(session.get(keys.description("arm1"), timeout=2))).ok.payload.to_bytes()
    )
    assert (described.robot, described.arm, described.joint_names, described.link_lengths) == (
        "arm1",
        "planar2r",
        ["shoulder", "elbow"],
        [0.5, 0.4],
    )

    commands = collect(
        session, key("/forward_position_controller/commands", "std_msgs/msg/Float64MultiArray")
    )
    target = JointTarget(stamp=time.time(), trace_id="t1", robot="arm1", position=[0.7, -0.2])
    payload, _ = keep_putting(session, keys.joint_targets("arm1"), encode(target), commands)
    assert CODEC.deserialize(payload, "std_msgs/msg/Float64MultiArray").data.tolist() == [0.7, -0.2]

    intrinsics = CameraIntrinsics(width=4, height_px=2, fx=3.0, fy=3.0, cx=2.0, cy=1.0, depth=0.3)
    session.put(
        key("/arm1/camera/camera_info", "sensor_msgs/msg/CameraInfo"),
        CODEC.serialize(convert.camera_info(CODEC, intrinsics, 10.0, "c")),
    )
    images = collect(session, keys.camera_image("arm1"))
    rgb = bytes(range(24))
    image = CODEC.serialize(convert.image(CODEC, rgb, 4, 2, 10.01, "arm1_camera"))
    payload, attachment = keep_putting(
        session, key("/arm1/camera/image_raw", "sensor_msgs/msg/Image"), image, images
    )
    header = ImageHeader.model_validate_json(attachment)
    assert payload == rgb
    assert (
        header.joint_position == [0.5, 1.0]
        and header.intrinsics.fx == 3.0
        and header.intrinsics.depth == 0.3
    )


def test_bad_cdr_is_dropped_and_counted_and_the_bridge_goes_on(bridge, session) -> None:
    states = collect(session, keys.joint_states("arm1"))
    ros_key = key("/joint_states", "sensor_msgs/msg/JointState")
    for bad in (
        b"",
        b"\x00\x01\x00\x00\xff",
        b"junk" * 10,
        _ros_joint_state(1.0, ["shoulder"], [float("nan")]),
    ):
        session.put(ros_key, bad)
    session.put(key("/arm0/ik_goal", "geometry_msgs/msg/PoseStamped"), b"\x00\x01\x00\x00\x01")
    stats = lambda: ServiceStats.model_validate_json(
        next(iter(session.get(keys.stats("ros2_bridge", "0"), timeout=2))).ok.payload.to_bytes()
    )
    wait_until(
        lambda: (
            stats().dropped.get("ros_joint_states", 0) >= 4
            and stats().dropped.get("ik_goal", 0) >= 1
        ),
        what="drops counted",
    )
    payload, _ = keep_putting(
        session, ros_key, _ros_joint_state(2.0, ["shoulder", "elbow"], [0.1, 0.2]), states
    )
    assert JointState.model_validate_json(payload).position == [0.1, 0.2]


def test_ik_goal_answered_on_ik_solution(bridge, session) -> None:
    arm = Planar2R()

    def answer(query) -> None:
        request = IKRequest.model_validate_json(query.payload.to_bytes())
        q = arm.ik_analytic(np.asarray(request.targets[0]))
        query.reply(
            query.key_expr,
            encode(IKResponse(joint_positions=[list(map(float, q))], reachable=[True])),
        )

    queryable = session.declare_queryable(keys.PINN_IK, answer)
    solutions = collect(session, key("/arm0/ik_solution", "sensor_msgs/msg/JointState"))
    goal = CODEC.serialize(
        convert.pose_stamped(CODEC, Pose(position=[0.5, 0.3, 0.0]), 3.0, "world")
    )
    payload, _ = keep_putting(
        session, key("/arm0/ik_goal", "geometry_msgs/msg/PoseStamped"), goal, solutions
    )
    solution = CODEC.deserialize(payload, "sensor_msgs/msg/JointState")
    assert np.allclose(arm.fk(np.asarray(solution.position)), [0.5, 0.3], atol=1e-9)
    assert solution.header.stamp.sec == 3
    queryable.undeclare()


def test_pinnbot_camera_and_detections_on_ros_keys(bridge, session) -> None:
    intrinsics = CameraIntrinsics(width=4, height_px=2, fx=3.0, fy=3.0, cx=2.0, cy=1.0, depth=0.3)
    header = ImageHeader(
        stamp=7.5,
        render_started=7.49,
        trace_id="i1",
        robot="arm0",
        intrinsics=intrinsics,
        joint_position=[0.0, 1.0],
    )
    images = collect(session, key("/arm0/camera/image_raw", "sensor_msgs/msg/Image"))
    infos = collect(session, key("/arm0/camera/camera_info", "sensor_msgs/msg/CameraInfo"))
    rgb = bytes(range(24))
    payload, _ = keep_putting(
        session, keys.camera_image("arm0"), rgb, images, attachment=encode(header)
    )
    image = CODEC.deserialize(payload, "sensor_msgs/msg/Image")
    assert (image.width, image.height, image.encoding, bytes(image.data)) == (4, 2, "rgb8", rgb)
    info = CODEC.deserialize(infos.get(timeout=2)[0], "sensor_msgs/msg/CameraInfo")
    assert info.k.tolist() == [3.0, 0.0, 2.0, 0.0, 3.0, 1.0, 0.0, 0.0, 1.0]
    # An image whose size is not its header's is dropped, not forwarded.
    session.put(keys.camera_image("arm0"), rgb[:-3], attachment=encode(header))

    points = collect(session, key("/arm0/detections", "geometry_msgs/msg/PointStamped"))
    detection = Detection(
        stamp=7.5,
        render_started=7.49,
        received=7.5,
        detected=7.51,
        trace_id="i1",
        robot="arm0",
        joint_position=[0.0, 1.0],
        objects=[DetectedObject(position=[0.02, 0.01], pixel=[1, 1], area_px=3)],
        depth=0.3,
    )
    payload, _ = keep_putting(session, keys.detections("arm0"), encode(detection), points)
    point = CODEC.deserialize(payload, "geometry_msgs/msg/PointStamped").point
    assert (point.x, point.y, point.z) == (0.02, 0.01, 0.3)
    stats = lambda: ServiceStats.model_validate_json(
        next(iter(session.get(keys.stats("ros2_bridge", "0"), timeout=2))).ok.payload.to_bytes()
    )
    wait_until(lambda: stats().dropped.get("camera_image", 0) == 1, what="the bad image counted")
