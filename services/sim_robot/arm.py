"""The simulated arm's description (URDF), built from its geometry.

The paper's 2RP arm: two revolute joints about the vertical z axis (θ1 at the base, θ2 at the
elbow) move links l1 and l2 in a horizontal plane above the table; a prismatic joint along z at
the end of link 2 (the paper's third joint, perpendicular to the plane) carries the tool; it is
held at 0 and ignored by the kinematics. A camera link sits at the bottom of the tool, its frame's
x axis along link 2 (heading θ1 + θ2), y to its left, z up; the camera looks down its −z axis.

Heights (world z, the table top at z = 0):
    camera eye        = camera_height
    tool bottom       = camera_height + CAMERA_CLEARANCE
    link plane (axes) = camera_height + tool_length
Every part of the arm is above the camera eye, so it lies behind the camera's image plane and can
never occlude the camera's view of the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.kinematics.planar2r import Planar2R

CAMERA_CLEARANCE = 0.005
"""Gap between the camera eye and the tool's visible bottom (m), more than the render near plane."""

JOINT_NAMES = ("joint1", "joint2")
"""The two revolute joints the kinematics, the controller and JointState know about."""
PRISMATIC_JOINT = "tool_z"
CAMERA_LINK = "camera_link"


@dataclass(frozen=True)
class ArmGeometry:
    """Everything the URDF is made from; lengths in m, masses in kg, limits in rad, rad/s, N·m."""

    arm: Planar2R = field(default_factory=Planar2R)
    camera_height: float = 0.3
    """Camera eye above the table top."""
    tool_length: float = 0.05
    """From the link plane down to the camera eye."""
    link_width: float = 0.04
    link_thickness: float = 0.03
    link_masses: tuple[float, float] = (1.0, 0.6)
    tool_mass: float = 0.2
    max_velocity: tuple[float, float] = (3.0, 3.0)
    max_effort: tuple[float, float] = (40.0, 15.0)
    prismatic_limits: tuple[float, float] = (-0.05, 0.05)
    link_colors: tuple[tuple[float, float, float, float], ...] = (
        (0.25, 0.35, 0.55, 1.0),
        (0.35, 0.45, 0.65, 1.0),
        (0.2, 0.2, 0.2, 1.0),
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.camera_height) and self.camera_height > 0.02):
            raise ValueError(f"camera_height must be > 0.02 m, got {self.camera_height}")
        if not (self.tool_length > self.link_thickness / 2 + CAMERA_CLEARANCE):
            # The links' underside must stay above the camera eye (no occlusion).
            raise ValueError(
                f"tool_length must exceed {self.link_thickness / 2 + CAMERA_CLEARANCE} m"
            )

    @property
    def link_plane_height(self) -> float:
        return self.camera_height + self.tool_length


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> str:
    ixx = mass * (sy**2 + sz**2) / 12.0
    iyy = mass * (sx**2 + sz**2) / 12.0
    izz = mass * (sx**2 + sy**2) / 12.0
    return f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'


def _cylinder_inertia(mass: float, radius: float, length: float) -> str:
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    izz = mass * radius**2 / 2.0
    return f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{ixx:.6g}" iyz="0" izz="{izz:.6g}"/>'


def _rgba(c: tuple[float, ...]) -> str:
    return " ".join(f"{v:g}" for v in c)


def arm_urdf(geometry: ArmGeometry) -> str:
    """The URDF text of the arm; load it with its base at (0, 0, geometry.link_plane_height)."""
    g = geometry
    l1, l2 = g.arm.link_lengths
    (lo1, hi1), (lo2, hi2) = g.arm.joint_limits
    w, t = g.link_width, g.link_thickness
    tool_visible = g.tool_length - CAMERA_CLEARANCE
    tool_radius = 0.015
    links = []
    for name, length, mass, color in (
        ("link1", l1, g.link_masses[0], g.link_colors[0]),
        ("link2", l2, g.link_masses[1], g.link_colors[1]),
    ):
        links.append(
            f"""
  <link name="{name}">
    <inertial><origin xyz="{length / 2:g} 0 0"/><mass value="{mass:g}"/>{_box_inertia(mass, length, w, t)}</inertial>
    <visual><origin xyz="{length / 2:g} 0 0"/><geometry><box size="{length:g} {w:g} {t:g}"/></geometry>
      <material name="{name}_color"><color rgba="{_rgba(color)}"/></material></visual>
  </link>"""
        )
    return f"""<?xml version="1.0"?>
<robot name="planar_2rp">
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><geometry><cylinder radius="{w:g}" length="{t * 2:g}"/></geometry>
      <material name="base_color"><color rgba="0.3 0.3 0.3 1"/></material></visual>
  </link>
  {links[0]}
  {links[1]}
  <link name="tool">
    <inertial><origin xyz="0 0 {-tool_visible / 2:g}"/><mass value="{g.tool_mass:g}"/>{_cylinder_inertia(g.tool_mass, tool_radius, tool_visible)}</inertial>
    <visual><origin xyz="0 0 {-tool_visible / 2:g}"/><geometry><cylinder radius="{tool_radius:g}" length="{tool_visible:g}"/></geometry>
      <material name="tool_color"><color rgba="{_rgba(g.link_colors[2])}"/></material></visual>
  </link>
  <link name="{CAMERA_LINK}">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="{JOINT_NAMES[0]}" type="revolute">
    <parent link="base_link"/><child link="link1"/><origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{lo1:.9g}" upper="{hi1:.9g}" effort="{g.max_effort[0]:g}" velocity="{g.max_velocity[0]:g}"/>
  </joint>
  <joint name="{JOINT_NAMES[1]}" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="{l1:g} 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{lo2:.9g}" upper="{hi2:.9g}" effort="{g.max_effort[1]:g}" velocity="{g.max_velocity[1]:g}"/>
  </joint>
  <joint name="{PRISMATIC_JOINT}" type="prismatic">
    <parent link="link2"/><child link="tool"/><origin xyz="{l2:g} 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{g.prismatic_limits[0]:g}" upper="{g.prismatic_limits[1]:g}" effort="200" velocity="0.5"/>
  </joint>
  <joint name="camera_mount" type="fixed">
    <parent link="tool"/><child link="{CAMERA_LINK}"/><origin xyz="0 0 {-g.tool_length:g}"/>
  </joint>
</robot>
"""
