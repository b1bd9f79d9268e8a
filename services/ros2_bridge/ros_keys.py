"""rmw_zenoh's wire names, built as rmw_zenoh_cpp builds them (its `docs/design.md`, sections
"Topic and Service name mapping to Zenoh key expressions" and "Graph Cache"). Pure strings.

    data key:  <domain_id>/<fully qualified topic without the leading />/<dds type>/<type hash>
               0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...1a18
    node:      @ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node>
    endpoint:  @ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/<MP|MS|SS|SC>/<enclave>/<namespace>/
               <node>/<topic>/<dds type>/<type hash>/<qos>

Names in tokens are mangled (every `/` becomes `%`; an empty enclave or the root namespace is
`%`). The ROS-side names of the pinnbot topics are here too; pinnbot's own keys stay in
`services/common/keys.py`.
"""

from __future__ import annotations

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
SERVICE_SERVER, SERVICE_CLIENT = "SS", "SC"

QOS_DEFAULT = "::,10:,:,:,,"
"""rmw_zenoh's compact QoS: only fields that differ from the rmw default (reliable, volatile,
keep-last) are written; this is keep-last depth 10, what `ros2 topic echo` and rclcpp's default
publisher use (the listener example in the design document)."""
QOS_SENSOR_DATA = "2::,5:,:,:,,"
"""Best effort, depth 5 (rclcpp's sensor-data profile), for the camera images."""
QOS_LATCHED = ":1:,1:,:,:,,"
"""Transient local (durability 1), reliable, keep-last 1: what robot_state_publisher gives
`robot_description` and tf2's static broadcaster `/tf_static` (rmw_zenoh's `qos_to_keyexpr`
writes the durability since its default is volatile, and depth 1 since its default is 42)."""
QOS_TF = "::,100:,:,:,,"
"""Reliable, volatile, keep-last 100: tf2's `DynamicBroadcasterQoS`, for `/tf`."""
QOS_CLOCK = "2::,1:,:,:,,"
"""Best effort, keep-last 1: rclcpp's `ClockQoS`, for `/clock`."""
QOS_SERVICE = "::,10:,:,:,,"
"""rmw's `services_default` (reliable, volatile, keep-last 10): a service's `SS` token (the
`add_two_ints` server's in rmw_zenoh's design document), and the action's services and
feedback. An action's `status` is QOS_LATCHED (rcl_action's status QoS: transient local, depth 1)."""


def mangle(name: str) -> str:
    """`/arm0/joint_states` → `%arm0%joint_states`; the empty name and `/` → `%`."""
    return name.replace("/", "%") if name.strip("/") else "%"


def dds_type(ros_type: str) -> str:
    """`sensor_msgs/msg/JointState` → `sensor_msgs::msg::dds_::JointState_` (as encoded in CDR)."""
    package, kind, name = _split_type(ros_type)
    return f"{package}::{kind}::dds_::{name}_"


def ros_type(dds_name: str) -> str:
    """`sensor_msgs::msg::dds_::JointState_` → `sensor_msgs/msg/JointState`."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"not a DDS type name: {dds_name!r}")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def _split_type(ros_type_name: str) -> tuple[str, str, str]:
    parts = ros_type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"a ROS type is package/msg/Name, got {ros_type_name!r}")
    return parts[0], parts[1], parts[2]


def fully_qualified(namespace: str, topic: str) -> str:
    """A relative topic under the node's namespace; an absolute one as it is (`/a/b`)."""
    if topic.startswith("/"):
        return topic
    ns = namespace.rstrip("/")
    return f"{ns}/{topic}" if ns else f"/{topic}"


def topic_key(domain_id: int, topic: str, type_name: str, type_hash: str) -> str:
    """The data key of a topic (`topic` fully qualified, `type_name` as `pkg/msg/Name`)."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type(type_name)}/{type_hash}"


def node_token(
    domain_id: int, zid: str, node_id: int, node_name: str, namespace: str = "/", enclave: str = ""
) -> str:
    return f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/{NODE}/{mangle(enclave)}/{mangle(namespace)}/{node_name}"


def endpoint_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    node_name: str,
    topic: str,
    type_name: str,
    type_hash: str,
    qos: str = QOS_DEFAULT,
    namespace: str = "/",
    enclave: str = "",
) -> str:
    if kind not in (PUBLISHER, SUBSCRIPTION, "SS", "SC"):
        raise ValueError(f"entity kind must be MP, MS, SS or SC, got {kind!r}")
    return (
        f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/{mangle(namespace)}/"
        f"{node_name}/{mangle(topic)}/{dds_type(type_name)}/{type_hash}/{qos}"
    )


def parse_endpoint_token(token: str) -> dict[str, str]:
    """The fields of an endpoint token (for tests and tools); ValueError when it is not one."""
    parts = token.split("/")
    if len(parts) != 13 or parts[0] != ADMIN_SPACE:
        raise ValueError(f"not an rmw_zenoh endpoint token: {token!r}")
    names = (
        "admin",
        "domain_id",
        "zid",
        "node_id",
        "entity_id",
        "kind",
        "enclave",
        "namespace",
        "node",
        "topic",
        "type",
        "type_hash",
        "qos",
    )
    fields = dict(zip(names, parts))
    fields["topic"] = fields["topic"].replace("%", "/")
    fields["type"] = ros_type(fields["type"])
    return fields


# ---------------------------------------------------------------- the ROS names of pinnbot's topics


def joint_states(robot: str, root: bool = False) -> str:
    """`/<robot>/joint_states`; `/joint_states` (`root`) when the bridge shows one robot."""
    return "/joint_states" if root else f"/{robot}/joint_states"


def robot_description(robot: str, root: bool = False) -> str:
    """robot_state_publisher's latched URDF topic, namespaced as `joint_states`."""
    return "/robot_description" if root else f"/{robot}/robot_description"


TF = "/tf"
TF_STATIC = "/tf_static"
CLOCK = "/clock"


def camera_image(robot: str) -> str:
    return f"/{robot}/camera/image_raw"


def camera_info(robot: str) -> str:
    return f"/{robot}/camera/camera_info"


def detections(robot: str) -> str:
    return f"/{robot}/detections"


def joint_trajectory(robot: str) -> str:
    return f"/{robot}/joint_trajectory"


def ik_goal(robot: str) -> str:
    return f"/{robot}/ik_goal"


def ik_solution(robot: str) -> str:
    return f"/{robot}/ik_solution"


def follow_joint_trajectory(robot: str, controller: str, root: bool = False) -> str:
    """A joint_trajectory_controller's action: `/<controller>/follow_joint_trajectory`, under
    `/<robot>` when the bridge shows several robots."""
    action = f"/{controller.strip('/')}/follow_joint_trajectory"
    return action if root else f"/{robot}{action}"


ACTION_SERVICES = ("send_goal", "cancel_goal", "get_result")
ACTION_TOPICS = ("feedback", "status")


def action_part(action: str, part: str) -> str:
    """rcl_action's names for an action's services and topics: `<action>/_action/<part>`."""
    return f"{action}/_action/{part}"


def controller_commands(controller: str) -> str:
    """A ros2_control forward command controller's input (`std_msgs/Float64MultiArray`)."""
    return f"/{controller.strip('/')}/commands"
