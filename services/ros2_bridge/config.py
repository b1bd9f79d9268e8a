"""Settings of the ROS 2 bridge (env prefix `PINNBOT_ROS2_BRIDGE_`; lists as JSON or comma-separated).

The bridge joins the same Zenoh network as a ROS 2 system running `rmw_zenoh_cpp` (both connect
to one router; `PINNBOT_ZENOH_CONNECT`) and speaks ROS 2's wire format for the `distro` in
`domain_id` (`ROS_DOMAIN_ID` is read too).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from services.common.messages import ArmName, Identifier, Point2
from services.common.settings import ServiceSettings
from services.ros2_bridge.wire import Distro

RosName = Annotated[
    str,
    Field(
        min_length=1,
        max_length=128,
        pattern=r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$",
    ),
]
"""A ROS topic or node name (letters, digits, underscores between slashes)."""


class Ros2BridgeSettings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix="PINNBOT_ROS2_BRIDGE_", extra="ignore", populate_by_name=True
    )

    distro: Distro = "jazzy"
    """Whose type hashes go into the keys: `jazzy`, `kilted`, or `humble` (no hashes)."""
    domain_id: int = Field(
        0,
        ge=0,
        le=232,
        # ROS's own name too; code passes `domain_id=` (populate_by_name), never a bare env name
        validation_alias=AliasChoices("PINNBOT_ROS2_BRIDGE_DOMAIN_ID", "ROS_DOMAIN_ID"),
    )
    node_name: Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=64)] = (
        "pinnbot_bridge"
    )
    namespace: Annotated[
        str, Field(pattern=r"^/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$")
    ] = "/"
    robots: Annotated[list[Identifier], NoDecode] = ["arm0"]
    """pinnbot's robots shown to ROS: joint states, camera, detections, joint targets, IK goals."""
    arm: ArmName = Field(
        "planar2r", validation_alias=AliasChoices("PINNBOT_ROS2_BRIDGE_ARM", "PINNBOT_ARM")
    )
    """The arm the IK goals are for (`PINNBOT_ARM`, as pinn and sim_robot read it)."""
    ik_timeout_s: float = Field(1.0, gt=0, le=30)
    """How long pinn has for an IK goal, and for a `/compute_ik` request that sets no timeout."""
    compute_ik: bool = True
    """Serve `/compute_ik` (moveit_msgs/srv/GetPositionIK) for the robots shown."""
    compute_ik_host: Literal["bridge", "pinn"] = "bridge"
    """Which process answers `/compute_ik`: the bridge, asking pinn over the bus, or pinn itself
    (`services.pinn.ros_compute_ik`, as the ROS node `<node_name>_ik`; pinn reads this setting
    too): one hop fewer, the bridge then serves no `/compute_ik` of its own."""
    trajectory_controller: Annotated[
        str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=64)
    ] = "joint_trajectory_controller"
    """Whose `follow_joint_trajectory` action the bridge serves for each robot sim_robot runs."""
    trajectory_action: bool = True
    trajectory_override: bool = False
    """Let a trajectory goal run while another publisher keeps publishing the robot's joint
    targets through the goal's hold (one that does not hold off, unlike the loop): off, the goal
    is aborted, and new goals are rejected for `trajectory_idle_s`."""
    trajectory_idle_s: float = Field(1.0, gt=0, le=60)
    """How long after a joint target that came through a hold new goals are rejected."""

    ros_robot: Identifier | None = None
    """A robot that only ROS drives, in place of sim_robot (off when unset): its joint states come
    from `ros_joint_states_topic`, its camera from `/<ros_robot>/camera/{image_raw,camera_info}`,
    and pinnbot's joint targets for it go to `/<ros_controller>/commands`."""
    ros_joint_states_topic: RosName = "/joint_states"
    ros_controller: RosName = "forward_position_controller"
    """A ros2_control forward position controller (std_msgs/Float64MultiArray commands)."""
    ros_joint_names: Annotated[list[str], NoDecode] = []
    """The controller's joints in its order; joint states are reordered to it (empty: as received)."""
    ros_camera_depth_m: float = Field(0.3, gt=0.01, le=10)
    """The ROS camera's distance to the table plane (CameraInfo does not carry it)."""
    ros_link_lengths: Annotated[
        list[Annotated[float, Field(gt=0.01, le=10.0)]], Field(min_length=2, max_length=2)
    ] = [0.5, 0.4]
    """The ROS robot's link lengths (m) in its `description`, when `arm` is `planar2r`."""
    ros_joint_limits: list[Point2] = []
    """[lower, upper] (rad) per joint in its `description`; empty: ±π for each."""

    @field_validator("robots", "ros_joint_names", mode="before")
    @classmethod
    def _split_names(cls, value: object) -> object:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [part.strip() for part in text.split(",") if part.strip()]
        return value

    @field_validator("robots")
    @classmethod
    def _unique(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError("robot ids must be unique")
        return value
