"""An arm's collision geometry as capsules, one rigid body per moving link (pure: XML, numpy and
the mesh files the URDF names; no simulation).

Bodies. Body 0 is the root link; body i + 1 is the child link of the chain's joint i (its frame
is that joint's frame after its motion, as `SerialChain.joint_frames` gives it). Every other link
is folded into the body it rides on: links behind fixed joints, and links behind movable joints
off the chain (a gripper's fingers) at the value sim_robot holds them at (`tool_extent`'s rule:
0 within the limits, or as they mimic). So the Panda's hand and fingers are part of `panda_link7`.

Shapes, from each `<collision>` element (visuals are not what the simulation collides):
  sphere, capsule   exactly;
  box               a capsule fitted to its 8 corners;
  cylinder          a capsule fitted to its two rims (sampled at `RIM_POINTS`, the radius grown
                    by the sampling's sagitta so the true rims are inside);
  mesh              a capsule fitted to its vertices (`tool_extent.mesh_vertices`: .obj, .stl,
                    .dae), which, being convex, contains the mesh's convex hull (what PyBullet
                    collides); or up to `MAX_CAPSULES`, the hull cut by planes, each part with
                    the hull's exact section at its cut, where that does not grow the volume;
  missing mesh      the capsule sim_robot draws in its place (`sim_robot.urdf_meshes`: from the
                    link frame to its first child joint, radius a tenth of its length within
                    [1, 4] cm; a 4 cm sphere for a link with no child).
A moving body none of whose links has collision geometry gets the same kind of stand-in from its
frame to the next joint (or the tip), so no part of the arm is left unchecked.

Hull pieces. A capsule is only a bound: a box, a cylinder or a mesh part also carries the shape
it bounds, as a hull piece — at most `HULL_POINTS` of the part's points whose convex hull, grown
by a radius (≈ `HULL_TOLERANCE_M`, more where the points run out), contains the part's hull
(`hull_piece`: greedily the point farthest from the hull so far, distances by GJK). The checker
tests the capsules first and, where two touch, their hull pieces (`collision_gjk.pieces_touch`);
this is what cut the false alarms of the capsules alone — 45 % (iiwa) and 17 % (Panda) of the
PyBullet-free configurations with five obstacles — to about 3 %.

Every fit contains its points exactly, then grows by `FIT_MARGIN_M` (Bullet's 1 mm collision
margin on the URDF shapes it loads, which its contact queries count as part of the shape; it is
added once, to the capsule and to its piece, and `CollisionModel`'s padding is 0 by default).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from services.kinematics.collision_fit import fit_along, plane_section, reduce_points
from services.kinematics.tool_extent import _held_value, _joint_motion, mesh_vertices
from services.kinematics.urdf import SerialChain, joint_link, origin_transform
from services.kinematics.urdf_files import resolve_resource

FIT_MARGIN_M = 0.001
"""Grown onto every fitted radius: Bullet's default URDF collision margin (`gUrdfDefaultCollisionMargin`)."""
RIM_POINTS = 64
"""Points per rim of a cylinder; the fit's radius grows by the chord's sagitta (0.12 % of r)."""
STAND_IN_RADIUS_M = (0.01, 0.04)
"""A stand-in capsule's radius: a tenth of its length, within these bounds (`urdf_meshes`)."""
SPLIT_GAIN = 1.0
"""Two capsules replace one only when their volumes sum to at most this fraction of its volume."""
FIT_RADII = 41
"""Radii tried per axis, from the thinnest capsule to the enclosing sphere."""
MAX_CAPSULES = 4
"""The most capsules one mesh is fitted with."""
HULL_TOLERANCE_M = 0.001
"""How far a hull piece's few vertices may leave a point of the part it stands for (its radius
grows by that much, so it still contains the part)."""
HULL_POINTS = 64
"""The most vertices a hull piece keeps (its radius grows by whatever they leave out)."""
_MOVABLE = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class Capsule:
    """The points within `radius` of the segment a–b, in its body's frame (metres), bounding
    its hull piece: the points within `hull_radius` of the convex hull of `hull` (K, 3), the
    shape the capsule stands for. No hull: the capsule is the shape itself."""

    a: np.ndarray
    b: np.ndarray
    radius: float
    hull: np.ndarray | None = field(default=None, compare=False, repr=False)
    hull_radius: float = 0.0

    def moved(self, pose: np.ndarray, grow: float = 0.0) -> Capsule:
        """The capsule (and its hull piece) carried by the 4 × 4 pose, both radii grown."""
        rotation, offset = pose[:3, :3], pose[:3, 3]
        return Capsule(
            rotation @ self.a + offset,
            rotation @ self.b + offset,
            self.radius + grow,
            None if self.hull is None else self.hull @ rotation.T + offset,
            self.hull_radius + grow,
        )

    def grown(self, by: float) -> Capsule:
        return replace(self, radius=self.radius + by, hull_radius=self.hull_radius + by)

    def piece(self) -> tuple[np.ndarray, float]:
        """The hull piece's points and radius (the segment's ends and the radius where exact)."""
        if self.hull is None:
            return np.stack([self.a, self.b]), self.radius
        return self.hull, self.hull_radius

    @property
    def volume(self) -> float:
        return capsule_volume(float(np.linalg.norm(self.b - self.a)), self.radius)


@dataclass(frozen=True)
class Body:
    """One rigid part of the arm: the links folded into it and their capsules in its frame."""

    name: str  # the moving link (or the root link, for body 0)
    links: tuple[str, ...]  # every URDF link folded into it, `name` first
    capsules: tuple[Capsule, ...]


def capsule_volume(length: float, radius: float) -> float:
    return math.pi * radius * radius * length + 4.0 / 3.0 * math.pi * radius**3


# ---------------------------------------------------------------- fitting


def _perpendicular_basis(axis: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(axis, helper)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(axis, x)])


def _fit_along(points: np.ndarray, axis: np.ndarray) -> Capsule:
    """The smallest-volume capsule along `axis` containing `points` (`collision_fit.fit_along`)."""
    fit = fit_along(points, axis, _perpendicular_basis(axis), FIT_RADII)
    return Capsule(fit[1:4].copy(), fit[4:7].copy(), float(fit[7]))


def _candidate_axes(points: np.ndarray) -> list[np.ndarray]:
    axes = [np.eye(3)[k] for k in range(3)]
    if len(points) >= 3:
        centred = points - points.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        axes += [v / np.linalg.norm(v) for v in vt]
    return axes


def fit_capsule(points: np.ndarray) -> Capsule:
    """The smallest-volume capsule found along the coordinate and principal axes that contains
    every point (N, 3) exactly."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    fits = [_fit_along(points, axis) for axis in _candidate_axes(points)]
    return min(fits, key=lambda c: c.volume)


def _split(points: np.ndarray, axis: np.ndarray, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """The points on either side of the plane axis·x = cut, each with the hull's exact section
    at the plane (`collision_fit.plane_section`): the two parts' hulls are then the two halves
    of the whole hull, and capsules containing them contain it."""
    t = points @ axis
    low, high = points[t <= cut], points[t > cut]
    basis = _perpendicular_basis(axis)
    section = plane_section(low, high, axis, cut, basis)
    rim = cut * axis + section @ basis
    return np.concatenate([low, rim]), np.concatenate([high, rim])


def _best_cut(points: np.ndarray, one: Capsule) -> tuple[np.ndarray, float, float] | None:
    """The most promising cut (axis, offset, summed volume) of the points in two, along the
    capsule's or a principal axis at a few quantiles, judged on the vertices alone (cheap; the
    chosen cut is then made exactly by `_split`)."""
    axes = _candidate_axes(points)[3:]
    length = float(np.linalg.norm(one.b - one.a))
    if length > 1e-6:
        axes.insert(0, (one.b - one.a) / length)
    best: tuple[np.ndarray, float, float] | None = None
    for axis in axes:
        t = points @ axis
        for q in (0.25, 0.4, 0.5, 0.6, 0.75):
            cut = float(np.quantile(t, q))
            low, high = points[t <= cut], points[t > cut]
            if len(low) < 4 or len(high) < 4:
                continue
            volume = fit_capsule(low).volume + fit_capsule(high).volume
            if best is None or volume < best[2]:
                best = (axis, cut, volume)
    return best


def hull_piece(points: np.ndarray) -> tuple[np.ndarray, float]:
    """A few of the points (at most `HULL_POINTS`) and a radius (about `HULL_TOLERANCE_M`) whose
    grown hull contains the hull of them all (`collision_fit.reduce_points`)."""
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    chosen, radius = reduce_points(points, HULL_TOLERANCE_M, HULL_POINTS)
    return points[chosen].copy(), float(radius)


def _with_piece(capsule: Capsule, points: np.ndarray) -> Capsule:
    hull, radius = hull_piece(points)
    return replace(capsule, hull=hull, hull_radius=radius)


def fit_capsules(points: np.ndarray, most: int = MAX_CAPSULES) -> list[Capsule]:
    """At most `most` capsules that together contain the points' convex hull: one fitted capsule,
    or the hull cut in two by a plane (each part cut again) where the parts' capsules shrink
    the volume enough (`SPLIT_GAIN`). Each carries its part's hull piece (`hull_piece`)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    one = fit_capsule(points)
    if most < 2 or len(points) < 8:
        return [_with_piece(one, points)]
    cut = _best_cut(points, one)
    if cut is None or cut[2] > SPLIT_GAIN * one.volume:
        return [_with_piece(one, points)]
    parts = [(fit_capsule(p), p) for p in _split(points, cut[0], cut[1])]
    if parts[0][0].volume + parts[1][0].volume > SPLIT_GAIN * one.volume:
        return [_with_piece(one, points)]  # the exact section made the parts fatter
    (_, first), (_, second) = sorted(parts, key=lambda part: -part[0].volume)
    out = fit_capsules(first, most - 1)
    return out + fit_capsules(second, most - len(out))


def contains(capsule: Capsule, points: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """(N,) bool: the points within the capsule (its radius grown by `tolerance`)."""
    d = capsule.b - capsule.a
    dd = float(d @ d)
    t = np.clip((points - capsule.a) @ d / dd, 0.0, 1.0) if dd > 0 else np.zeros(len(points))
    nearest = capsule.a + t[:, None] * d
    return np.linalg.norm(points - nearest, axis=1) <= capsule.radius + tolerance


def _box_corners(half: np.ndarray) -> np.ndarray:
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return signs * half


def stand_in(towards: np.ndarray) -> Capsule:
    """sim_robot's stand-in for a missing mesh (`urdf_meshes`): a capsule from the frame's origin
    to `towards` ending at it, or a sphere where `towards` is under a millimetre away."""
    length = float(np.linalg.norm(towards))
    if length < 1e-3:
        return Capsule(np.zeros(3), np.zeros(3), STAND_IN_RADIUS_M[1])
    radius = min(max(length / 10.0, STAND_IN_RADIUS_M[0]), STAND_IN_RADIUS_M[1])
    # urdf_meshes shortens the segment by the caps, so the capsule's ends are the two points.
    direction = towards / length
    inner = max(length - 2 * radius, 1e-4) / 2
    middle = towards / 2
    return Capsule(middle - inner * direction, middle + inner * direction, radius)


def _element_capsules(
    shape: ET.Element, base_dir: Path | None, towards: np.ndarray
) -> tuple[list[Capsule], bool]:
    """Capsules of one `<geometry>` child in the element's own frame (no margin yet), and True
    where they are the stand-in for a missing mesh (placed in the link frame, not the element's)."""
    radius = float(shape.get("radius", 0.0))
    if shape.tag == "sphere":
        return [Capsule(np.zeros(3), np.zeros(3), radius)], False
    if shape.tag == "capsule":  # along z, `length` between the caps' centres
        half = float(shape.get("length", 0.0)) / 2
        return [Capsule(np.array([0.0, 0.0, -half]), np.array([0.0, 0.0, half]), radius)], False
    if shape.tag == "box":
        size = np.array([float(v) for v in shape.get("size", "0 0 0").split()])
        corners = _box_corners(size / 2)
        return [replace(fit_capsule(corners), hull=corners)], False
    if shape.tag == "cylinder":
        half = float(shape.get("length", 0.0)) / 2
        angles = np.linspace(0.0, 2 * math.pi, RIM_POINTS, endpoint=False)
        ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
        rims = np.concatenate(
            [np.column_stack([ring, np.full(RIM_POINTS, z)]) for z in (-half, half)]
        )
        sagitta = radius * (1 - math.cos(math.pi / RIM_POINTS))
        return [_with_piece(fit_capsule(rims), rims).grown(sagitta)], False
    if shape.tag == "mesh":
        filename = shape.get("filename", "")
        path = resolve_resource(filename, base_dir) if filename else None
        vertices = mesh_vertices(path) if path is not None else None
        if vertices is not None and len(vertices) > 0:
            scale = np.array([float(v) for v in shape.get("scale", "1 1 1").split()])
            # An STL repeats each vertex once per triangle: fit each point once.
            return fit_capsules(np.unique(vertices * scale, axis=0)), False
        return [stand_in(towards)], True
    return [], False


def _link_capsules(link: ET.Element, base_dir: Path | None, towards: np.ndarray) -> list[Capsule]:
    """Every collision element of a link as capsules in the link frame, margin included."""
    capsules = []
    for part in link.findall("collision"):
        geometry = part.find("geometry")
        if geometry is None or len(geometry) == 0:
            continue
        shape = geometry[0]
        found, in_link_frame = _element_capsules(shape, base_dir, towards)
        # sim_robot resets a stand-in's origin: it is drawn in the link frame, not the mesh's.
        pose = np.eye(4) if in_link_frame else origin_transform(part)
        capsules += [c.moved(pose, FIT_MARGIN_M) for c in found]
    return capsules


def _first_child_origins(robot: ET.Element) -> dict[str, np.ndarray]:
    """Per link, the origin (xyz, in its frame) of the first joint that has it as parent."""
    origins: dict[str, np.ndarray] = {}
    for joint in robot.findall("joint"):
        parent = joint_link(joint, "parent")
        if parent not in origins:
            origins[parent] = origin_transform(joint)[:3, 3]
    return origins


def arm_bodies(urdf: str, chain: SerialChain, base_dir: Path | None) -> list[Body]:
    """The chain's bodies (root, then each joint's child link) with their capsules (see the module
    docstring), from the URDF text the chain was read from."""
    robot = ET.fromstring(urdf)
    joints = robot.findall("joint")
    by_name = {j.get("name", ""): j for j in joints}
    links = {link.get("name"): link for link in robot.findall("link")}
    chain_index = {j.name: i for i, j in enumerate(chain.joints)}
    children: dict[str, list[ET.Element]] = {}
    for joint in joints:
        children.setdefault(joint_link(joint, "parent"), []).append(joint)
    towards = _first_child_origins(robot)

    # Walk the tree from the root: every link gets its body and its pose in that body's frame.
    n = chain.dof
    members: list[list[tuple[str, np.ndarray]]] = [[] for _ in range(n + 1)]
    stack: list[tuple[str, int, np.ndarray]] = [(chain.root, 0, np.eye(4))]
    while stack:
        name, body, pose = stack.pop()
        members[body].append((name, pose))
        for joint in children.get(name, []):
            child = joint_link(joint, "child")
            if joint.get("name", "") in chain_index:
                stack.append((child, chain_index[joint.get("name", "")] + 1, np.eye(4)))
            elif joint.get("type") == "fixed":
                stack.append((child, body, pose @ origin_transform(joint)))
            elif joint.get("type") in _MOVABLE:
                held = _joint_motion(joint, _held_value(joint, by_name))
                stack.append((child, body, pose @ origin_transform(joint) @ held))
            # floating and planar joints off the chain carry nothing we can place

    bodies = []
    for index, group in enumerate(members):
        name = chain.root if index == 0 else _child_of(by_name[chain.joints[index - 1].name])
        ordered = sorted(group, key=lambda m: m[0] != name)
        capsules: list[Capsule] = []
        for link_name, pose in ordered:
            link = links.get(link_name)
            if link is None:
                continue
            found = _link_capsules(link, base_dir, towards.get(link_name, np.zeros(3)))
            capsules += [c.moved(pose) for c in found]
        if not capsules and index > 0:  # a moving body with nothing to collide: the stand-in
            nxt = chain.joints[index].origin if index < n else chain.tip_offset
            capsules.append(stand_in(nxt[:3, 3]))
        bodies.append(Body(name, tuple(m[0] for m in ordered), tuple(capsules)))
    return bodies


def _child_of(joint: ET.Element) -> str:
    return joint_link(joint, "child")
