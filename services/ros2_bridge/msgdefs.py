"""The bridged types' message definitions as `.msg` files, written from rosbags' type store: one
`<package>/msg/<Name>.msg` file per type and dependency. For ROS-side tools without a ROS
install that want the definitions as files, e.g. zenoh-ros2-sdk, which would fetch them from Git
(`get_registry(folder)` before its first publisher or subscriber); it then computes the type
hashes from them on its own.

    python -m services.ros2_bridge.msgdefs DIR
"""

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
    "std_msgs/msg/String",
    "tf2_msgs/msg/TFMessage",
    "rosgraph_msgs/msg/Clock",
)
SEPARATOR = "=" * 80 + "\n"


def write_msg_files(
    root: Path, types: tuple[str, ...] = TYPES, distro: Stores = Stores.ROS2_JAZZY
) -> Path:
    store = get_typestore(distro)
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


if __name__ == "__main__":
    import sys

    print(write_msg_files(Path(sys.argv[1] if len(sys.argv) > 1 else "msgs")))
