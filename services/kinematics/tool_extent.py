"""How far what an arm carries reaches beyond its tip frame, along the tool axis (pure: XML, numpy
and the mesh files the URDF names; no simulation).

The tool camera sits on the tool axis (the tip's z) `camera_offset(...)` beyond the tip frame,
looking along it (`arms.camera_mount`). Nothing the arm carries may lie in front of the camera's
image plane, or the camera would see its own tool. So the default offset is the farthest point,
along tip z, of everything rigidly attached to the tip — the tip link, the links joined to it by
fixed joints (on either side: a UR's `tool0` is a frame on `wrist_3_link`), and the links hung on
those by joints off the chain (a gripper's fingers, at the value they are held at) — plus
`CLEARANCE_M`.

Every geometry of those links counts, visual and collision: boxes, cylinders, spheres, capsules
by their bounding boxes, meshes by their vertices (`.obj`, `.stl` binary or ASCII, `.dae` by its
position arrays and unit; `scale` applied). A mesh that cannot be found or read counts as the
capsule sim_robot draws in its place (from the link frame to its first child joint, radius at most
`STAND_IN_RADIUS_M`).
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from services.kinematics.urdf import joint_link, origin_transform
from services.kinematics.urdf_files import resolve_resource

CLEARANCE_M = 0.02
"""Eye beyond the farthest carried point: the render's 1 cm near plane, and 1 cm to spare."""
STAND_IN_RADIUS_M = 0.04
"""The largest radius of the capsule that replaces a missing mesh (`sim_robot.urdf_meshes`)."""
_MOVABLE = ("revolute", "continuous", "prismatic")


def camera_offset(urdf: str, tip: str, base_dir: Path | None) -> float:
    """The default distance (m) of the tool camera beyond the tip frame along its z axis."""
    return max(0.0, carried_extent(urdf, tip, base_dir)) + CLEARANCE_M


def carried_extent(urdf: str, tip: str, base_dir: Path | None) -> float:
    """The largest tip-frame z (m) of any geometry rigidly carried by the tip (-inf for none)."""
    robot = ET.fromstring(urdf)
    links = {link.get("name"): link for link in robot.findall("link")}
    top = -math.inf
    for name, link_in_tip in _carried_links(robot, tip).items():
        link = links.get(name)
        if link is None:
            continue
        for points in _geometry_points(link, robot, base_dir):
            z = (link_in_tip[:3, :3] @ points.T)[2] + link_in_tip[2, 3]
            top = max(top, float(np.max(z)))
    return top


def _joint_motion(joint: ET.Element, value: float) -> np.ndarray:
    """The joint's own motion at `value` (rad or m) about or along its axis, in its frame."""
    axis_element = joint.find("axis")
    axis_text = axis_element.get("xyz", "1 0 0") if axis_element is not None else "1 0 0"
    axis = np.array([float(v) for v in axis_text.split()])
    axis = axis / np.linalg.norm(axis)
    motion = np.eye(4)
    if joint.get("type") == "prismatic":
        motion[:3, 3] = axis * value
    else:
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        motion[:3, :3] = np.eye(3) + math.sin(value) * k + (1 - math.cos(value)) * (k @ k)
    return motion


def _limits_hold(joint: ET.Element) -> float:
    """0 clipped into the joint's limits (a continuous joint has none)."""
    limit = joint.find("limit")
    if joint.get("type") == "continuous" or limit is None:
        return 0.0
    return float(np.clip(0.0, float(limit.get("lower", 0.0)), float(limit.get("upper", 0.0))))


def _held_value(joint: ET.Element, joints: dict[str, ET.Element]) -> float:
    """The value a joint off the chain is held at, as sim_robot holds it: 0 within its limits, or
    as it mimics another joint held so (a joint of the chain counts as 0)."""
    mimic = joint.find("mimic")
    if mimic is None:
        return _limits_hold(joint)
    other = joints.get(mimic.get("joint", ""))
    held = _limits_hold(other) if other is not None and other.find("mimic") is None else 0.0
    return float(mimic.get("multiplier", 1.0)) * held + float(mimic.get("offset", 0.0))


def _carried_links(robot: ET.Element, tip: str) -> dict[str, np.ndarray]:
    """Every link rigidly carried by the tip, with its frame in the tip frame (4×4)."""
    joints = robot.findall("joint")  # a checked URDF (`urdf_arm.parse_urdf_arm`): both ends named
    by_name = {j.get("name", ""): j for j in joints}
    parent_joint = {joint_link(j, "child"): j for j in joints}
    # Up from the tip through fixed joints: the links the tip frame is itself fixed to.
    carried = {tip: np.eye(4)}
    link, link_in_tip = tip, np.eye(4)
    while (joint := parent_joint.get(link)) is not None and joint.get("type") == "fixed":
        link_in_tip = link_in_tip @ np.linalg.inv(origin_transform(joint))
        link = joint_link(joint, "parent")
        carried[link] = link_in_tip
    # Down from every carried link: fixed children, and children off the chain at their hold.
    # The chain itself never continues below the tip, so every child of a carried link is carried.
    frontier = list(carried)
    while frontier:
        parent = frontier.pop()
        for joint in joints:
            if joint_link(joint, "parent") != parent:
                continue
            child = joint_link(joint, "child")
            if child in carried:
                continue
            child_in_parent = origin_transform(joint)
            if joint.get("type") in _MOVABLE:
                child_in_parent = child_in_parent @ _joint_motion(
                    joint, _held_value(joint, by_name)
                )
            elif joint.get("type") != "fixed":
                continue
            carried[child] = carried[parent] @ child_in_parent
            frontier.append(child)
    return carried


def _geometry_points(link: ET.Element, robot: ET.Element, base_dir: Path | None):
    """Per visual and collision element of `link`, points (N, 3) in the link frame bounding it."""
    for part in link.findall("visual") + link.findall("collision"):
        geometry = part.find("geometry")
        if geometry is None or len(geometry) == 0:
            continue
        shape = geometry[0]
        local = _shape_points(shape, base_dir)
        if local is None:  # drawn as a stand-in capsule, in the link frame (its origin reset)
            yield _stand_in_points(link, robot)
            continue
        pose = origin_transform(part)
        yield local @ pose[:3, :3].T + pose[:3, 3]


def _box(half: np.ndarray) -> np.ndarray:
    signs = np.array(
        [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float
    )
    return signs * half


def _shape_points(shape: ET.Element, base_dir: Path | None) -> np.ndarray | None:
    """Bounding points of one geometry in its own frame; None for a mesh that cannot be read."""
    if shape.tag == "box":
        return _box(np.array([float(v) for v in shape.get("size", "0 0 0").split()]) / 2)
    radius = float(shape.get("radius", 0.0))
    if shape.tag == "sphere":
        return _box(np.full(3, radius))
    if shape.tag in ("cylinder", "capsule"):
        half = float(shape.get("length", 0.0)) / 2 + (radius if shape.tag == "capsule" else 0.0)
        return _box(np.array([radius, radius, half]))
    if shape.tag != "mesh":
        return None
    filename = shape.get("filename", "")
    path = resolve_resource(filename, base_dir) if filename else None
    vertices = mesh_vertices(path) if path is not None else None
    if vertices is None or len(vertices) == 0:
        return None
    scale = np.array([float(v) for v in shape.get("scale", "1 1 1").split()])
    return vertices * scale


def _stand_in_points(link: ET.Element, robot: ET.Element) -> np.ndarray:
    """The bounding points of the capsule sim_robot draws for a missing mesh (`urdf_meshes`)."""
    towards = np.zeros(3)
    for joint in robot.findall("joint"):
        parent = joint.find("parent")
        if parent is not None and parent.get("link") == link.get("name"):
            origin = joint.find("origin")
            towards = np.array(
                [
                    float(v)
                    for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()
                ]
            )
            break
    return np.concatenate(
        [_box(np.full(3, STAND_IN_RADIUS_M)), _box(np.full(3, STAND_IN_RADIUS_M)) + towards]
    )


def mesh_vertices(path: Path) -> np.ndarray | None:
    """The vertices (N, 3) of an `.obj`, `.stl` or `.dae` file, in its units scaled to metres
    where the file says (`.dae`'s `<unit meter>`); None where the file cannot be read."""
    try:
        suffix = path.suffix.lower()
        if suffix == ".obj":
            return _obj_vertices(path.read_text(errors="replace"))
        if suffix == ".stl":
            return _stl_vertices(path.read_bytes())
        if suffix == ".dae":
            return _dae_vertices(path.read_bytes())
    except (OSError, ValueError, struct.error, ET.ParseError):
        return None
    return None


def _obj_vertices(text: str) -> np.ndarray:
    rows = [line.split()[1:4] for line in text.splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=float).reshape(-1, 3)


def _stl_vertices(data: bytes) -> np.ndarray:
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * count == len(data):  # binary: 12 floats and 2 bytes per triangle
            rows = np.frombuffer(data, dtype=np.uint8, offset=84).reshape(count, 50)
            floats = np.ascontiguousarray(rows[:, 12:48]).view("<f4").reshape(count * 3, 3)
            return floats.astype(float)
    words = data.decode(errors="replace").split()
    values = [words[i + 1 : i + 4] for i, w in enumerate(words) if w == "vertex"]
    return np.array(values, dtype=float).reshape(-1, 3)


def _dae_vertices(data: bytes) -> np.ndarray:
    """Collada: the float arrays its `<vertices>` name as POSITION, times `<unit meter>` (node
    transforms are not applied: the extent is then that of the meshes as authored)."""
    root = ET.fromstring(data)
    ns = root.tag.partition("}")[0] + "}" if root.tag.startswith("{") else ""
    unit = root.find(f"{ns}asset/{ns}unit")
    meter = float(unit.get("meter", 1.0)) if unit is not None else 1.0
    sources = {s.get("id"): s for s in root.iter(f"{ns}source")}
    chunks = []
    for vertices in root.iter(f"{ns}vertices"):
        for put in vertices.findall(f"{ns}input"):
            if put.get("semantic") != "POSITION":
                continue
            source = sources.get(put.get("source", "").lstrip("#"))
            array = source.find(f"{ns}float_array") if source is not None else None
            if array is not None and array.text:
                chunks.append(np.array(array.text.split(), dtype=float).reshape(-1, 3))
    return np.concatenate(chunks) * meter if chunks else np.zeros((0, 3))
