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
description; `random_chain_urdf` makes arms for tests and benchmarks. Pure: numpy and
xml.etree only (the `xacro` package is imported when a xacro is read). Metres and radians.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np

from services.kinematics.urdf import SerialChain, chain_from_element

MOVABLE = ("revolute", "continuous", "prismatic")
KNOWN_TYPES = (*MOVABLE, "fixed", "floating", "planar")
LIMITED = ("revolute", "prismatic")  # the URDF spec requires a <limit> for these
LIMIT_ATTRIBUTES = ("lower", "upper", "velocity", "effort")
MAX_LISTED = 20  # names listed in one message before it is cut with "…"
PACKAGE_PATH_VARIABLES = ("PINNBOT_URDF_PACKAGE_PATH", "ROS_PACKAGE_PATH")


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


# ---------------------------------------------------------------- reading files


def read_urdf_text(path: str | Path, xacro_args: Mapping[str, str] | None = None) -> str:
    """The URDF text of a .urdf file, or of a xacro after processing it with `xacro_args`."""
    path = Path(path)
    if not path.is_file():
        raise UrdfError(f"no URDF file at {path}")
    text = path.read_text(encoding="utf-8")
    if not _is_xacro(path, text):
        return text
    return _run_xacro(path, xacro_args or {})


def _is_xacro(path: Path, text: str) -> bool:
    if path.suffix == ".xacro":
        return True
    # Some xacros are saved as .urdf; they declare the namespace and then use it.
    if "xmlns:xacro" not in text:
        return False
    if "${" in text or "$(" in text:
        return True
    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return False  # let parse_urdf_arm report the XML error on the text itself
    return any(_namespace(element.tag).endswith("xacro") for element in root.iter())


def _namespace(tag) -> str:
    return tag[1:].split("}", 1)[0] if isinstance(tag, str) and tag.startswith("{") else ""


def _run_xacro(path: Path, xacro_args: Mapping[str, str]) -> str:
    try:
        import xacro
    except ImportError as exc:
        raise UrdfError(f"{path} is a xacro, and the xacro package is not installed") from exc
    try:
        # Always pass mappings: xacro keeps its args in module state between calls.
        document = xacro.process_file(str(path), mappings=dict(xacro_args))
    except Exception as exc:  # xacro raises its own, XML and evaluation errors alike
        raise UrdfError(f"xacro failed on {path}: {exc}") from exc
    return document.toprettyxml(indent="  ")


def parse_xacro_args(text: str) -> dict[str, str]:
    """`"a:=1 b:=two"` or `"a=1,b=two"` -> {"a": "1", "b": "two"}."""
    args: dict[str, str] = {}
    for item in re.split(r"[,\s]+", text.strip()):
        if not item:
            continue
        separator = ":=" if ":=" in item else "="
        key, found, value = item.partition(separator)
        if not found or not re.fullmatch(r"[A-Za-z_][\w.\-/]*", key):
            raise UrdfError(f"xacro argument {item!r} is not NAME:=VALUE (or NAME=VALUE)")
        args[key] = value
    return args


def load_urdf_arm(
    path: str | Path, tip: str | None = None, xacro_args: Mapping[str, str] | None = None
) -> UrdfArm:
    """The arm of a .urdf or .xacro file; relative mesh paths resolve against its folder."""
    path = Path(path)
    text = read_urdf_text(path, xacro_args)
    return parse_urdf_arm(text, tip, base_dir=path.resolve().parent, name=_file_stem(path))


def _file_stem(path: Path) -> str:
    """The name without .urdf / .xacro: arm.urdf.xacro, arm.urdf and arm.xacro are all "arm"."""
    return path.name.removesuffix(".xacro").removesuffix(".urdf")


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


# ---------------------------------------------------------------- resources (meshes)


def resolve_resource(
    filename: str, base_dir: Path | None, package_path: Sequence[str] | None = None
) -> Path | None:
    """The file a URDF's `filename` (mesh, texture) names, or None if there is none."""
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://") :].partition("/")
        folders = _package_folders() if package_path is None else [f for f in package_path if f]
        for candidate in _package_candidates(package, rest, folders):
            if candidate.is_file():
                return candidate
        # Then as PyBullet reads it, beside the file: `package://meshes/...` in its own Panda.
        beside = Path(base_dir) / package / rest if base_dir is not None else None
        return beside if beside is not None and beside.is_file() else None
    if filename.startswith("file://"):
        path = Path(unquote(urlparse(filename).path))
    else:
        path = Path(filename)
        if not path.is_absolute():
            if base_dir is None:
                return None  # text from elsewhere: nothing to resolve a relative path against
            path = Path(base_dir) / path
    return path if path.is_file() else None


def _package_folders() -> list[str]:
    """Read now, not at import: a test or launcher may set the variables after."""
    folders: list[str] = []
    for variable in PACKAGE_PATH_VARIABLES:
        folders += [f for f in os.environ.get(variable, "").split(":") if f]
    return folders


def _package_candidates(package: str, rest: str, folders: Sequence[str]):
    for folder in map(Path, folders):
        yield folder / package / rest
        if folder.name == package:  # ROS_PACKAGE_PATH entries are often the package itself
            yield folder / rest
        # A workspace (ws/src/pkg, ws/src/repo/pkg): only folders that are ROS packages.
        for pattern in (f"*/{package}", f"*/*/{package}"):
            for found in sorted(folder.glob(pattern)):
                if (found / "package.xml").is_file():
                    yield found / rest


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


# ---------------------------------------------------------------- generated arms


def random_chain_urdf(
    rng: np.random.Generator, dof: int, *, prismatic: int = 0, name: str = "random_arm"
) -> str:
    """A random serial arm for tests and benchmarks: `dof` movable joints from "base_link"
    through "link_1".."link_<dof>" to a fixed "tool0" leaf, `prismatic` of them sliding."""
    if dof < 1 or not 0 <= prismatic <= dof:
        raise ValueError(
            f"need dof >= 1 and 0 <= prismatic <= dof, got dof={dof}, prismatic={prismatic}"
        )
    sliding = {int(i) for i in rng.choice(dof, size=prismatic, replace=False)}
    robot = ET.Element("robot", name=name)
    _add_link(robot, "base_link", rng)
    parent = "base_link"
    for index in range(dof):
        child = f"link_{index + 1}"
        _add_link(robot, child, rng)
        kind = "prismatic" if index in sliding else "revolute"
        joint = _add_joint(
            robot, f"joint_{index + 1}", kind, parent, child, *_random_origin(rng, index)
        )
        ET.SubElement(joint, "axis", xyz=_numbers(_random_axis(rng)))
        ET.SubElement(joint, "limit", _random_limits(rng, kind, index))
        parent = child
    _add_link(robot, "tool0", rng, size=0.02)
    tool_offset = np.array([0.0, 0.0, rng.uniform(0.02, 0.12)])
    _add_joint(robot, "tool0_joint", "fixed", parent, "tool0", tool_offset, np.zeros(3))
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode") + "\n"


def _add_joint(robot, name, kind, parent, child, xyz, rpy) -> ET.Element:
    joint = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    ET.SubElement(joint, "origin", xyz=_numbers(xyz), rpy=_numbers(rpy))
    return joint


def _random_origin(rng: np.random.Generator, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Where joint `index` sits in its parent link: 0.05..0.35 m on, mostly along the link's z."""
    length = rng.uniform(0.05, 0.35)
    if index == 0:
        return np.array([0.0, 0.0, length]), np.zeros(3)  # on the base's z: the arm stands on it
    direction = np.array([rng.normal(0.0, 0.3), rng.normal(0.0, 0.3), 1.0])
    # Quarter turns, as real arms alternate their axes; most links keep their frame.
    rpy = rng.choice([0.0, math.pi / 2, -math.pi / 2], size=3, p=[0.6, 0.2, 0.2])
    return length * direction / np.linalg.norm(direction), rpy


def _random_axis(rng: np.random.Generator) -> np.ndarray:
    """A unit axis near one of the link's own axes (exactly on it a third of the time)."""
    while True:
        axis = np.zeros(3)
        axis[rng.integers(3)] = rng.choice([-1.0, 1.0])
        axis += rng.normal(0.0, rng.choice([0.0, 0.1, 0.3]), 3)
        norm = np.linalg.norm(axis)
        if norm > 0.5:  # noise can all but cancel the axis; draw again rather than divide by ~0
            return axis / norm


def _random_limits(rng: np.random.Generator, kind: str, index: int) -> dict[str, str]:
    if kind == "prismatic":
        lower, upper = 0.0, rng.uniform(0.1, 0.3)
        velocity = rng.uniform(0.2, 1.0)  # m/s
    else:
        width = rng.uniform(2.0, 2 * math.pi - 0.2)
        lower = rng.uniform(-math.pi + 0.05, math.pi - 0.05 - width)  # inside (-pi, pi)
        upper = lower + width
        velocity = rng.uniform(1.0, 3.0)  # rad/s
    effort = 300.0 * 0.6**index * rng.uniform(0.5, 1.0)  # joints near the base carry the most
    return {
        "lower": _number(lower),
        "upper": _number(upper),
        "velocity": _number(velocity),
        "effort": _number(effort),
    }


def _add_link(
    robot: ET.Element, name: str, rng: np.random.Generator, size: float | None = None
) -> None:
    """A link with a cylinder or box body, the same for visual and collision, and its inertia."""
    link = ET.SubElement(robot, "link", name=name)
    mass = rng.uniform(0.3, 4.0) if size is None else 0.05
    if size is None and rng.random() < 0.5:
        radius, length = rng.uniform(0.03, 0.06), rng.uniform(0.05, 0.3)
        shape = ("cylinder", {"radius": _number(radius), "length": _number(length)})
        across = mass * (3 * radius**2 + length**2) / 12
        inertia = (across, across, mass * radius**2 / 2)
    else:
        sides = np.full(3, size) if size is not None else rng.uniform(0.04, 0.2, 3)
        shape = ("box", {"size": _numbers(sides)})
        x, y, z = sides**2
        inertia = (mass * (y + z) / 12, mass * (x + z) / 12, mass * (x + y) / 12)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_number(mass))
    ixx, iyy, izz = inertia
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_number(ixx),
        ixy="0",
        ixz="0",
        iyy=_number(iyy),
        iyz="0",
        izz=_number(izz),
    )
    for part in ("visual", "collision"):
        element = ET.SubElement(link, part)
        ET.SubElement(element, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(ET.SubElement(element, "geometry"), shape[0], shape[1])


def _number(value: float) -> str:
    return repr(float(value))  # shortest text that reads back as the same double


def _numbers(values) -> str:
    return " ".join(_number(v) for v in values)
