"""The bridge's wire format byte by byte: keys and tokens against the examples in rmw_zenoh's
`docs/design.md`, type hashes against published values, CDR against rosbags' own deserializer
and a hand-laid byte layout, the attachment against the design document's layout."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from services.common.messages import DetectedObject, Detection, JointState, JointTarget
from services.ros2_bridge import convert, ros_keys
from services.ros2_bridge.wire import Attachment, Codec, WireError, gid_for

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
"""std_msgs/msg/String, as printed in rmw_zenoh's docs/design.md."""

JAZZY_HASHES = {
    "std_msgs/msg/String": STRING_HASH,
    # As `ros2 topic info -v` prints them on Jazzy systems (quoted in public repositories'
    # logs and tests; each agrees with at least two independent ones).
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "geometry_msgs/msg/PointStamped": "RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "trajectory_msgs/msg/JointTrajectory": "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
    "std_msgs/msg/Float64MultiArray": "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "geometry_msgs/msg/TransformStamped": "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206",
    "rosgraph_msgs/msg/Clock": "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
}

# rmw_zenoh docs/design.md, "Graph Cache" examples (demo_nodes_cpp, ROS_DOMAIN_ID=2).
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_LISTENER_SUB = (
    "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
)
DOC_TALKER_PUB = (
    "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
)


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec("jazzy")


@pytest.fixture(scope="module")
def reference():
    """A type store of rosbags' own, apart from the codec's, to deserialize with."""
    return get_typestore(Stores.ROS2_JAZZY)


# ---------------------------------------------------------------- names


@pytest.mark.parametrize("type_name, expected", JAZZY_HASHES.items())
def test_type_hash_is_the_published_one(codec: Codec, type_name: str, expected: str) -> None:
    assert codec.type_hash(type_name) == expected


def test_humble_has_no_type_hashes() -> None:
    assert Codec("humble").type_hash("sensor_msgs/msg/JointState") == "TypeHashNotSupported"


def test_data_keys_are_the_design_documents_examples() -> None:
    assert (
        ros_keys.topic_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH)
        == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    topic = ros_keys.fully_qualified("/robot1", "chatter")
    assert (
        ros_keys.topic_key(0, topic, "std_msgs/msg/String", STRING_HASH)
        == f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert ros_keys.fully_qualified("/robot1", "/chatter") == "/chatter"


def test_liveliness_tokens_are_the_design_documents_examples() -> None:
    assert (
        ros_keys.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener")
        == DOC_LISTENER_NODE
    )
    sub = ros_keys.endpoint_token(
        2,
        "aac3178e146ba6f1fc6e6a4085e77f21",
        0,
        10,
        "MS",
        "listener",
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        "::,10:,:,:,,",
    )
    assert sub == DOC_LISTENER_SUB
    pub = ros_keys.endpoint_token(
        2,
        "8b20917502ee955ac4476e0266340d5c",
        0,
        10,
        "MP",
        "talker",
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        "::,7:,:,:,,",
    )
    assert pub == DOC_TALKER_PUB


def test_tokens_mangle_namespaces_and_nested_topics() -> None:
    token = ros_keys.endpoint_token(
        0,
        "1f",
        0,
        3,
        "MP",
        "pinnbot_bridge",
        "/arm0/joint_states",
        "sensor_msgs/msg/JointState",
        "H",
        namespace="/lab/cell1",
    )
    assert (
        token
        == "@ros2_lv/0/1f/0/3/MP/%/%lab%cell1/pinnbot_bridge/%arm0%joint_states/sensor_msgs::msg::dds_::JointState_/H/::,10:,:,:,,"
    )
    fields = ros_keys.parse_endpoint_token(token)
    assert (fields["topic"], fields["type"], fields["kind"]) == (
        "/arm0/joint_states",
        "sensor_msgs/msg/JointState",
        "MP",
    )
    with pytest.raises(ValueError):
        ros_keys.endpoint_token(0, "1f", 0, 3, "XX", "n", "/t", "std_msgs/msg/String", "H")


def test_dds_type_names_round_trip() -> None:
    assert (
        ros_keys.dds_type("trajectory_msgs/msg/JointTrajectory")
        == "trajectory_msgs::msg::dds_::JointTrajectory_"
    )
    assert (
        ros_keys.ros_type("trajectory_msgs::msg::dds_::JointTrajectory_")
        == "trajectory_msgs/msg/JointTrajectory"
    )
    for bad in ("JointState", "sensor_msgs/JointState"):
        with pytest.raises(ValueError):
            ros_keys.dds_type(bad)


# ---------------------------------------------------------------- attachment


def test_attachment_layout_is_the_design_documents() -> None:
    gid = bytes(range(16))
    raw = Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    # int64 LE sequence, int64 LE ns timestamp, one byte of GID length (16), the GID.
    assert (
        raw
        == (7).to_bytes(8, "little")
        + (1_700_000_000_123_456_789).to_bytes(8, "little")
        + b"\x10"
        + gid
    )
    assert len(raw) == 33
    assert Attachment.decode(raw) == Attachment(7, 1_700_000_000_123_456_789, gid)


@pytest.mark.parametrize(
    "raw", [b"", b"\x00" * 16, b"\x00" * 17 + b"\x01" * 3, (b"\x00" * 16) + b"\x10" + b"\x00" * 20]
)
def test_malformed_attachment_is_an_error(raw: bytes) -> None:
    with pytest.raises(WireError):
        Attachment.decode(raw)


def test_gid_is_stable_and_per_entity() -> None:
    assert gid_for("a") == gid_for("a") and len(gid_for("a")) == 16 and gid_for("a") != gid_for("b")


# ---------------------------------------------------------------- CDR


def test_joint_state_cdr_reads_back_with_rosbags(codec: Codec, reference) -> None:
    state = JointState(
        stamp=1_700_000_000.25,
        robot="arm0",
        name=["j1", "j2"],
        position=[0.5, -1.25],
        velocity=[0.1, 0.2],
        effort=[],
    )
    raw = codec.serialize(convert.joint_state(codec, state))
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation, no options
    back = reference.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1_700_000_000, 250_000_000)
    assert back.header.frame_id == "arm0_base"
    assert back.name == ["j1", "j2"]
    assert (
        back.position.tolist() == [0.5, -1.25]
        and back.velocity.tolist() == [0.1, 0.2]
        and back.effort.tolist() == []
    )


def test_float64_multi_array_bytes_are_cdr_by_hand(codec: Codec) -> None:
    raw = codec.serialize(convert.float64_array(codec, [1.5, -2.0]))
    # header | layout.dim: uint32 count 0 | layout.data_offset: uint32 0 | data: uint32 count 2,
    # padded to 8 (offsets count from after the header) | two float64 LE.
    expected = (
        b"\x00\x01\x00\x00"
        + struct.pack("<III", 0, 0, 2)
        + b"\x00" * 4
        + struct.pack("<dd", 1.5, -2.0)
    )
    assert raw == expected


def test_image_and_camera_info_cdr_read_back(codec: Codec, reference) -> None:
    rgb = bytes(range(2 * 3 * 3)) * 1
    raw = codec.serialize(convert.image(codec, rgb, 3, 2, 12.5, "arm0_camera"))
    back = reference.deserialize_cdr(raw, "sensor_msgs/msg/Image")
    assert (back.width, back.height, back.step, back.encoding) == (3, 2, 9, "rgb8")
    assert bytes(back.data) == rgb
    ros_image = convert.from_image(back)
    assert (ros_image.width, ros_image.height, ros_image.rgb, ros_image.stamp) == (3, 2, rgb, 12.5)
    with pytest.raises(WireError):
        convert.image(codec, rgb[:-1], 3, 2, 0.0, "f")


def test_detection_and_trajectory_cdr_read_back(codec: Codec, reference) -> None:
    detection = Detection(
        stamp=3.0,
        render_started=2.9,
        received=3.0,
        detected=3.01,
        trace_id="t1",
        robot="arm0",
        joint_position=[0.0, 1.0],
        objects=[DetectedObject(position=[0.01, -0.02], pixel=[60, 70], area_px=30)],
        depth=0.3,
    )
    [point] = convert.detection_points(codec, detection)
    back = reference.deserialize_cdr(codec.serialize(point), "geometry_msgs/msg/PointStamped")
    assert (back.point.x, back.point.y, back.point.z, back.header.frame_id) == (
        0.01,
        -0.02,
        0.3,
        "arm0_camera",
    )
    target = JointTarget(stamp=4.0, trace_id="t1", robot="arm0", position=[0.3, 0.4])
    back = reference.deserialize_cdr(
        codec.serialize(convert.joint_trajectory(codec, target, ["a", "b"])),
        "trajectory_msgs/msg/JointTrajectory",
    )
    assert back.joint_names == ["a", "b"] and len(back.points) == 1
    assert back.points[0].positions.tolist() == [0.3, 0.4]
    # Without known joint names the trajectory still names every joint.
    back = reference.deserialize_cdr(
        codec.serialize(convert.joint_trajectory(codec, target, [])),
        "trajectory_msgs/msg/JointTrajectory",
    )
    assert back.joint_names == ["joint1", "joint2"]


def test_ros_messages_built_by_rosbags_convert_into_pinnbot(codec: Codec, reference) -> None:
    T = reference.types
    message = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=500_000_000), frame_id=""
        ),
        name=["elbow", "shoulder"],
        position=np.array([1.0, 2.0]),
        velocity=np.array([]),
        effort=np.array([]),
    )
    raw = bytes(reference.serialize_cdr(message, "sensor_msgs/msg/JointState"))
    state = convert.from_joint_state(
        codec.deserialize(raw, "sensor_msgs/msg/JointState"), "arm1", ["shoulder", "elbow"]
    )
    assert (state.stamp, state.name, state.position, state.robot) == (
        5.5,
        ["shoulder", "elbow"],
        [2.0, 1.0],
        "arm1",
    )
    with pytest.raises(WireError):
        convert.from_joint_state(message, "arm1", ["wrist"])


@pytest.mark.parametrize(
    "raw",
    [
        b"",
        b"\x00\x01",
        b"\x07\x07\x00\x00" + b"\x00" * 40,
        b"\x00\x01\x00\x00" + b"\xff" * 7,
        b"\x00\x01\x00\x00" + struct.pack("<I", 10**9),
    ],
)
def test_bad_cdr_is_a_wire_error(codec: Codec, raw: bytes) -> None:
    with pytest.raises(WireError):
        codec.deserialize(raw, "sensor_msgs/msg/JointState")
