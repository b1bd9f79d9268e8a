"""The bytes rmw_zenoh puts on the wire: CDR payloads (via `rosbags`, with their 4-byte
encapsulation header), the per-sample attachment, and each type's hash for a ROS 2 distribution.
No transport here.

Attachment (rmw_zenoh `docs/design.md`, "Publishers"): int64 sequence number (little-endian),
int64 source timestamp in ns since the UNIX epoch (little-endian), one byte with the GID length
(16), the GID's 16 bytes.

Type hashes are REP-2011's RIHS01, computed by `rosbags` from the message definitions of the
distribution's type store (`interfaces.rihs01`); Humble predates type hashes, and rmw_zenoh
writes `TypeHashNotSupported` in its keys instead. The store also holds the services and actions
of `services/ros2_bridge/msgs/` (`interfaces.register_folder`), which rosbags does not ship.

Services (rmw_zenoh `rmw_service_data.cpp`, `rmw_client_data.cpp`): a request is a query on the
service's key with the client's attachment (its sequence number, timestamp and GID); the reply
carries the same sequence number and GID, with the server's timestamp.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

from rosbags.typesys import Stores, get_typestore

Distro = Literal["humble", "jazzy", "kilted"]
STORES: dict[str, Stores] = {
    "humble": Stores.ROS2_HUMBLE,
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
}
NO_TYPE_HASH = "TypeHashNotSupported"
GID_LEN = 16
_ATTACHMENT = struct.Struct("<qqB")
MAX_CDR_BYTES = 32 * 1024 * 1024
"""A 4K rgb8 image is 25 MB; anything beyond that on a bridged key is hostile."""

JOINT_STATE = "sensor_msgs/msg/JointState"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
CLOCK = "rosgraph_msgs/msg/Clock"
GET_POSITION_IK = "moveit_msgs/srv/GetPositionIK"
FOLLOW_JOINT_TRAJECTORY = "control_msgs/action/FollowJointTrajectory"
CANCEL_GOAL = "action_msgs/srv/CancelGoal"
GOAL_STATUS_ARRAY = "action_msgs/msg/GoalStatusArray"


class WireError(ValueError):
    """Bytes on a bridged key that are not what the key says they are."""


@dataclass(frozen=True)
class Attachment:
    sequence: int
    timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_LEN:
            raise ValueError(f"gid must be {GID_LEN} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence, self.timestamp_ns, GID_LEN) + self.gid

    @classmethod
    def decode(cls, raw: bytes) -> Attachment:
        if len(raw) < _ATTACHMENT.size:
            raise WireError(
                f"attachment of {len(raw)} bytes, need at least {_ATTACHMENT.size + GID_LEN}"
            )
        sequence, stamp, gid_len = _ATTACHMENT.unpack_from(raw)
        if len(raw) != _ATTACHMENT.size + gid_len:
            raise WireError(f"attachment of {len(raw)} bytes does not hold its {gid_len}-byte gid")
        return cls(sequence, stamp, bytes(raw[_ATTACHMENT.size :]))


def gid_for(token: str) -> bytes:
    """A stable 16-byte GID for an entity, from its liveliness token (unique per entity)."""
    return hashlib.sha256(token.encode()).digest()[:GID_LEN]


class Codec:
    """CDR for the types of one distribution."""

    def __init__(self, distro: Distro = "jazzy") -> None:
        self.distro = distro
        self.store = _store(distro)
        self.types = self.store.types

    def type_hash(self, type_name: str) -> str:
        if self.distro == "humble":
            return NO_TYPE_HASH
        return _hash(self.distro, type_name)

    def serialize(self, message: Any) -> bytes:
        return bytes(self.store.serialize_cdr(message, message.__msgtype__))

    def deserialize(self, raw: bytes, type_name: str) -> Any:
        """The message, or WireError for anything that is not a CDR `type_name`."""
        if len(raw) > MAX_CDR_BYTES:
            raise WireError(f"payload of {len(raw)} bytes exceeds {MAX_CDR_BYTES}")
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise WireError(
                f"no CDR encapsulation header (got {bytes(raw[:4]).hex() or 'nothing'})"
            )
        try:
            return self.store.deserialize_cdr(raw, type_name)
        except Exception as exc:  # noqa: BLE001 - rosbags raises SerdeError, struct and index errors
            raise WireError(f"not a CDR {type_name}: {exc}") from None


@cache
def _store(distro: str):
    from services.ros2_bridge.interfaces import register_folder

    store = get_typestore(STORES[distro])
    register_folder(store)
    return store


@cache
def _hash(distro: str, type_name: str) -> str:
    from services.ros2_bridge.interfaces import rihs01

    return rihs01(_store(distro), type_name)
