"""The bridged types' message definitions as `.msg` files, written from rosbags' type store: one
`<package>/msg/<Name>.msg` file per type and dependency; and the services and actions of
`services/ros2_bridge/msgs/` (`GetPositionIK.srv`, `FollowJointTrajectory.action`, ...) as they
are there, with the messages they use. For ROS-side tools without a ROS
install that want the definitions as files, e.g. zenoh-ros2-sdk, which would fetch them from Git
(`get_registry(folder)` before its first publisher or subscriber); it then computes the type
hashes from them on its own.

    python -m services.ros2_bridge.msgdefs DIR
"""

from __future__ import annotations

from pathlib import Path

from rosbags.typesys import Stores, get_typestore

from services.ros2_bridge.interfaces import MSGS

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
    # what the services and actions of msgs/ use from rosbags' store
    "sensor_msgs/msg/MultiDOFJointState",
    "trajectory_msgs/msg/MultiDOFJointTrajectory",
    "shape_msgs/msg/SolidPrimitive",
    "shape_msgs/msg/Mesh",
    "shape_msgs/msg/Plane",
    "action_msgs/msg/GoalInfo",
    "action_msgs/msg/GoalStatusArray",
    "unique_identifier_msgs/msg/UUID",
    "builtin_interfaces/msg/Duration",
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
    for path in MSGS.glob("*/*/*.*"):
        if path.suffix in (".msg", ".srv", ".action"):
            target = root / path.relative_to(MSGS)
            target.parent.mkdir(parents=True, exist_ok=True)
            text = path.read_text()
            if path.suffix != ".msg":
                text = qualified(text, path.parts[-3])
            target.write_text(text)
    return root


PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "string", "wstring"} | {
    f"{u}int{n}" for u in ("", "u") for n in (8, 16, 32, 64)
}


def qualified(text: str, package: str) -> str:
    """A `.srv` / `.action` text with its package's messages named `package/Name`: the same
    definition (and hash), for tools that resolve a relative name in a `srv` folder to
    `package/srv/msg/Name` (rosbags' msg parser; zenoh-ros2-sdk's service client then fails)."""
    lines = []
    for line in text.splitlines():
        parts = line.split(maxsplit=1)
        if len(parts) == 2 and "=" not in line and parts[0] != "---":
            bare = parts[0].split("[", 1)[0].split("<=", 1)[0]
            if "/" not in bare and bare not in PRIMITIVES:
                line = f"{package}/{parts[0]} {parts[1]}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def _write(root: Path, type_name: str, text: str) -> None:
    package, _, name = type_name.split("/")
    folder = root / package / "msg"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.msg").write_text(text)


if __name__ == "__main__":
    import sys

    print(write_msg_files(Path(sys.argv[1] if len(sys.argv) > 1 else "msgs")))
