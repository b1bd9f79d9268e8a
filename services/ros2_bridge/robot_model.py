"""The robot as ROS sees it, from its `RobotDescription` (pure: no zenoh).

`urdf_of(description)` is the text `robot_description` carries: a user's arm's URDF as sim_robot
loaded it (the description carries it), a bundled arm's file from PyBullet's data package (every
process has it), and for the planar 2R the URDF sim_robot builds from the same geometry
(`services.sim_robot.arm.arm_urdf`: link lengths, joint limits and camera height from the
description; the tool length and the effort/velocity limits, which the description does not
carry, are that module's defaults).

`LinkTree` is the URDF's whole link tree (every joint, not only the IK chain), the way
robot_state_publisher reads it: each movable joint gives a parent → child transform on `/tf` from
its origin and its value, each fixed joint one on `/tf_static`. A movable joint the joint state
does not name (a gripper's finger, the planar arm's tool slide) is where sim_robot holds it: as
it mimics, else at 0 clipped into its limits. Floating and planar joints stay at their origin.

Frame names are the URDF's link names with robot_state_publisher's `frame_prefix` in front: none
when the bridge shows one robot, `<robot>/` when it shows several (tf frames share one global
`/tf`, so two arms with a `base_link` each need it). The tree hangs from `world` (no prefix) at
the robot's base position, so that several robots share one fixed frame.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from services.common.messages import RobotDescription
from services.kinematics import arms
from services.kinematics.rotations import matrix_quaternion, quaternion_matrix
from services.kinematics.urdf import BUNDLED, bundled_urdf_path, origin_transform

WORLD = "world"
MOVABLE = ("revolute", "continuous", "prismatic")

Quaternion = tuple[float, float, float, float]  # x, y, z, w
Vector = tuple[float, float, float]


@dataclass(frozen=True)
class Transform:
    """One parent → child transform: the child frame's origin and orientation in the parent's."""

    parent: str
    child: str
    translation: Vector
    rotation: Quaternion

    def matrix(self) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = quaternion_matrix(self.rotation)
        t[:3, 3] = self.translation
        return t


@dataclass(frozen=True)
class TreeJoint:
    name: str
    kind: str
    parent: str
    child: str
    translation: Vector  # of the origin
    rotation: Quaternion  # of the origin
    origin_matrix: tuple[tuple[float, ...], ...]  # 3×3 rotation of the origin (prismatic motion)
    axis: Vector
    hold: float  # the value when the joint state does not name it
    mimic: tuple[str, float, float] | None  # (joint, multiplier, offset)
    limits: tuple[float, float, float] = (-math.inf, math.inf, 0.0)
    """lower, upper, velocity (URDF `<limit>`; ±inf, 0 when not limited)."""


@dataclass(frozen=True)
class LinkTree:
    name: str
    root: str
    joints: tuple[TreeJoint, ...]  # parents before children

    @classmethod
    def from_urdf(cls, text: str) -> LinkTree:
        """The tree of a URDF's text; ValueError for one that is not a tree of links."""
        try:
            robot = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ValueError(f"robot_description: not XML ({exc})") from None
        if robot.tag != "robot":
            raise ValueError(f"robot_description: root element <{robot.tag}>, not <robot>")
        links = [link.get("name", "") for link in robot.findall("link")]
        by_parent: dict[str, list[TreeJoint]] = {}
        children: set[str] = set()
        for element in robot.findall("joint"):
            joint = _tree_joint(element)
            if joint.child in children:
                raise ValueError(f"robot_description: link {joint.child!r} has two parent joints")
            children.add(joint.child)
            by_parent.setdefault(joint.parent, []).append(joint)
        roots = [link for link in links if link not in children]
        if len(roots) != 1:
            raise ValueError(f"robot_description: {len(roots)} root links ({roots[:5]}), need one")
        ordered: list[TreeJoint] = []
        todo = [roots[0]]
        while todo:
            for joint in by_parent.get(todo.pop(), []):
                ordered.append(joint)
                todo.append(joint.child)
        return cls(robot.get("name", ""), roots[0], tuple(ordered))

    @property
    def movable(self) -> tuple[TreeJoint, ...]:
        return tuple(j for j in self.joints if j.kind != "fixed")

    @property
    def fixed(self) -> tuple[TreeJoint, ...]:
        return tuple(j for j in self.joints if j.kind == "fixed")

    def transforms(self, positions: Mapping[str, float], prefix: str = "") -> list[Transform]:
        """`/tf`: every movable joint's parent → child transform at `positions` (by joint name)."""
        out = []
        for joint in self.movable:
            value = positions.get(joint.name)
            if value is None:
                value = joint.hold
                if joint.mimic is not None and joint.mimic[0] in positions:
                    value = joint.mimic[1] * positions[joint.mimic[0]] + joint.mimic[2]
            out.append(_moved(joint, float(value), prefix))
        return out

    def static_transforms(self, prefix: str = "") -> list[Transform]:
        """`/tf_static`: every fixed joint's parent → child transform."""
        return [
            Transform(prefix + j.parent, prefix + j.child, j.translation, j.rotation)
            for j in self.fixed
        ]


def _tree_joint(element: ET.Element) -> TreeJoint:
    name = element.get("name", "")
    kind = element.get("type", "")
    parent, child = element.find("parent"), element.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise ValueError(f"robot_description: joint {name!r} lacks its parent or child link")
    try:
        origin = origin_transform(element)
    except ValueError as exc:
        raise ValueError(f"robot_description: joint {name!r}: {exc}") from None
    axis_element = element.find("axis")
    axis = np.array([1.0, 0.0, 0.0])
    if axis_element is not None and axis_element.get("xyz"):
        axis = np.array([float(v) for v in axis_element.get("xyz").split()])
    norm = float(np.linalg.norm(axis)) if len(axis) == 3 else 0.0
    if kind in MOVABLE and not (math.isfinite(norm) and norm > 0):
        raise ValueError(f"robot_description: joint {name!r} has no usable axis")
    axis = axis / norm if norm > 0 else np.array([1.0, 0.0, 0.0])  # a fixed joint's is unused
    limit = element.find("limit")
    lower = float(limit.get("lower", 0.0)) if limit is not None else 0.0
    upper = float(limit.get("upper", 0.0)) if limit is not None else 0.0
    velocity = float(limit.get("velocity", 0.0)) if limit is not None else 0.0
    bounded = kind in ("revolute", "prismatic") and limit is not None and lower <= upper
    limits = (lower, upper, velocity) if bounded else (-math.inf, math.inf, velocity)
    hold = (
        min(max(0.0, lower), upper) if kind in ("revolute", "prismatic") and lower <= upper else 0.0
    )
    mimic_element = element.find("mimic")
    mimic = None
    if mimic_element is not None and mimic_element.get("joint"):
        mimic = (
            mimic_element.get("joint", ""),
            float(mimic_element.get("multiplier", 1.0)),
            float(mimic_element.get("offset", 0.0)),
        )
    return TreeJoint(
        name=name,
        kind=kind,
        parent=parent.get("link"),
        child=child.get("link"),
        translation=tuple(float(v) for v in origin[:3, 3]),
        rotation=tuple(matrix_quaternion(origin[:3, :3])),
        origin_matrix=tuple(tuple(float(v) for v in row) for row in origin[:3, :3]),
        axis=tuple(float(v) for v in axis),
        hold=hold,
        mimic=mimic,
        limits=limits,
    )


def _moved(joint: TreeJoint, value: float, prefix: str) -> Transform:
    parent, child = prefix + joint.parent, prefix + joint.child
    ax, ay, az = joint.axis
    if joint.kind in ("revolute", "continuous"):
        s, c = math.sin(value / 2.0), math.cos(value / 2.0)
        rotation = _multiply(joint.rotation, (ax * s, ay * s, az * s, c))
        return Transform(parent, child, joint.translation, rotation)
    if joint.kind == "prismatic":
        r = joint.origin_matrix
        tx, ty, tz = joint.translation
        shift = [value * (r[i][0] * ax + r[i][1] * ay + r[i][2] * az) for i in range(3)]
        return Transform(
            parent, child, (tx + shift[0], ty + shift[1], tz + shift[2]), joint.rotation
        )
    return Transform(parent, child, joint.translation, joint.rotation)  # floating, planar


def _multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def compose(transforms: list[Transform], root: str, frame: str) -> np.ndarray:
    """The pose of `frame` in `root` (4×4) through a list of parent → child transforms, as a tf
    listener composes them; KeyError when `frame` does not hang from `root`."""
    by_child = {t.child: t for t in transforms}
    pose = np.eye(4)
    while frame != root:
        step = by_child[frame]
        pose = step.matrix() @ pose
        frame = step.parent
    return pose


# ---------------------------------------------------------------- from the robot description


def planar_geometry(description: RobotDescription):
    """sim_robot's planar arm geometry as far as the description tells it."""
    from services.kinematics.planar2r import Planar2R
    from services.sim_robot.arm import ArmGeometry

    l1, l2 = description.link_lengths
    limits = tuple(tuple(float(v) for v in lim) for lim in description.joint_limits)
    camera_height = description.camera.depth if description.camera is not None else 0.3
    return ArmGeometry(arm=Planar2R(l1, l2, limits), camera_height=camera_height)


def planar_urdf(description: RobotDescription) -> str:
    """The planar 2R arm's URDF, as sim_robot builds it from the same geometry."""
    from services.sim_robot.arm import arm_urdf

    return arm_urdf(planar_geometry(description))


def urdf_of(description: RobotDescription) -> str | None:
    """The URDF text `robot_description` carries for a described robot (None: none known)."""
    if description.urdf:
        return description.urdf
    if description.arm in BUNDLED:
        return bundled_urdf_path(description.arm).read_text()
    if arms.is_planar(description.arm) and len(description.link_lengths) == 2:
        return planar_urdf(description)
    return None


def base_in_world(description: RobotDescription) -> Transform:
    """`world` → the URDF's root link, where sim_robot loads the robot (the planar arm's base is
    at its link plane, above the camera: `ArmGeometry.link_plane_height`). The child is the
    unprefixed root name; the caller prefixes it."""
    x, y, z = (float(v) for v in description.base_position)
    if arms.is_planar(description.arm) and len(description.link_lengths) == 2:
        z += planar_geometry(description).link_plane_height
    return Transform(WORLD, "", (x, y, z), (0.0, 0.0, 0.0, 1.0))


def frame_prefix(robot: str, several: bool) -> str:
    """robot_state_publisher's `frame_prefix`: none for the one robot, `<robot>/` for several."""
    return f"{robot}/" if several else ""


@dataclass(frozen=True)
class RobotModel:
    """What the bridge publishes for one described robot."""

    robot: str
    urdf: str
    tree: LinkTree
    prefix: str
    base: Transform  # world → prefixed root
    joint_names: tuple[str, ...] = ()
    """The IK chain's joints, as the description (and the joint states) name them."""
    tip: str = ""
    """The IK's end-effector link (unprefixed): the description's `tip_link`; for the planar
    arm the tool (its point is the one the planar IK places)."""

    @classmethod
    def of(cls, description: RobotDescription, several: bool) -> RobotModel | None:
        text = urdf_of(description)
        if text is None:
            return None
        tree = LinkTree.from_urdf(text)
        prefix = frame_prefix(description.robot, several)
        base = base_in_world(description)
        base = Transform(base.parent, prefix + tree.root, base.translation, base.rotation)
        names = tuple(description.joint_names)
        return cls(description.robot, text, tree, prefix, base, names, _tip(tree, description))

    @property
    def movable_names(self) -> frozenset[str]:
        return frozenset(j.name for j in self.tree.movable)

    @property
    def root(self) -> str:
        """The root link's frame (prefixed)."""
        return self.prefix + self.tree.root

    def chain_joints(self) -> list[TreeJoint]:
        """The IK chain's joints, in `joint_names` order (those the URDF has)."""
        by_name = {j.name: j for j in self.tree.joints}
        return [by_name[n] for n in self.joint_names if n in by_name]

    def static_transforms(self) -> list[Transform]:
        own = self.tree.static_transforms(self.prefix)
        if self.base.child == WORLD:  # the URDF's root is `world` itself
            return own
        return [self.base, *own]

    def transforms(self, names: list[str], positions: list[float]) -> list[Transform]:
        return self.tree.transforms(dict(zip(names, positions)), self.prefix)


def _tip(tree: LinkTree, description: RobotDescription) -> str:
    if description.tip_link:
        return description.tip_link
    by_name = {j.name: j for j in tree.joints}
    last = by_name.get(description.joint_names[-1]) if description.joint_names else None
    if last is None:
        return ""
    if arms.is_planar(description.arm):  # the tool slide's child: the planar IK's point
        after = [j for j in tree.joints if j.parent == last.child]
        if after:
            return after[0].child
    return last.child
