"""A user's URDF made loadable by PyBullet from anywhere (pure: XML in, XML out, no simulation).

PyBullet resolves a mesh's filename relative to the file it loads and knows nothing of
`package://`: the text it is given has every mesh resolved to an absolute path
(`urdf_files.resolve_resource`: the URDF's folder, `PINNBOT_URDF_PACKAGE_PATH`, `ROS_PACKAGE_PATH`).
A mesh that cannot be found, or is of a format PyBullet does not read, never fails the robot: that
geometry is drawn as a capsule from the link's frame to its first child joint's origin (a sphere
on a link with no child), and the caller logs one warning naming each such file.

A link without `<inertial>` gets `DEFAULT_INERTIAL` (PyBullet's own default is 1 kg with a unit
inertia tensor: on a massless tool frame such as `tool0` that is a kilogram-metre² hung on the wrist).

A link whose visual mesh file is larger than `HEAVY_VISUAL_BYTES` is drawn from its collision
geometry, where it has one: the tool camera never sees the arm, and TinyRenderer draws every
visual triangle for every image (PyBullet's Panda: ~100,000 triangles in 0.7–1 MB files, 22 ms an
image at 128×128 against 1 ms for its collision meshes, which have the same extents to 0.1 mm).
A visual that is still a heavy STL then (a CAD export whose collisions are its visuals) is drawn
from a lighter copy (`mesh_lod`); physics keeps the file's own meshes.
"""

from __future__ import annotations

import copy
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from services.kinematics.urdf_files import resolve_resource
from services.sim_robot.mesh_lod import lighter_mesh

READABLE = {".obj", ".stl", ".dae"}
"""The mesh formats PyBullet's URDF loader reads."""
PRIMITIVE_RADIUS_M = (0.01, 0.04)
DEFAULT_MASS_KG = 0.01
DEFAULT_INERTIA_KGM2 = 1e-6
"""A stand-in capsule's radius: a tenth of its length, within these bounds (m)."""
HEAVY_VISUAL_BYTES = 512 * 1024
"""A visual mesh file above this size is drawn from the link's collision geometry instead."""


def loadable_urdf(text: str, base_dir: Path | None) -> tuple[str, list[str]]:
    """(the URDF text for PyBullet, the mesh files that were replaced by primitives)."""
    robot = ET.fromstring(text)
    child_origin = _first_child_origins(robot)
    missing: list[str] = []
    for link in robot.findall("link"):
        if link.find("inertial") is None:
            _add_default_inertial(link)
        if link.find("collision") is not None and _heavy_visual(link, base_dir):
            _draw_collisions(link)
        for part in list(link.findall("visual")) + list(link.findall("collision")):
            mesh = part.find("geometry/mesh")
            if mesh is None:
                continue
            filename = mesh.get("filename", "")
            path = resolve_resource(filename, base_dir) if filename else None
            if path is not None and path.suffix.lower() in READABLE:
                mesh.set("filename", str(_drawn(path) if part.tag == "visual" else path))
                continue
            if filename not in missing:
                missing.append(filename or f"(link {link.get('name')}: a mesh without a filename)")
            _replace_with_primitive(part, child_origin.get(link.get("name"), np.zeros(3)))
    return ET.tostring(robot, encoding="unicode"), missing


def _drawn(path: Path) -> Path:
    """The mesh file the camera draws for a visual: a lighter copy of a heavy STL
    (`mesh_lod`), else the file itself (and the file itself where the copy cannot be made)."""
    if path.suffix.lower() != ".stl" or path.stat().st_size <= HEAVY_VISUAL_BYTES:
        return path
    try:
        return lighter_mesh(path)
    except (OSError, ValueError):
        return path


def _heavy_visual(link: ET.Element, base_dir: Path | None) -> bool:
    for mesh in link.findall("visual/geometry/mesh"):
        path = (
            resolve_resource(mesh.get("filename", ""), base_dir) if mesh.get("filename") else None
        )
        if path is not None and path.stat().st_size > HEAVY_VISUAL_BYTES:
            return True
    return False


def _draw_collisions(link: ET.Element) -> None:
    """Replace the link's visuals by copies of its collision elements (their colour kept)."""
    visuals = link.findall("visual")
    material = next((m for v in visuals if (m := v.find("material")) is not None), None)
    for visual in visuals:
        link.remove(visual)
    for collision in link.findall("collision"):
        visual = ET.SubElement(link, "visual")
        for part in collision:
            visual.append(copy.deepcopy(part))
        if material is not None:
            visual.append(copy.deepcopy(material))


def _first_child_origins(robot: ET.Element) -> dict[str, np.ndarray]:
    """Per link, the origin (xyz, in its frame) of the first joint that has it as parent."""
    origins: dict[str, np.ndarray] = {}
    for joint in robot.findall("joint"):
        parent = joint.find("parent")
        if parent is None or parent.get("link") in origins:
            continue
        origin = joint.find("origin")
        xyz = origin.get("xyz") if origin is not None else None
        origins[parent.get("link")] = (
            np.array([float(v) for v in xyz.split()]) if xyz else np.zeros(3)
        )
    return origins


def _replace_with_primitive(part: ET.Element, towards: np.ndarray) -> None:
    """Swap `part`'s geometry for a capsule from the link frame to `towards` (its own origin reset:
    the stand-in is placed in the link frame, not where the mesh was)."""
    length = float(np.linalg.norm(towards))
    for old in part.findall("origin") + part.findall("geometry"):
        part.remove(old)
    origin = ET.SubElement(part, "origin")
    geometry = ET.SubElement(part, "geometry")
    if length < 1e-3:
        origin.set("xyz", "0 0 0")
        ET.SubElement(geometry, "sphere", radius=f"{PRIMITIVE_RADIUS_M[1]:g}")
        return
    radius = min(max(length / 10.0, PRIMITIVE_RADIUS_M[0]), PRIMITIVE_RADIUS_M[1])
    direction = towards / length
    # The capsule lies along its frame's z: turn z onto the direction (pitch about y, then yaw about z).
    pitch = math.acos(max(-1.0, min(1.0, float(direction[2]))))
    yaw = math.atan2(float(direction[1]), float(direction[0]))
    middle = towards / 2.0
    origin.set("xyz", " ".join(f"{v:.9g}" for v in middle))
    origin.set("rpy", f"0 {pitch:.9g} {yaw:.9g}")
    # Shortened by the caps so that the capsule ends at the joint, not a radius beyond it.
    ET.SubElement(
        geometry, "capsule", radius=f"{radius:.6g}", length=f"{max(length - 2 * radius, 1e-4):.6g}"
    )


def _add_default_inertial(link: ET.Element) -> None:
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "mass", value=f"{DEFAULT_MASS_KG:g}")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    i = f"{DEFAULT_INERTIA_KGM2:g}"
    ET.SubElement(inertial, "inertia", ixx=i, ixy="0", ixz="0", iyy=i, iyz="0", izz=i)
