"""Random serial arms as URDF text, for tests and benchmarks (`random_chain_urdf`).

Apart from `urdf_arm` because no service loads one: they are what the tests and `bench.ik_urdf`
train and solve on besides the bundled arms, and `urdf_arm` stays what a user's file goes through.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np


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
