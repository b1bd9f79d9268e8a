"""A spatial arm on the table, with a camera on the tool (pure, no Zenoh): one PyBullet ships, or
a user's from its URDF (`settings.urdf`).

    with SpatialArmWorld(SimRobotSettings(arm="kuka_iiwa", watchdog_s=0)) as world:
        world.set_target(q)                  # 7 joint angles (rad)
        world.step_until_settled()
        rgb, header = world.render()         # header.arm == "kuka_iiwa", depth along the optical axis

The URDF (`services.kinematics.urdf.BUNDLED`) is loaded with a fixed base at the world origin, its
base on the table top (z = 0). The camera is `services.kinematics.tool_camera`'s: on the tool
axis, beyond the flange (iiwa) or the fingertips (Panda), so nothing of the arm is ever in view.
The revolute joints are torque-controlled by the shared `JointPID` plus inverse-dynamics
feedforward; the Panda's fingers are held closed by position motors.

A user's arm gets nothing written for it: the same computed-torque PID with gains per unit of
inertia (`derived_tuning`: the URDF's own masses and inertias weight them through PyBullet's mass
matrix), velocity and effort caps from its limits, and a start pose, view height and object reach
planned from its chain (`services.kinematics.workspace`). A mesh PyBullet cannot find or read is
drawn as a primitive, and a link without inertial gets a small default one (`urdf_meshes`; a
moving link without one is named in a warning).

Everything else — watchdog, scene, render, stepping — is `TableWorld`'s, as for the planar arm.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from services.common.messages import CameraIntrinsics
from services.kinematics import arms, tool_camera, workspace
from services.kinematics.urdf import bundled_urdf_path
from services.kinematics.urdf_arm import parse_xacro_args, read_urdf_text
from services.sim_robot import urdf_meshes
from services.sim_robot.camera import NEAR_M, Camera, CameraSpec
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.pid import PIDGains
from services.sim_robot.urdf_meshes import loadable_urdf
from services.sim_robot.world import ArmWorld, SceneError, TableWorld

log = logging.getLogger("services.sim_robot")

READY_EYE = (0.55, 0.0, 0.35)
"""The ready pose's camera eye (m): 0.35 m above the table, 0.55 m out along world x, looking
straight down with the image's up pointing away from the base."""

CAMERA_FAR_DEPTH = 2.0
"""The render's far plane lies 1 m beyond this (m): the table stays in view from any height the
arms reach, also looking obliquely. The header's depth is each pose's own (`camera_depth`)."""


@dataclass(frozen=True)
class ArmTuning:
    """A spatial arm's controller and its start pose."""

    gains: PIDGains
    """Run weighted by the mass matrix (computed torque, see `JointPID.update`), so per unit of
    inertia and the same for every joint: kp = ω² (1/s²), kd = 2ζ·ω (1/s), ki = ω³/10 (1/s³),
    with ζ = 1 and ω well below the step rate (ω·dt = 0.1 at dt = 1/400 s). Its velocity and
    effort limits are caps: the URDF's limit applies where it is lower."""
    ready_pose: tuple[float, ...]
    """Joints (rad) that put the camera at READY_EYE looking straight down (tests verify it)."""
    visual_meshes: tuple[str, str] | None = None
    """(from, to) substitution of the visual mesh folder (see `_bundled_urdf_text`)."""
    inertia_from_file: bool = True
    """Take the links' inertia tensors from the URDF; False: PyBullet's estimate from the
    collision shapes (for a URDF whose tensors are placeholders)."""
    view_height_m: float = 0.35
    """How high above an object the loop holds the camera (m)."""
    object_reach_m: tuple[float, float] | None = None
    """[nearest, farthest] distance from the base where objects may be placed (m); None: the
    settings' `spatial_object_reach_m` (the bundled arms')."""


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


TUNING: dict[str, ArmTuning] = {
    # LBR iiwa 7 R800 data sheet: 98, 98, 100, 130, 140, 180, 180 °/s and 176, 176, 110, 110,
    # 110, 40, 40 N·m (the URDF says 10 rad/s and 300 N·m for every joint).
    "kuka_iiwa": ArmTuning(
        gains=_gains(
            40.0,
            max_velocity=(1.710, 1.710, 1.745, 2.269, 2.443, 3.142, 3.142),
            max_acceleration=(10.0, 10.0, 10.0, 12.0, 15.0, 20.0, 20.0),
            max_effort=(176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0),
        ),
        ready_pose=(0.0, 0.5389961045837245, 0.0, -1.612531656053725, 0.0, 0.990064892952137, 0.0),
    ),
    # Panda: the data sheet's limits (its URDF's velocities and efforts are the same).
    "franka_panda": ArmTuning(
        gains=_gains(
            40.0,
            max_velocity=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
            max_acceleration=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
            max_effort=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
        ),
        ready_pose=(
            0.0, -0.025284505003825408, 0.0, -1.9713465497169804, 0.0, 1.946062044713155, 0.7853981633967524,
        ),  # fmt: skip
        # The visual meshes hold ~100,000 triangles that TinyRenderer draws for every image
        # (22 ms at 128×128) though the camera never sees them; the collision meshes (1 ms) have
        # the same extents to 0.1 mm (the fingertips end 0.112 m beyond the hand frame in both,
        # 18 mm behind the eye), so the tests' occlusion check holds for the real visuals too.
        visual_meshes=("meshes/visual/", "meshes/collision/"),
        # Its URDF gives every link 0.1 kg·m² about each axis, a placeholder (several times the
        # real arm's: the wrist's 12 N·m could not even hold the reference's accelerations);
        # PyBullet's estimate from the collision meshes gives 0.0004–0.036 kg·m², like the arm's.
        inertia_from_file=False,
    ),
}


DEFAULT_VELOCITY = 2.0
"""rad/s (m/s for prismatic) where the URDF gives no velocity limit."""
DEFAULT_EFFORT = 1000.0
"""N·m (N) where the URDF gives no effort limit."""
DEFAULT_ACCELERATION = 10.0
"""rad/s² of the reference profile: the bundled arms' slowest joints' (their data sheets)."""


def derived_tuning(chain, plan: workspace.ViewPlan) -> ArmTuning:
    """A URDF arm's controller and start pose, from its chain and its planned views alone."""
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
        object_reach_m=plan.object_reach_m,
    )


def _bundled_urdf_text(arm: str, tuning: ArmTuning) -> str | None:
    """The URDF to load when it must differ from the bundled file (else None): the visual meshes
    substituted, mesh paths made absolute (the text is loaded from a temporary folder)."""
    if tuning.visual_meshes is None:
        return None
    path = bundled_urdf_path(arm)
    text = path.read_text()
    old, new = tuning.visual_meshes
    text = text.replace(f"package://{old}", f"package://{new}")
    return text.replace("package://", f"{path.parent}{os.sep}")


def _links_without_inertia(text: str, chain) -> list[str]:
    """The chain's moving links (each joint's child) whose URDF gives no mass and inertia."""
    robot = ET.fromstring(text)
    children = {j.get("name"): j.find("child").get("link") for j in robot.findall("joint") if j.find("child") is not None}
    links = {link.get("name"): link for link in robot.findall("link")}
    lacking = []
    for joint in chain.joints:
        link = links.get(children.get(joint.name, ""))
        inertial = link.find("inertial") if link is not None else None
        mass = inertial.find("mass") if inertial is not None else None
        if inertial is None or mass is None or inertial.find("inertia") is None or float(mass.get("value", 0)) <= 0:
            lacking.append(children.get(joint.name, joint.name))
    return lacking


def load_urdf_model(settings: SimRobotSettings) -> arms.ArmModel:
    """The user's arm `settings.urdf` names, registered (`arms`); `UrdfError` naming what is wrong."""
    path = Path(settings.urdf)
    text = read_urdf_text(path, parse_xacro_args(settings.xacro_args) if settings.xacro_args else None)
    return arms.register_urdf(
        text, settings.tip_link or None, base_dir=path.resolve().parent, camera_offset_m=settings.camera_offset_m
    )


class SpatialArmWorld(TableWorld):
    """A spatial arm (a bundled one by `settings.arm`, or `settings.urdf`), its tool camera, the
    PID and the objects on the table."""

    computed_torque = True

    def __init__(self, settings: SimRobotSettings) -> None:
        if settings.urdf:
            self.model = load_urdf_model(settings)
            self.chain = self.model.chain
            lacking = _links_without_inertia(self.model.urdf, self.chain)
            if lacking:
                log.warning(
                    "%s: moving links %s have no mass and inertia: simulated with %g kg and %g kg·m²",
                    settings.urdf, ", ".join(lacking), urdf_meshes.DEFAULT_MASS_KG, urdf_meshes.DEFAULT_INERTIA_KGM2,
                )
            self.plan = workspace.plan_views(self.chain, self.model.camera_in_tip)
            self.tuning = derived_tuning(self.chain, self.plan)
        elif settings.arm in TUNING:
            self.model = arms.get(settings.arm)
            self.chain = self.model.chain
            self.plan = None
            self.tuning = TUNING[settings.arm]
        else:
            raise ValueError(f"arm: {settings.arm!r} is not a spatial arm; known: {sorted(TUNING)}, or a URDF (urdf)")
        self.arm_name = self.model.key
        self.joint_names = tuple(self.chain.joint_names)
        caps = self.tuning.gains

        def capped(limit: float, cap: float) -> float:
            # A limit of 0 (or below) is one the URDF does not give, as `derived_tuning` reads it.
            return min(limit, cap) if limit > 0 else cap

        gains = replace(
            caps,
            max_velocity=tuple(capped(j.velocity, cap) for j, cap in zip(self.chain.joints, caps.max_velocity)),
            max_effort=tuple(capped(j.effort, cap) for j, cap in zip(self.chain.joints, caps.max_effort)),
        )
        self.near_reach, self.far_reach = self.tuning.object_reach_m or settings.spatial_object_reach_m
        super().__init__(settings, gains, self.chain.lower, self.chain.upper)

    def _urdf_to_load(self) -> str | None:
        """The text PyBullet loads (None: the bundled file as it is)."""
        if not self.model.urdf:
            return _bundled_urdf_text(self.arm_name, self.tuning)
        # The file's own folder: the registry keeps a key's first registration, which may have
        # come from a description (no folder) or from the same text in another folder.
        text, missing = loadable_urdf(self.model.urdf, Path(self.settings.urdf).resolve().parent)
        if missing:
            log.warning(
                "%s: meshes not found or not readable, drawn as primitives: %s", self.settings.urdf, ", ".join(missing)
            )
        return text

    def _load_arm(self) -> None:
        c = self.client
        flags = c.URDF_USE_INERTIA_FROM_FILE if self.tuning.inertia_from_file else 0
        text = self._urdf_to_load()
        if text is None:
            self.body = c.loadURDF(str(bundled_urdf_path(self.arm_name)), useFixedBase=True, flags=flags)
        else:
            with tempfile.TemporaryDirectory(prefix="pinnbot_arm_") as tmp:
                path = os.path.join(tmp, "arm.urdf")
                with open(path, "w") as f:
                    f.write(text)
                self.body = c.loadURDF(path, useFixedBase=True, flags=flags)
        infos = [c.getJointInfo(self.body, j) for j in range(c.getNumJoints(self.body))]
        names = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        self.joint_indices = [names[n] for n in self.joint_names]
        self.camera_link = links[self.chain.tip]
        self.camera_in_link = self.model.camera_in_tip
        # Every other movable joint (a gripper's fingers) is held where the URDF says: at its
        # lower limit for a bundled arm (the Panda's fingers closed), at zero within its limits
        # (or as it mimics) for a user's arm.
        held = self._held_positions()
        self.passive = {
            info[0]: (held.get(info[1].decode(), float(info[8])), float(info[10]) if info[10] > 0 else 100.0)
            for info in infos
            if info[2] != c.JOINT_FIXED and info[0] not in self.joint_indices
        }
        s = self.settings
        self.camera = Camera(
            c, CameraSpec(width=s.image_width, height=s.image_height, fov_deg=s.fov_deg, depth=CAMERA_FAR_DEPTH)
        )

    def _held_positions(self) -> dict[str, float]:
        hold = {p.name: p.hold for p in self.model.passive}
        for p in self.model.passive:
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
        return self.intrinsics.model_copy(update={"depth": depth})

    def _check_placement(self, x: float, y: float) -> None:
        r = math.hypot(x, y)
        if not self.near_reach <= r <= self.far_reach:
            raise SceneError(
                f"position ({x:g}, {y:g}) is {r:.3g} m from the {self.arm_name}'s base, outside its reach "
                f"[{self.near_reach:.3g}, {self.far_reach:.3g}] m",
                "position",
            )


def world_for(settings: SimRobotSettings) -> TableWorld:
    """The world `settings.arm` names: `ArmWorld` for the planar arm, else `SpatialArmWorld`."""
    if settings.arm == "planar2r" and not settings.urdf:
        return ArmWorld(settings)
    return SpatialArmWorld(settings)
