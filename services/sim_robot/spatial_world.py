"""A spatial arm on the table, with a camera on the tool (pure, no Zenoh): one PyBullet ships, or
a user's from its URDF (`settings.urdf`).

    with SpatialArmWorld(SimRobotSettings(arm="kuka_iiwa", watchdog_s=0)) as world:
        world.set_target(q)                  # 7 joint angles (rad)
        world.step_until_settled()
        rgb, header = world.render()         # header.arm == "kuka_iiwa", depth along the optical axis

Every arm takes the same path, a bundled one (`services.kinematics.urdf.BUNDLED`, PyBullet's own
file) as a user's: the URDF is loaded with a fixed base at the world origin, its base on the table
top (z = 0). The camera is `services.kinematics.tool_camera`'s: on the tool axis, beyond the tip
frame by its mount's offset, so nothing of the arm is ever in view. Nothing is written for an arm:
the revolute and prismatic joints are torque-controlled by the shared `JointPID` plus
inverse-dynamics feedforward, with gains per unit of inertia (`derived_tuning`: the URDF's own
masses and inertias weight them through PyBullet's mass matrix), velocity and effort caps from
its limits, and a start pose, view height and object reach planned from its chain
(`services.kinematics.workspace`). Joints off the chain (a gripper's fingers) are held by
position motors at zero within their limits, or as they mimic. A mesh PyBullet cannot find or
read is drawn as a primitive, a visual mesh too heavy to render every frame is drawn from the
link's collision geometry, a link without inertial gets a small default one (`urdf_meshes`; a
moving link without one is named in a warning), and placeholder inertia tensors
(`placeholder_inertia`) give way to PyBullet's estimate.

Everything else — watchdog, scene, render, stepping — is `TableWorld`'s, as for the planar arm.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.common.messages import CameraIntrinsics
from services.kinematics import arms, tool_camera, workspace
from services.kinematics.urdf import BUNDLED, bundled_urdf_path
from services.kinematics.urdf_arm import parse_urdf_arm
from services.kinematics.urdf_files import parse_xacro_args, read_urdf_text
from services.sim_robot import urdf_meshes
from services.sim_robot.camera import NEAR_M, Camera, CameraSpec
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.pid import PIDGains
from services.sim_robot.planar_world import ArmWorld
from services.sim_robot.urdf_meshes import loadable_urdf
from services.sim_robot.world import SceneError, TableWorld

log = logging.getLogger("services.sim_robot")

CAMERA_FAR_DEPTH = 2.0
"""The render's far plane lies 1 m beyond this (m): the table stays in view from any height the
arms reach, also looking obliquely. The header's depth is each pose's own (`camera_depth`)."""


@dataclass(frozen=True)
class ArmTuning:
    """A spatial arm's controller and its start pose, derived from its chain and planned views
    (`derived_tuning`): nothing in it is written for one arm."""

    gains: PIDGains
    """Run weighted by the mass matrix (computed torque, see `JointPID.update`), so per unit of
    inertia and the same for every joint: kp = ω² (1/s²), kd = 2ζ·ω (1/s), ki = ω³/10 (1/s³),
    with ζ = 1 and ω well below the step rate (ω·dt = 0.1 at dt = 1/400 s). Its velocity and
    effort limits are the URDF's (defaults where it gives none)."""
    ready_pose: tuple[float, ...]
    """Joints (rad) that put the camera over the middle of the object ring looking straight down
    (`workspace.plan_views`)."""
    view_height_m: float
    """How high above an object the loop holds the camera (m)."""
    view_tilt_rad: float
    """How far from straight down the loop views an object (rad; `workspace.ViewPlan`)."""
    look_distance_m: float
    """> 0: the loop looks at an object from this far along the optical axis (m)."""
    object_reach_m: tuple[float, float]
    """[nearest, farthest] distance from the base where objects may be placed (m)."""
    object_headings_rad: tuple[float, float] | None = None
    """The arc of headings about the base where objects may be placed; None: all round."""
    inertia_from_file: bool = True
    """Take the links' inertia tensors from the URDF; False: PyBullet's estimate from the
    collision shapes (a URDF whose tensors are placeholders, `placeholder_inertia`)."""


def _gains(omega: float, max_velocity, max_acceleration, max_effort, zeta: float = 1.0) -> PIDGains:
    n = len(max_acceleration)
    return PIDGains(
        kp=(omega * omega,) * n,
        ki=(omega**3 / 10.0,) * n,
        kd=(2.0 * zeta * omega,) * n,
        max_velocity=tuple(max_velocity),
        max_acceleration=tuple(max_acceleration),
        max_effort=tuple(max_effort),
    )


DEFAULT_VELOCITY = 2.0
"""rad/s (m/s for prismatic) where the URDF gives no velocity limit."""
DEFAULT_EFFORT = 1000.0
"""N·m (N) where the URDF gives no effort limit."""
DEFAULT_ACCELERATION = 10.0
"""rad/s² of the reference profile: the slowest joints' of the iiwa's and the Panda's data sheets."""


def derived_tuning(chain, plan: workspace.ViewPlan, inertia_from_file: bool = True) -> ArmTuning:
    """An arm's controller and start pose, from its chain and its planned views alone."""

    def finite_or(value: float, default: float) -> float:
        return value if math.isfinite(value) and value > 0 else default

    return ArmTuning(
        gains=_gains(
            40.0,
            max_velocity=tuple(finite_or(j.velocity, DEFAULT_VELOCITY) for j in chain.joints),
            max_acceleration=(DEFAULT_ACCELERATION,) * chain.dof,
            max_effort=tuple(finite_or(j.effort, DEFAULT_EFFORT) for j in chain.joints),
        ),
        ready_pose=plan.ready_pose,
        view_height_m=plan.view_height_m,
        view_tilt_rad=plan.view_tilt_rad,
        look_distance_m=plan.look_distance_m,
        object_reach_m=plan.object_reach_m,
        object_headings_rad=plan.object_headings_rad,
        inertia_from_file=inertia_from_file,
    )


_plans: dict[str, workspace.ViewPlan] = {}


def planned_views(model: arms.ArmModel) -> workspace.ViewPlan:
    """`workspace.plan_views` of an arm, once per process (1–3 s; the same for the same key)."""
    plan = _plans.get(model.key)
    if plan is None:
        plan = _plans[model.key] = workspace.plan_views(model.chain, model.camera_in_tip)
    return plan


def _moving_links(robot: ET.Element, chain) -> list[ET.Element | None]:
    """The chain's moving links (each joint's child), None where the file has no such link."""
    children = {
        j.get("name"): j.find("child").get("link")
        for j in robot.findall("joint")
        if j.find("child") is not None
    }
    links = {link.get("name"): link for link in robot.findall("link")}
    return [links.get(children.get(joint.name, "")) for joint in chain.joints]


def _links_without_inertia(links: list[ET.Element | None], chain) -> list[str]:
    """Names of the chain's moving links (`_moving_links`) whose URDF gives no mass and inertia."""
    lacking = []
    for joint, link in zip(chain.joints, links):
        inertial = link.find("inertial") if link is not None else None
        mass = inertial.find("mass") if inertial is not None else None
        if (
            inertial is None
            or mass is None
            or inertial.find("inertia") is None
            or float(mass.get("value", 0)) <= 0
        ):
            lacking.append(link.get("name") if link is not None else joint.name)
    return lacking


def placeholder_inertia(links: list[ET.Element | None]) -> bool:
    """True when every moving link of the chain (`_moving_links`, three or more) has the same
    inertia tensor: a file's placeholder, not the arm's. PyBullet's Panda gives each link 0.1 kg·m² about every axis,
    several times the real arm's (its 12 N·m wrist could not even hold the reference's
    accelerations); PyBullet's estimate from the collision meshes gives 0.0004–0.036 kg·m²."""
    tensors = []
    for link in links:
        inertia = link.find("inertial/inertia") if link is not None else None
        if inertia is None:
            return False
        tensors.append(
            tuple(inertia.get(k, "0") for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
        )
    return len(tensors) >= 3 and len(set(tensors)) == 1


def load_urdf_model(settings: SimRobotSettings) -> arms.ArmModel:
    """The user's arm `settings.urdf` names, registered (`arms`); `UrdfError` naming what is wrong."""
    path = Path(settings.urdf)
    text = read_urdf_text(
        path, parse_xacro_args(settings.xacro_args) if settings.xacro_args else None
    )
    return arms.register_urdf(
        text,
        settings.tip_link or None,
        base_dir=path.resolve().parent,
        camera_offset_m=settings.camera_offset_m,
    )


class SpatialArmWorld(TableWorld):
    """A spatial arm (a bundled one by `settings.arm`, or `settings.urdf`), its tool camera, the
    PID and the objects on the table."""

    computed_torque = True

    def __init__(self, settings: SimRobotSettings) -> None:
        # One path for every arm: a user's file, or the one PyBullet ships for a bundled name.
        if settings.urdf:
            self.model = load_urdf_model(settings)
            self.urdf_source = Path(settings.urdf).resolve()
            text = self.model.urdf
        elif settings.arm in BUNDLED:
            self.model = arms.get(settings.arm)
            self.urdf_source = bundled_urdf_path(settings.arm)
            text = self.urdf_source.read_text()
        else:
            raise ValueError(
                f"arm: {settings.arm!r} is not a spatial arm; known: {sorted(BUNDLED)}, or a URDF (urdf)"
            )
        self.urdf_text = text
        self.chain = self.model.chain
        self.passive_joints = (
            self.model.passive
            or parse_urdf_arm(text, self.chain.tip, base_dir=self.urdf_source.parent).passive
        )
        moving = _moving_links(ET.fromstring(text), self.chain)  # parsed once for both checks
        lacking = _links_without_inertia(moving, self.chain)
        if lacking:
            log.warning(
                "%s: moving links %s have no mass and inertia: simulated with %g kg and %g kg·m²",
                self.urdf_source,
                ", ".join(lacking),
                urdf_meshes.DEFAULT_MASS_KG,
                urdf_meshes.DEFAULT_INERTIA_KGM2,
            )
        placeholder = placeholder_inertia(moving)
        if placeholder:
            log.warning("%s: every moving link has the same inertia tensor (a placeholder): PyBullet's estimate "
                        "from the collision shapes is simulated instead", self.urdf_source)  # fmt: skip
        self.plan = planned_views(self.model)
        self.tuning = derived_tuning(self.chain, self.plan, inertia_from_file=not placeholder)
        self.arm_name = self.model.key
        self.joint_names = tuple(self.chain.joint_names)
        self.near_reach, self.far_reach = (
            settings.spatial_object_reach_m or self.tuning.object_reach_m
        )
        self.object_headings = self.tuning.object_headings_rad
        super().__init__(settings, self.tuning.gains, self.chain.lower, self.chain.upper)

    def _urdf_to_load(self) -> str:
        """The text PyBullet loads: meshes resolved against the file's own folder (the registry
        keeps a key's first registration, which may have come from a description, with no folder,
        or from the same text in another folder), the missing ones drawn as primitives."""
        text, missing = loadable_urdf(self.urdf_text, self.urdf_source.parent)
        if missing:
            log.warning(
                "%s: meshes not found or not readable, drawn as primitives: %s",
                self.urdf_source,
                ", ".join(missing),
            )
        return text

    def _load_arm(self) -> None:
        c = self.client
        flags = c.URDF_USE_INERTIA_FROM_FILE if self.tuning.inertia_from_file else 0
        with tempfile.TemporaryDirectory(prefix="pinnbot_arm_") as tmp:
            path = os.path.join(tmp, "arm.urdf")
            with open(path, "w") as f:
                f.write(self._urdf_to_load())
            self.body = c.loadURDF(path, useFixedBase=True, flags=flags)
        infos = [c.getJointInfo(self.body, j) for j in range(c.getNumJoints(self.body))]
        names = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        self.joint_indices = [names[n] for n in self.joint_names]
        self.camera_link = links[self.chain.tip]
        self.camera_in_link = self.model.camera_in_tip
        # Every other movable joint (a gripper's fingers) is held at zero within its limits, or
        # as it mimics (the Panda's fingers: closed).
        held = self._held_positions()
        self.passive = {
            info[0]: (
                held.get(info[1].decode(), float(info[8])),
                float(info[10]) if info[10] > 0 else 100.0,
            )
            for info in infos
            if info[2] != c.JOINT_FIXED and info[0] not in self.joint_indices
        }
        s = self.settings
        self.camera = Camera(
            c,
            CameraSpec(
                width=s.image_width,
                height=s.image_height,
                fov_deg=s.fov_deg,
                depth=CAMERA_FAR_DEPTH,
            ),
        )

    def _held_positions(self) -> dict[str, float]:
        hold = {p.name: p.hold for p in self.passive_joints}
        for p in self.passive_joints:
            if p.mimic is not None:
                joint, multiplier, offset = p.mimic
                hold[p.name] = multiplier * hold.get(joint, 0.0) + offset
        return hold

    def _initial_joint_positions(self) -> Sequence[float]:
        return self.settings.spatial_initial_joint_positions or self.tuning.ready_pose

    def kinematic_eye(self, q: np.ndarray) -> np.ndarray:
        """The camera eye (world xyz) at joints q by the chain's forward kinematics."""
        return tool_camera.camera_pose(self.arm_name, q)[0]

    def measured_eye(self) -> np.ndarray:
        return self.camera_pose()[0]

    def _joint_state_end_effector(self) -> np.ndarray:
        return self.camera_pose()[0]

    def _intrinsics_at(self, eye: np.ndarray, rotation: np.ndarray) -> CameraIntrinsics:
        try:
            depth = tool_camera.camera_depth(eye, rotation)
        except ValueError:
            # Not looking at the table: any positive depth gives the same viewing rays (what
            # `tool_camera.table_point` uses), so the eye's height stands in.
            depth = max(float(eye[2]), NEAR_M)
        normal = [float(v) for v in rotation[2, :]]  # world +z in the camera frame
        return self.intrinsics.model_copy(update={"depth": depth, "table_normal": normal})

    def _check_placement(self, x: float, y: float) -> None:
        r = math.hypot(x, y)
        if not self.near_reach <= r <= self.far_reach:
            raise SceneError(
                f"position ({x:g}, {y:g}) is {r:.3g} m from the {self.arm_name}'s base, outside its reach "
                f"[{self.near_reach:.3g}, {self.far_reach:.3g}] m",
                "position",
            )
        if not workspace.within_headings(self.object_headings, x, y):
            start, end = (math.degrees(a) for a in self.object_headings)
            raise SceneError(
                f"position ({x:g}, {y:g}) is at {math.degrees(math.atan2(y, x)):.0f}° about the "
                f"{self.arm_name}'s base, outside the headings it reaches its ring at "
                f"[{start:.0f}°, {end:.0f}°] (counter-clockwise)",
                "position",
            )


def world_for(settings: SimRobotSettings) -> TableWorld:
    """The world of `settings`: `SpatialArmWorld` for a URDF or a spatial arm's name, else the
    paper's planar arm (`ArmWorld`)."""
    if settings.urdf or arms.is_spatial(settings.arm):
        return SpatialArmWorld(settings)
    return ArmWorld(settings)
