"""The camera on a spatial arm's tool: where it is for joints q, and what table point a pixel sees.

Camera frame convention (the planar arm's, `services.perception.camera_model`): the camera looks
down its own −z axis; its x axis shows as up in the image, its y axis as left. A camera looking
straight down at the table therefore has its z axis along world +z.

The camera sits on the tool axis (the tip link's z axis, which points out of the flange), just
beyond everything the arm carries (`tool_extent.camera_offset`), looking along that axis:

    camera z = −tip z,   camera x = tip x (turned by a roll about the tool axis, if one is set),
    camera y = z × x,     eye = tip · (0, 0, offset)

So with the tool pointing straight down the camera looks straight down, and every part of the arm
lies behind the camera's image plane: nothing of the arm can occlude its view of the table.

Pure numpy; the robot base is at the world origin (as `services.sim_robot` loads it).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from services.kinematics import arms
from services.kinematics.rotations import rotation_about
from services.kinematics.urdf import SerialChain

_PARALLEL_EPS = 1e-12
"""A ray whose downward component is below this (per unit length) never meets the table."""


def arm_chain(arm: str) -> SerialChain:
    """The chain of a spatial arm (`arms.get`: a bundled arm by name, a URDF arm once registered)."""
    return arms.get(arm).chain


def camera_pose(arm: str, q) -> tuple[np.ndarray, np.ndarray]:
    """(eye (3,), rotation (3, 3) whose columns are the camera's x, y, z axes), world frame, at joints q."""
    model = arms.get(arm)
    chain = model.chain
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.size != chain.dof:
        raise ValueError(f"q: {arm} has {chain.dof} joints, got {q.size} values")
    if not np.all(np.isfinite(q)):
        raise ValueError("q: joint values must be finite")
    pose = chain.fk(q) @ model.camera_in_tip
    return pose[:3, 3].copy(), pose[:3, :3].copy()


def _checked_pose(eye, rotation) -> tuple[np.ndarray, np.ndarray]:
    eye = np.asarray(eye, dtype=float)
    rotation = np.asarray(rotation, dtype=float)
    if eye.shape != (3,) or not np.all(np.isfinite(eye)):
        raise ValueError(f"eye: expected 3 finite numbers, got {eye.tolist()}")
    if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
        raise ValueError(f"rotation: expected a finite 3×3 matrix, got shape {rotation.shape}")
    return eye, rotation


def _ray_to_table(eye: np.ndarray, direction: np.ndarray, table_z: float, what: str) -> float:
    """The ray parameter t ≥ 0 where eye + t·direction meets z = table_z; ValueError when it does not."""
    if not math.isfinite(table_z):
        raise ValueError("table_z: must be finite")
    if eye[2] <= table_z:
        raise ValueError(f"eye: at z = {eye[2]:.4g} m, not above the table (z = {table_z:g} m)")
    down = -float(direction[2])
    if down <= _PARALLEL_EPS * float(np.linalg.norm(direction)):
        raise ValueError(
            f"{what} does not point down at the table (its z component is {direction[2]:.3g})"
        )
    return (float(eye[2]) - table_z) / down


def table_point(eye, rotation, point_cam, depth: float, table_z: float = 0.0) -> np.ndarray:
    """World (3,) of the table point seen at camera-frame (x, y) back-projected at `depth`: the
    viewing ray through camera-frame (x, y, −depth), met with the plane z = table_z. For a camera
    looking straight down from `depth` above the table this is eye + R·(x, y, −depth)."""
    eye, rotation = _checked_pose(eye, rotation)
    xy = np.asarray(point_cam, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(
            f"point_cam: expected camera-frame (x, y), 2 finite numbers, got {xy.tolist()}"
        )
    if not (math.isfinite(depth) and depth > 0):
        raise ValueError(f"depth: must be finite and > 0, got {depth!r}")
    direction = rotation @ np.array([xy[0], xy[1], -depth])
    t = _ray_to_table(eye, direction, table_z, "point_cam: the viewing ray")
    point = eye + t * direction
    point[2] = table_z  # exactly on the plane, not 1e-17 off it
    return point


def camera_depth(eye, rotation, table_z: float = 0.0) -> float:
    """Distance from the eye to the table plane along the optical axis (the camera's −z): the
    `depth` of the image intrinsics. ValueError when the camera does not look at the table."""
    eye, rotation = _checked_pose(eye, rotation)
    return _ray_to_table(eye, -rotation[:, 2], table_z, "rotation: the optical axis (camera −z)")


def camera_yaw(rotation) -> float:
    """Heading (rad, about world z) of the camera x axis projected on the table."""
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
        raise ValueError(f"rotation: expected a finite 3×3 matrix, got shape {rotation.shape}")
    x, y = float(rotation[0, 0]), float(rotation[1, 0])
    if math.hypot(x, y) < 1e-9:
        raise ValueError("rotation: the camera x axis is vertical, it has no heading")
    return math.atan2(y, x)


def looking_down(eye, yaw: float) -> np.ndarray:
    """The 4×4 camera pose at `eye` looking straight down (camera z = world +z), x at heading `yaw`."""
    eye = np.asarray(eye, dtype=float).reshape(-1)
    if eye.shape != (3,) or not np.all(np.isfinite(eye)):
        raise ValueError(f"eye: expected 3 finite numbers, got {eye.tolist()}")
    if not math.isfinite(yaw):
        raise ValueError("yaw: must be finite")
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = eye
    return pose


def look_point(camera_in_tip: np.ndarray, distance: float) -> np.ndarray:
    """The point (3,) of the tip link's frame that lies `distance` along the camera's optical
    axis: put on an object by an arm's position IK (`IKRequest.tool_point_m`), it makes the
    camera look at the object from that distance, from whatever side the joints allow. What an
    arm that can aim its camera at nothing (four joints) is driven by."""
    if not (math.isfinite(distance) and distance > 0):
        raise ValueError(f"distance: must be a positive number of metres, got {distance!r}")
    mount = np.asarray(camera_in_tip, dtype=float)
    return mount[:3, 3] - distance * mount[:3, 2]  # the camera looks down its −z


def lean_centre(chain: SerialChain) -> tuple[float, float]:
    """Where a tilted view leans away from (x, y, m): where the chain's first joint's axis meets
    the table when that joint is a revolute about the vertical (an arm that turns on its base),
    else the base's origin. An arm of five joints or fewer points its tool only within the
    vertical plane through that axis: a view leaning away from anywhere else is out of its reach."""
    joint = chain.joints[0]
    frame = chain.joint_frames(np.zeros(chain.dof))[0][0]
    axis = frame[:3, :3] @ np.asarray(joint.axis, dtype=float)
    if joint.kind == "prismatic" or np.hypot(axis[0], axis[1]) > 1e-3 * np.linalg.norm(axis):
        return (0.0, 0.0)
    return (float(frame[0, 3]), float(frame[1, 3]))


def viewing(
    point, height: float, tilt: float, yaw: float, centre: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """The 4×4 camera pose whose optical axis meets the table at `point` from `height` above it,
    tilted `tilt` (rad) from straight down and leaning away from `centre` (the base's turning
    axis, `lean_centre`): the eye stands `height · tan(tilt)` nearer `centre` than `point` and
    looks outward and down at it. The image
    up (camera x) is `looking_down`'s at heading `yaw`, turned with the tilt about the horizontal
    axis across the heading of `point` from the base. At tilt 0 this is `looking_down` over
    `point` (its z plus `height`), exactly.

    An arm whose wrist cannot turn its tool straight down high enough above the table to see it
    (a small five-joint arm, its camera at the fingertips) views its objects obliquely."""
    point = np.asarray(point, dtype=float).reshape(-1)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"point: expected 3 finite numbers, got {point.tolist()}")
    if not (math.isfinite(height) and height > 0):
        raise ValueError(f"height: must be a positive number of metres, got {height!r}")
    if not (math.isfinite(tilt) and 0.0 <= tilt < math.pi / 2):
        raise ValueError(f"tilt: must be within [0, π/2) rad, got {tilt!r}")
    eye = point + np.array([0.0, 0.0, height])
    if tilt == 0.0:
        return looking_down(eye, yaw)
    outward = point[:2] - np.asarray(centre, dtype=float)
    length = float(np.hypot(*outward))
    radial = outward / length if length > 1e-9 else np.array([1.0, 0.0])
    eye[:2] -= height * math.tan(tilt) * radial
    pose = looking_down(eye, yaw)
    # About the horizontal a = (−u_y, u_x, 0) by −tilt: camera z = cos·(world z) − sin·(u, 0).
    pose[:3, :3] = rotation_about((-radial[1], radial[0], 0.0), -tilt) @ pose[:3, :3]
    return pose


def tip_pose_viewing(arm: str, point, height: float, tilt: float, yaw: float) -> np.ndarray:
    """The tip pose (4, 4) that puts the camera where `viewing` says: the IK target for viewing
    table point `point` from `height` at `tilt`, leaning away from the arm's `lean_centre`."""
    centre = _arm_lean_centre(arm) if tilt > 0 else (0.0, 0.0)
    return viewing(point, height, tilt, yaw, centre) @ arms.get(arm).tip_in_camera


@functools.lru_cache(maxsize=64)
def _arm_lean_centre(arm: str) -> tuple[float, float]:
    """`lean_centre` of an arm by its key, once: the loop asks for a tilted view every frame, and
    a key's chain never changes (its URDF's hash is in it)."""
    return lean_centre(arms.get(arm).chain)


def tip_pose_for_camera(arm: str, eye, yaw: float) -> np.ndarray:
    """The tip pose (4, 4) that puts the camera eye at `eye` looking straight down, its x axis at
    heading `yaw` (rad, about world z): the IK target for looking down from there."""
    return looking_down(eye, yaw) @ arms.get(arm).tip_in_camera
