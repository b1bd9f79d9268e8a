"""pinnbot's bus messages ↔ ROS 2 messages (rosbags objects of a `Codec`'s type store). Pure.

Both sides are SI (REP-103): radians, metres, seconds; only the time format differs (float
seconds here, `builtin_interfaces/Time` there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.common.messages import CameraIntrinsics, Detection, JointState, JointTarget, Pose
from services.ros2_bridge.wire import (
    CAMERA_INFO,
    CLOCK,
    FLOAT64_MULTI_ARRAY,
    IMAGE,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    POINT_STAMPED,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
    Codec,
    WireError,
)


def ros_time(codec: Codec, seconds: float) -> Any:
    sec = math.floor(seconds)
    nanosec = min(round((seconds - sec) * 1e9), 999_999_999)
    return codec.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=nanosec)


def seconds(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def header(codec: Codec, stamp: float, frame_id: str = "") -> Any:
    return codec.types["std_msgs/msg/Header"](stamp=ros_time(codec, stamp), frame_id=frame_id)


def _f64(values: list[float]) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


# ---------------------------------------------------------------- out of pinnbot


def joint_state(codec: Codec, state: JointState) -> Any:
    return codec.types[JOINT_STATE](
        header=header(codec, state.stamp, f"{state.robot}_base"),
        name=list(state.name),
        position=_f64(state.position),
        velocity=_f64(state.velocity),
        effort=_f64(state.effort),
    )


def image(codec: Codec, rgb: bytes, width: int, height: int, stamp: float, frame_id: str) -> Any:
    if len(rgb) != width * height * 3:
        raise WireError(f"rgb8 image of {len(rgb)} bytes is not {width}x{height}x3")
    return codec.types[IMAGE](
        header=header(codec, stamp, frame_id),
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=width * 3,
        data=np.frombuffer(rgb, dtype=np.uint8),
    )


def detection_points(codec: Codec, detection: Detection) -> list[Any]:
    """One PointStamped per detected object (largest first), in the camera's frame: x, y as
    perception measured them, z the depth they were back-projected to."""
    Point = codec.types["geometry_msgs/msg/Point"]
    return [
        codec.types[POINT_STAMPED](
            header=header(codec, detection.stamp, f"{detection.robot}_camera"),
            point=Point(
                x=float(obj.position[0]), y=float(obj.position[1]), z=float(detection.depth)
            ),
        )
        for obj in detection.objects
    ]


def joint_trajectory(codec: Codec, target: JointTarget, joint_names: list[str]) -> Any:
    """A one-point trajectory: reach `target.position` as soon as the controller can (0 s)."""
    Duration = codec.types["builtin_interfaces/msg/Duration"]
    point = codec.types["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=_f64(target.position),
        velocities=_f64([]),
        accelerations=_f64([]),
        effort=_f64([]),
        time_from_start=Duration(sec=0, nanosec=0),
    )
    return codec.types[JOINT_TRAJECTORY](
        header=header(codec, target.stamp, f"{target.robot}_base"),
        joint_names=list(joint_names)
        if len(joint_names) == len(target.position)
        else default_names(len(target.position)),
        points=[point],
    )


def ik_solution(
    codec: Codec, stamp: float, robot: str, joint_names: list[str], positions: list[float]
) -> Any:
    names = joint_names if len(joint_names) == len(positions) else default_names(len(positions))
    return codec.types[JOINT_STATE](
        header=header(codec, stamp, f"{robot}_base"),
        name=list(names),
        position=_f64(positions),
        velocity=_f64([]),
        effort=_f64([]),
    )


def float64_array(codec: Codec, values: list[float]) -> Any:
    """What a ros2_control forward position controller takes: the positions, no layout."""
    layout = codec.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return codec.types[FLOAT64_MULTI_ARRAY](layout=layout, data=_f64(values))


def default_names(n: int) -> list[str]:
    return [f"joint{i + 1}" for i in range(n)]


# ---------------------------------------------------------------- into pinnbot


def from_joint_state(
    message: Any, robot: str, order: list[str], end_effector: list[float] | None = None
) -> JointState:
    """A ROS JointState as pinnbot's, its joints in `order` when given (the controller's joint
    order; ROS publishers may list joints in any order), else as received. Raises WireError
    (a joint of `order` missing, a non-finite value) and pydantic's ValueError."""
    names = list(message.name)
    position = [float(v) for v in message.position]
    velocity = [float(v) for v in message.velocity]
    effort = [float(v) for v in message.effort]
    if len(names) != len(position):
        raise WireError(f"{len(names)} joint names for {len(position)} positions")
    if order:
        index = {name: i for i, name in enumerate(names)}
        missing = [name for name in order if name not in index]
        if missing:
            raise WireError(f"joint state lacks joints {missing}")
        pick = [index[name] for name in order]
        names, position = list(order), [position[i] for i in pick]
        velocity = [velocity[i] for i in pick] if len(velocity) == len(index) else []
        effort = [effort[i] for i in pick] if len(effort) == len(index) else []
    return JointState(
        stamp=seconds(message.header.stamp),
        robot=robot,
        name=names,
        position=position,
        velocity=velocity,
        effort=effort,
        end_effector=end_effector or [],
    )


def from_pose_stamped(message: Any) -> Pose:
    p, q = message.pose.position, message.pose.orientation
    return Pose(position=[p.x, p.y, p.z], orientation=[q.x, q.y, q.z, q.w])


@dataclass(frozen=True)
class RosImage:
    stamp: float
    width: int
    height: int
    rgb: bytes


def from_image(message: Any) -> RosImage:
    """An rgb8 (or bgr8, swapped) image's pixels, rows packed; WireError for other encodings."""
    w, h, step = int(message.width), int(message.height), int(message.step)
    data = np.asarray(message.data, dtype=np.uint8)
    if message.encoding not in ("rgb8", "bgr8"):
        raise WireError(f"image encoding {message.encoding!r}: only rgb8 and bgr8 are bridged")
    if w <= 0 or h <= 0 or step < 3 * w or data.size < step * h:
        raise WireError(f"image {w}x{h} with step {step} does not fit its {data.size} bytes")
    pixels = data[: step * h].reshape(h, step)[:, : 3 * w].reshape(h, w, 3)
    if message.encoding == "bgr8":
        pixels = pixels[:, :, ::-1]
    return RosImage(seconds(message.header.stamp), w, h, np.ascontiguousarray(pixels).tobytes())


def intrinsics_from_camera_info(message: Any, depth_m: float) -> CameraIntrinsics:
    """The pinhole model from CameraInfo's K (row-major 3x3); `depth_m` is the camera's height
    above the table, which CameraInfo does not carry."""
    k = [float(v) for v in message.k]
    return CameraIntrinsics(
        width=int(message.width),
        height_px=int(message.height),
        fx=k[0],
        fy=k[4],
        cx=k[2],
        cy=k[5],
        depth=depth_m,
    )


def camera_info(codec: Codec, intrinsics: CameraIntrinsics, stamp: float, frame_id: str) -> Any:
    """CameraInfo for an ideal pinhole (no distortion), as a ROS camera driver would send it."""
    i = intrinsics
    k = _f64([i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0])
    p = _f64([i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    roi = codec.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return codec.types[CAMERA_INFO](
        header=header(codec, stamp, frame_id),
        height=i.height_px,
        width=i.width,
        distortion_model="plumb_bob",
        d=_f64([0.0] * 5),
        k=k,
        r=_f64([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def pose_stamped(codec: Codec, pose: Pose, stamp: float, frame_id: str) -> Any:
    """For ROS-side tools and tests: a PoseStamped goal."""
    q = pose.orientation or [0.0, 0.0, 0.0, 1.0]
    P = codec.types["geometry_msgs/msg/Pose"](
        position=codec.types["geometry_msgs/msg/Point"](
            x=pose.position[0], y=pose.position[1], z=pose.position[2]
        ),
        orientation=codec.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return codec.types[POSE_STAMPED](header=header(codec, stamp, frame_id), pose=P)


# ---------------------------------------------------------------- the robot as ROS sees it


def string(codec: Codec, text: str) -> Any:
    return codec.types[STRING](data=text)


def clock(codec: Codec, stamp: float) -> Any:
    return codec.types[CLOCK](clock=ros_time(codec, stamp))


def tf_message(codec: Codec, stamp: float, transforms: list) -> Any:
    """A TFMessage of `robot_model.Transform`s, all at `stamp`."""
    T = codec.types
    Vector3, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    TransformMsg, Stamped = (
        T["geometry_msgs/msg/Transform"],
        T["geometry_msgs/msg/TransformStamped"],
    )
    return T[TF_MESSAGE](
        transforms=[
            Stamped(
                header=header(codec, stamp, t.parent),
                child_frame_id=t.child,
                transform=TransformMsg(
                    translation=Vector3(x=t.translation[0], y=t.translation[1], z=t.translation[2]),
                    rotation=Quaternion(
                        x=t.rotation[0], y=t.rotation[1], z=t.rotation[2], w=t.rotation[3]
                    ),
                ),
            )
            for t in transforms
        ]
    )
