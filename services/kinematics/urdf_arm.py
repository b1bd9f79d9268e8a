"""Any user's URDF (or xacro) as the arm pinnbot drives: a checked serial chain and its identity.

`urdf.py` reads a chain from a file it trusts (PyBullet's bundled arms). A user's file may be a
xacro, a tree with a gripper on it, a floating base, a loop, or carry NaN in an origin; here the
whole document is checked first, and every refusal is a `UrdfError` whose message names the
offending joint, link or attribute, so the user can fix the file without reading this code.

What is kept: the chain from the single root link to the tip link (fixed joints folded, as in
`urdf.py`), every movable joint off that chain (gripper fingers, mimic joints) as a
`PassiveJoint` held at a fixed value, and the URDF text with its sha256, which names the arm on
the bus (`UrdfArm.key`): two processes that load the same text agree on the arm without
comparing files.

`chain_record` / `chain_misfit` let a model trained on one chain be checked against a robot's
description. Reading files (xacro, `package://` meshes) is `urdf_files`'s; random arms for tests
and benchmarks are `random_arm`'s. Pure: numpy and xml.etree only. Metres and radians.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.kinematics.urdf import SerialChain, chain_from_element

MOVABLE = ("revolute", "continuous", "prismatic")
KNOWN_TYPES = (*MOVABLE, "fixed", "floating", "planar")
LIMITED = ("revolute", "prismatic")  # the URDF spec requires a <limit> for these
LIMIT_ATTRIBUTES = ("lower", "upper", "velocity", "effort")
MAX_LISTED = 20  # names listed in one message before it is cut with "…"


class UrdfError(ValueError):
    """A URDF that cannot be used; the message names the offending element (joint or link
    name, attribute)."""


@dataclass(frozen=True)
class PassiveJoint:
    name: str
    kind: str  # revolute, continuous, prismatic
    hold: float  # the value it is held at: 0 clipped into its limits
    mimic: tuple[str, float, float] | None  # (joint it mimics, multiplier, offset), from <mimic>


@dataclass(frozen=True)
class UrdfArm:
    urdf: str  # the URDF XML text (after xacro), as given
    sha256: str  # hex sha256 of urdf.encode()
    chain: SerialChain  # root link -> tip, fixed joints folded
    base_dir: Path | None  # where relative mesh paths resolve; None for text from elsewhere
    passive: tuple[PassiveJoint, ...]  # movable joints off the chain, and every mimic joint

    @property
    def key(self) -> str:
        """The arm's identity on the bus."""
        return "urdf-" + self.sha256[:12]

    @property
    def root(self) -> str:
        return self.chain.root

    @property
    def tip(self) -> str:
        return self.chain.tip


# ---------------------------------------------------------------- parsing and checking


def parse_urdf_arm(
    text: str, tip: str | None = None, base_dir: Path | None = None, name: str | None = None
) -> UrdfArm:
    """The checked arm from URDF text; `tip` defaults to the tree's single leaf link."""
    robot = _parse_robot(text)
    links = _link_names(robot)
    joints = _joint_elements(robot, set(links))
    parent_joint = _parent_joints(joints)
    _refuse_cycles(links, parent_joint)
    root = _single_root(links, parent_joint)
    joint_names = {_name(j) for j in joints}
    for joint in joints:
        _check_values(joint, joint_names)
    tip = _choose_tip(links, joints, tip)
    path = _path_to(tip, parent_joint)
    _check_chain(path, root, tip)
    chain = chain_from_element(robot, tip, name or robot.get("name") or "urdf_arm")
    on_chain = set(path)
    passive = tuple(_passive(j) for j in joints if j.get("type") in MOVABLE and j not in on_chain)
    return UrdfArm(
        urdf=text,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        chain=chain,
        base_dir=base_dir,
        passive=passive,
    )


def _parse_robot(text: str) -> ET.Element:
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UrdfError(f"the URDF is not XML: {exc}") from exc
    if robot.tag != "robot":
        raise UrdfError(f"the URDF's root element is <{robot.tag}>, not <robot>")
    return robot


def _unique_names(elements: list[ET.Element], tag: str) -> list[str]:
    """The `name` of each element, in order; UrdfError for a missing or repeated one."""
    names: list[str] = []
    seen: set[str] = set()
    for index, element in enumerate(elements):
        name = element.get("name")
        if not name:
            raise UrdfError(f"{tag} #{index + 1} has no name attribute")
        if name in seen:
            raise UrdfError(f"{tag} {name!r} is defined twice")
        seen.add(name)
        names.append(name)
    return names


def _link_names(robot: ET.Element) -> list[str]:
    names = _unique_names(robot.findall("link"), "link")
    if not names:
        raise UrdfError("the URDF has no <link>")
    return names


def _joint_elements(robot: ET.Element, links: set[str]) -> list[ET.Element]:
    # Direct children only: <transmission> holds <joint name=...> elements of its own.
    joints = robot.findall("joint")
    for joint, name in zip(joints, _unique_names(joints, "joint")):
        kind = joint.get("type")
        if kind not in KNOWN_TYPES:
            raise UrdfError(
                f"joint {name!r} has unknown type {kind!r}; known: {', '.join(KNOWN_TYPES)}"
            )
        for end in ("parent", "child"):
            link = _end(joint, end)
            if link is None:
                raise UrdfError(f"joint {name!r} has no <{end} link=...>")
            if link not in links:
                raise UrdfError(f"joint {name!r}: {end} link {link!r} is not in the URDF")
    return joints


def _name(joint: ET.Element) -> str:
    return joint.get("name", "")


def _end(joint: ET.Element, end: str) -> str | None:
    element = joint.find(end)
    return element.get("link") if element is not None else None


def _linked(joint: ET.Element, end: str) -> str:
    """The `end` link of a joint `_joint_elements` has checked (it has both ends)."""
    link = _end(joint, end)
    if link is None:
        raise UrdfError(f"joint {_name(joint)!r} has no <{end} link=...>")
    return link


def _parent_joints(joints: list[ET.Element]) -> dict[str, ET.Element]:
    """Child link -> the one joint that moves it (two would close a loop)."""
    parent_joint: dict[str, ET.Element] = {}
    for joint in joints:
        child = _linked(joint, "child")
        if child in parent_joint:
            raise UrdfError(
                f"link {child!r} is the child of two joints ({_name(parent_joint[child])!r} and"
                f" {_name(joint)!r}): a kinematic loop, which a URDF tree cannot have"
            )
        parent_joint[child] = joint
    return parent_joint


def _refuse_cycles(links: list[str], parent_joint: dict[str, ET.Element]) -> None:
    reaches_root: set[str] = set()
    for start in links:
        walk: list[str] = []
        link = start
        while link in parent_joint and link not in reaches_root:
            if link in walk:
                cycle = walk[walk.index(link) :]
                raise UrdfError(f"links {', '.join(map(repr, cycle))} form a cycle of joints")
            walk.append(link)
            link = _linked(parent_joint[link], "parent")
        reaches_root.update(walk)


def _single_root(links: list[str], parent_joint: dict[str, ET.Element]) -> str:
    roots = [link for link in links if link not in parent_joint]
    if len(roots) != 1:
        raise UrdfError(
            f"the URDF has {len(roots)} root links (links that are no joint's child):"
            f" {_listing(roots)}; it must be one tree"
        )
    return roots[0]


def _check_values(joint: ET.Element, joint_names: set[str]) -> None:
    """Every number a joint carries is finite; a movable joint has a usable axis and limits."""
    name, kind = _name(joint), joint.get("type")
    origin = joint.find("origin")
    if origin is not None:
        for attribute in ("xyz", "rpy"):
            _finite(name, "origin", attribute, origin.get(attribute), 3)
    axis_element = joint.find("axis")
    if axis_element is not None:
        axis = _finite(name, "axis", "xyz", axis_element.get("xyz"), 3)
        if kind in MOVABLE and not np.any(axis):
            raise UrdfError(
                f"joint {name!r}: <axis xyz> is the zero vector; it must give a direction"
            )
    limit = joint.find("limit")
    if limit is not None:
        for attribute in LIMIT_ATTRIBUTES:
            _finite(name, "limit", attribute, limit.get(attribute), 1)
    if kind in LIMITED:
        if limit is None:
            raise UrdfError(
                f"joint {name!r} is {kind} and has no <limit>, which the URDF spec requires"
            )
        lower, upper = _limits(joint)
        if lower > upper:
            raise UrdfError(f"joint {name!r}: <limit> lower={lower} is above upper={upper}")
    mimic = joint.find("mimic")
    if mimic is not None and kind in MOVABLE:
        target = mimic.get("joint")
        if target not in joint_names:
            raise UrdfError(f"joint {name!r}: <mimic joint={target!r}> names no joint of the URDF")
        for attribute in ("multiplier", "offset"):
            _finite(name, "mimic", attribute, mimic.get(attribute), 1)


def _finite(joint: str, element: str, attribute: str, text: str | None, count: int) -> np.ndarray:
    """The numbers of one attribute; absent is zeros, as urdf.py reads it."""
    if text is None or not text.strip():
        return np.zeros(count)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        values = np.array([])
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        what = "a finite number" if count == 1 else f"{count} finite numbers"
        raise UrdfError(f"joint {joint!r}: <{element} {attribute}={text!r}> is not {what}")
    return values


def _limits(joint: ET.Element) -> tuple[float, float]:
    """(lower, upper) as urdf.py reads them: continuous, or attributes absent, is (-pi, pi)."""
    limit = joint.find("limit")
    if limit is None or joint.get("type") == "continuous":
        return -math.pi, math.pi
    return float(limit.get("lower", -math.pi)), float(limit.get("upper", math.pi))


def _choose_tip(links: list[str], joints: list[ET.Element], tip: str | None) -> str:
    if tip is not None:
        if tip not in links:
            raise UrdfError(
                f"tip: link {tip!r} is not in the URDF; links: {_listing(sorted(links))}"
            )
        return tip
    parents = {_end(joint, "parent") for joint in joints}
    leaves = [link for link in links if link not in parents]
    if len(leaves) != 1:
        raise UrdfError(
            f"the URDF is a tree with {len(leaves)} leaf links ({_listing(sorted(leaves))})"
            ' and no tip was given: name the tip link (ROBOTS="id=path.urdf:TIP", PINNBOT_SIM_TIP_LINK or --tip)'
        )
    return leaves[0]


def _path_to(tip: str, parent_joint: dict[str, ET.Element]) -> list[ET.Element]:
    """The joints from the root link to `tip`, root first."""
    path: list[ET.Element] = []
    link = tip
    while link in parent_joint:
        path.append(parent_joint[link])
        link = _linked(parent_joint[link], "parent")
    return path[::-1]


def _check_chain(path: list[ET.Element], root: str, tip: str) -> None:
    for joint in path:
        kind = joint.get("type")
        if kind in ("floating", "planar"):
            raise UrdfError(
                f"joint {_name(joint)!r} between {root!r} and {tip!r} is {kind}: pinnbot loads arms"
                " with a fixed base (make it fixed, or root the URDF after it)"
            )
        if kind in MOVABLE and joint.find("mimic") is not None:
            raise UrdfError(
                f"joint {_name(joint)!r} between {root!r} and {tip!r} mimics another joint: the"
                " chain's joints must be independent (choose a tip before it)"
            )
    if not any(joint.get("type") in MOVABLE for joint in path):
        raise UrdfError(f"no movable joint between root link {root!r} and tip link {tip!r}")


def _passive(joint: ET.Element) -> PassiveJoint:
    lower, upper = _limits(joint)
    mimic_element = joint.find("mimic")
    mimic = None
    if mimic_element is not None:
        mimic = (
            mimic_element.get("joint", ""),
            float(mimic_element.get("multiplier", 1.0)),
            float(mimic_element.get("offset", 0.0)),
        )
    return PassiveJoint(
        name=_name(joint),
        kind=joint.get("type", ""),
        hold=float(np.clip(0.0, lower, upper)),
        mimic=mimic,
    )


def _listing(names: Sequence[str]) -> str:
    shown = ", ".join(names[:MAX_LISTED])
    return shown + (", …" if len(names) > MAX_LISTED else "")


# ---------------------------------------------------------------- comparing chains


def chain_record(chain: SerialChain) -> dict:
    """A JSON-able description of the chain (names, types, axes, origins, limits)."""
    return {
        "root": chain.root,
        "tip": chain.tip,
        "joints": [
            {
                "name": joint.name,
                "type": joint.kind,
                "axis": [float(v) for v in joint.axis],
                "origin": _matrix(joint.origin),
                "lower": float(joint.lower),
                "upper": float(joint.upper),
                "velocity": _finite_or_none(joint.velocity),
                "effort": _finite_or_none(joint.effort),
            }
            for joint in chain.joints
        ],
        "tip_offset": _matrix(chain.tip_offset),
    }


def _matrix(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in m]


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None  # JSON has no Infinity


def chain_misfit(model: dict, robot: dict, tolerance: float = 1e-6) -> str | None:
    """The first difference between two `chain_record`s, or None when they fit.

    Names are not compared: a model trained on one chain drives any robot with the same one."""
    model_joints, robot_joints = model["joints"], robot["joints"]
    if len(model_joints) != len(robot_joints):
        return f"joint count: {len(model_joints)} in the model, {len(robot_joints)} on the robot"
    for index, (ours, theirs) in enumerate(zip(model_joints, robot_joints)):
        where = f"joints[{index}] ({ours['name']})"
        if ours["type"] != theirs["type"]:
            return f"{where}: type {ours['type']} in the model, {theirs['type']} on the robot"
        for field in ("axis", "origin", "lower", "upper"):
            difference = _differs(field, ours[field], theirs[field], tolerance)
            if difference:
                return f"{where}: {difference}"
    difference = _differs("tip_offset", model["tip_offset"], robot["tip_offset"], tolerance)
    return difference


def _differs(field: str, ours, theirs, tolerance: float) -> str | None:
    a, b = np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float)
    if a.shape == b.shape and np.all(np.abs(a - b) <= tolerance):
        return None
    if a.shape == (4, 4) and b.shape == (4, 4):
        # A pose: say whether the place or the turn differs, in terms a user can check.
        if np.any(np.abs(a[:3, 3] - b[:3, 3]) > tolerance):
            return f"{field} xyz {_fmt(a[:3, 3])} in the model, {_fmt(b[:3, 3])} on the robot"
        return f"{field} rotation {_fmt(a[:3, :3])} in the model, {_fmt(b[:3, :3])} on the robot"
    return f"{field} {_fmt(a)} in the model, {_fmt(b)} on the robot"


def _fmt(values: np.ndarray) -> str:
    if values.ndim == 0:
        return f"{float(values):.6g}"
    return "[" + ", ".join(_fmt(v) for v in values) + "]"
