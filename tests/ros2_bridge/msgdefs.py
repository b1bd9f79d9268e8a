"""Message definitions for zenoh-ros2-sdk, written from rosbags' Jazzy type store: one
`<package>/msg/<Name>.msg` file per type and dependency, so that the SDK (which would fetch them
from Git) reads them locally and computes the type hashes on its own."""

from __future__ import annotations

from pathlib import Path

from rosbags.typesys import Stores, get_typestore

TYPES = (
    "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CameraInfo",
    "geometry_msgs/msg/PointStamped",
    "geometry_msgs/msg/PoseStamped",
    "trajectory_msgs/msg/JointTrajectory",
    "std_msgs/msg/Float64MultiArray",
)
SEPARATOR = "=" * 80 + "\n"


def write_msg_files(root: Path, types: tuple[str, ...] = TYPES) -> Path:
    store = get_typestore(Stores.ROS2_JAZZY)
    for type_name in types:
        text = store.generate_msgdef(type_name, ros_version=2)[0]
        own, *deps = text.split(SEPARATOR)
        _write(root, type_name, own)
        for dep in deps:
            head, body = dep.split("\n", 1)
            package, name = head.removeprefix("MSG: ").split("/")
            _write(root, f"{package}/msg/{name}", body)
    return root


def _write(root: Path, type_name: str, text: str) -> None:
    package, _, name = type_name.split("/")
    folder = root / package / "msg"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.msg").write_text(text)
