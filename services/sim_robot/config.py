"""Settings of the simulated arm (env prefix `PINNBOT_SIM_`; lists as JSON, e.g. `[0.5, 0.4]`).

`arm` picks the robot: the paper's planar 2R (`planar2r`, built from `link_lengths`,
`joint_limits`, `initial_joint_positions`, `camera_height_m` and the PID fields below) or a spatial
arm bundled with PyBullet (`kuka_iiwa`, `franka_panda`: its URDF's joints and limits, per-arm gains
in `services.sim_robot.spatial_world`, and the `spatial_*` fields). `urdf` instead names a user's
arm by its URDF or xacro file (with `tip_link`, `xacro_args`, `camera_offset_m`): everything else
about it is derived from the file. The camera, timing, watchdog, feedforward and table fields
apply to every arm."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import AliasChoices, Field, model_validator
from pydantic_settings import SettingsConfigDict

from services.common.messages import ArmName, FiniteFloat, Identifier, SceneAppearance, TableTexture
from services.common.settings import ServiceSettings
from services.kinematics import arms

PerJoint = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
"""One value per revolute joint (θ1, θ2)."""
LinkLength = Annotated[FiniteFloat, Field(gt=0.01, le=10.0)]


class SimRobotSettings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix="PINNBOT_SIM_", extra="ignore", populate_by_name=True
    )

    robot_id: Identifier = "arm0"
    arm: ArmName = Field(
        "planar2r", validation_alias=AliasChoices("PINNBOT_SIM_ARM", "PINNBOT_ARM")
    )
    """Which arm to simulate (shared with pinn as `PINNBOT_ARM`): `planar2r`, `kuka_iiwa` or `franka_panda`."""
    urdf: str = ""
    """A user's arm: the path of its URDF or xacro file (`arm` is then ignored: the arm is the
    file's); `package://` resolved through `PINNBOT_URDF_PACKAGE_PATH` and `ROS_PACKAGE_PATH`."""
    tip_link: str = ""
    """The URDF's end-effector link (the camera's mount); empty: the chain's single leaf."""
    xacro_args: str = ""
    """A xacro file's arguments, `name:=value` separated by spaces."""
    camera_offset_m: float | None = Field(None, ge=0.0, le=1.0)
    """A URDF arm's camera eye beyond its tip frame along the tool axis (m); unset: 2 cm beyond
    the farthest point of what the tip carries (`services.kinematics.tool_extent`)."""
    link_lengths: Annotated[list[LinkLength], Field(min_length=2, max_length=2)] = [0.5, 0.4]
    joint_limits: Annotated[list[PerJoint], Field(min_length=2, max_length=2)] = [
        [-math.pi, math.pi],
        [-math.pi, math.pi],
    ]
    """[[lower, upper] of θ1, [lower, upper] of θ2] (rad)."""
    initial_joint_positions: PerJoint = [0.0, 1.0]

    joint_state_rate_hz: float = Field(200.0, gt=0, le=1000)
    camera_rate_hz: float = Field(30.0, ge=0, le=240)
    """0 turns the camera off."""
    image_width: int = Field(128, ge=16, le=1024)
    image_height: int = Field(128, ge=16, le=1024)
    fov_deg: float = Field(60.0, gt=5, lt=150)
    """Vertical field of view (degrees, as PyBullet takes it); pixels are square."""
    camera_height_m: float = Field(0.3, gt=0.05, le=2.0)
    """The camera eye above the table top; also the `depth` in the image intrinsics."""

    watchdog_s: float = Field(0.5, ge=0)
    """Hold position when no joint target came for this long (sim time); 0 turns the watchdog off."""
    sim_dt: float = Field(1.0 / 400.0, ge=1e-4, le=0.02)
    realtime: bool = True
    """Pace the simulation to the wall clock (the node); False runs as fast as it can."""

    # Tuned with inverse-dynamics feedforward, stable for sim_dt up to 1/240 s: a step of up to
    # 2 rad per joint settles to ≤ 1 mm end-effector error in ≤ 0.8 s (sim time).
    kp: PerJoint = [400.0, 60.0]
    """N·m/rad."""
    ki: PerJoint = [1000.0, 150.0]
    """N·m/(rad·s)."""
    kd: PerJoint = [25.0, 3.0]
    """N·m·s/rad."""
    max_velocity: PerJoint = [4.0, 4.0]
    """rad/s."""
    max_acceleration: PerJoint = [30.0, 30.0]
    """rad/s², of the reference profile the PID tracks."""
    max_effort: PerJoint = [40.0, 15.0]
    """N·m."""
    feedforward: bool = True
    """Add the reference motion's inverse-dynamics torque to the PID's (the PID then only corrects)."""

    object_radius_m: float = Field(0.02, gt=0.002, le=0.2)
    table_half_size_m: float = Field(1.2, gt=0.1, le=10.0)
    """Objects must lie on the table: |x|, |y| ≤ this."""
    max_objects: int = Field(64, ge=1, le=1024)
    light_direction: Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)] = [
        0.0,
        0.0,
        1.0,
    ]
    """Towards the light (world frame); with the two below, the scene's initial `SceneAppearance`."""
    light_intensity: float = Field(0.3, ge=0.0, le=2.0)
    """Diffuse light coefficient."""
    light_ambient: float = Field(0.7, ge=0.0, le=2.0)
    """Ambient light coefficient."""
    table_texture: TableTexture = "plain"
    texture_seed: int = Field(0, ge=0, le=2**31 - 1)

    spatial_initial_joint_positions: list[FiniteFloat] = []
    """A spatial arm's start pose (rad, one per joint); empty: its planned ready pose, the camera
    looking straight down over the middle of the object ring (`services.kinematics.workspace`)."""
    spatial_object_reach_m: (
        Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)] | None
    ) = None
    """[nearest, farthest] distance from a spatial arm's base (m) at which objects may be placed;
    None: the ring the arm's own IK can hold the camera straight above at every heading, planned
    from its chain (`services.kinematics.workspace`)."""

    @model_validator(mode="after")
    def _check(self) -> SimRobotSettings:
        for j, (lo, hi) in enumerate(self.joint_limits):
            if not lo < hi:
                raise ValueError(f"joint_limits[{j}]: lower {lo} must be below upper {hi}")
        for name in ("kp", "ki", "kd"):
            if any(v < 0 for v in getattr(self, name)):
                raise ValueError(f"{name}: gains must be ≥ 0")
        for name in ("max_velocity", "max_acceleration", "max_effort"):
            if any(v <= 0 for v in getattr(self, name)):
                raise ValueError(f"{name}: limits must be > 0")
        near, far = self.spatial_object_reach_m or (0.0, 1.0)
        if not 0.0 <= near < far:
            raise ValueError(
                f"spatial_object_reach_m: need 0 ≤ nearest < farthest, got [{near}, {far}]"
            )
        if not arms.is_planar(self.arm) and not self.urdf and self.spatial_initial_joint_positions:
            from services.kinematics.tool_camera import (
                arm_chain,  # parses the URDF: only when needed
            )

            chain = arm_chain(self.arm)
            q = self.spatial_initial_joint_positions
            if len(q) != chain.dof:
                raise ValueError(
                    f"spatial_initial_joint_positions: {self.arm} has {chain.dof} joints, got {len(q)} values"
                )
        self.appearance()  # a zero light direction is refused here, at start
        if self.joint_state_rate_hz > 1.0 / self.sim_dt + 1e-9:
            raise ValueError(
                f"joint_state_rate_hz: {self.joint_state_rate_hz} Hz exceeds the step rate "
                f"1/sim_dt = {1 / self.sim_dt:g} Hz"
            )
        return self

    def appearance(self) -> SceneAppearance:
        return SceneAppearance(
            light_direction=self.light_direction,
            light_intensity=self.light_intensity,
            light_ambient=self.light_ambient,
            table_texture=self.table_texture,
            texture_seed=self.texture_seed,
        )
