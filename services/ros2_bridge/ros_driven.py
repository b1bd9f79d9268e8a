"""A robot only ROS drives (`ROS_ROBOT`), bridged so that pinnbot's services see it as a
sim_robot: its joint states (`ros_joint_states_topic`) → joint_states(R), its camera
(/R/camera/image_raw + camera_info) → camera_image(R) with its `ImageHeader`, joint_targets(R) →
/<controller>/commands Float64MultiArray, and description(R) answered as sim_robot answers it
(from its joint states and the configured link lengths and limits).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import zenoh

from services.common import keys
from services.common.codec import decode, encode
from services.common.messages import JointTarget
from services.ros2_bridge import convert, ros_keys
from services.ros2_bridge.core import ros_robot_description
from services.ros2_bridge.wire import (
    CAMERA_INFO,
    FLOAT64_MULTI_ARRAY,
    IMAGE,
    JOINT_STATE,
    WireError,
)

if TYPE_CHECKING:
    from services.ros2_bridge.node import Ros2Bridge

log = logging.getLogger(__name__)


def bridge_ros_robot(bridge: Ros2Bridge, robot: str) -> None:
    """Declare the robot's keys and topics (undeclared with the bridge's own entities)."""
    s = bridge.s
    js_pub = bridge.session.declare_publisher(keys.joint_states(robot))
    image_pub = bridge.session.declare_publisher(keys.camera_image(robot), express=True)
    bridge._entities += [js_pub, image_pub]
    commands = bridge.ros_publisher(
        ros_keys.controller_commands(s.ros_controller), FLOAT64_MULTI_ARRAY, express=True
    )

    def on_state(message: Any) -> None:
        state = convert.from_joint_state(message, robot, s.ros_joint_names)
        bridge.ros_robot.add_state(state)
        js_pub.put(encode(state))
        bridge.runtime.count("ros_joint_states")

    def on_camera_info(message: Any) -> None:
        bridge.ros_robot.intrinsics = convert.intrinsics_from_camera_info(
            message, s.ros_camera_depth_m
        )

    def on_image(message: Any) -> None:
        image = convert.from_image(message)
        header = bridge.ros_robot.image_header(image.stamp)
        if header is None:
            bridge.runtime.count("ros_images_before_state_or_info")
            return
        if (image.width, image.height) != (
            header.intrinsics.width,
            header.intrinsics.height_px,
        ):
            raise WireError(f"image {image.width}x{image.height} does not match its CameraInfo")
        image_pub.put(image.rgb, attachment=encode(header))
        bridge.runtime.count("ros_images")

    def on_target(sample: zenoh.Sample) -> None:
        target = decode(JointTarget, sample.payload, "joint_targets", bridge.runtime.drops)
        if target is None:
            return
        latest = bridge.ros_robot.latest
        if latest is not None and len(latest.position) != len(target.position):
            bridge.runtime.drops.drop(
                "joint_targets",
                f"position: the ROS robot has {len(latest.position)} joints, got {len(target.position)}",
            )
            return
        commands.put(convert.float64_array(bridge.codec, target.position))
        bridge.runtime.count("ros_commands")

    def on_description(query: zenoh.Query) -> None:
        try:
            described = ros_robot_description(
                bridge.ros_robot, s.ros_link_lengths, s.ros_joint_limits
            )
            if described is None:
                query.reply_err(
                    b'{"error": "no joint state from the ROS robot yet", "field": "", "status": 503}'
                )
            else:
                query.reply(query.key_expr, encode(described))
        except Exception as exc:  # noqa: BLE001 - a callback must never raise
            log.warning("description reply failed: %s", exc)

    bridge._entities.append(
        bridge.session.declare_queryable(keys.description(robot), on_description)
    )
    bridge.ros_subscriber(s.ros_joint_states_topic, JOINT_STATE, "ros_joint_states", on_state)
    bridge.ros_subscriber(
        ros_keys.camera_info(robot), CAMERA_INFO, "ros_camera_info", on_camera_info
    )
    bridge.ros_subscriber(ros_keys.camera_image(robot), IMAGE, "ros_camera_image", on_image)
    bridge.pinnbot_subscriber(keys.joint_targets(robot), on_target, "joint_targets")
