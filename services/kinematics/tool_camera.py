"""The camera on a spatial arm's tool: where it is for joints q, and what table point a pixel sees.

Camera frame convention (the planar arm's, `services.perception.camera_model`): the camera looks
down its own −z axis; its x axis shows as up in the image, its y axis as left. A camera looking
straight down at the table therefore has its z axis along world +z.

The camera sits on the tool axis (the tip link's z axis, which points out of the flange), a few
centimetres beyond everything the arm carries, looking along that axis:

    camera z = −tip z,   camera x = tip x turned by `CAMERA_ROLL` about the tool axis,
    camera y = z × x,     eye = tip · (0, 0, offset)

So with the tool pointing straight down the camera looks straight down, and every part of the arm
lies behind the camera's image plane: nothing of the arm can occlude its view of the table.

Pure numpy; the robot base is at the world origin (as `services.sim_robot` loads it).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from services.kinematics.urdf import SerialChain, bundled_chain

CAMERA_OFFSET_M = {
    # link 7's flange ends 0.045 m beyond the tip frame (its visual mesh's extent along the tool axis)
    "kuka_iiwa": 0.07,
    # the closed fingertips end 0.112 m beyond the hand frame (0.0584 m joint + 0.0539 m mesh)
    "franka_panda": 0.13,
}
"""Eye beyond the tip frame along the tool axis (m): more than the arm's extent plus the render's
1 cm near plane."""

CAMERA_ROLL = {
    # The iiwa's link 7 x axis points back at the base when the arm reaches out with joint 7 at
    # 0 (the tip's x along the reach needs q7 = π, beyond its ±3.05 rad limit): the camera is
    # mounted turned by π about the tool axis, so that image up points away from the base there.
    "kuka_iiwa": math.pi,
    "franka_panda": 0.0,
}
"""Turn of the camera about the tool axis (rad): camera x = Rz(roll) · tip x."""


def _camera_in_tip(offset: float, roll: float) -> np.ndarray:
    c, s = math.cos(roll), math.sin(roll)
    if abs(c) < 1e-15 or abs(s) < 1e-15:  # cos π = −1 exactly, not −1 + 1e-16 noise
        c, s = round(c), round(s)
    t = np.eye(4)
    # columns: camera x = (c, s, 0), camera y = z × x = (s, −c, 0), camera z = −tip z
    t[:3, :3] = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
    t[2, 3] = offset
    return t


CAMERA_IN_TIP: dict[str, np.ndarray] = {
    arm: _camera_in_tip(offset, CAMERA_ROLL[arm]) for arm, offset in CAMERA_OFFSET_M.items()
}
"""Per spatial arm, the 4×4 pose of the camera frame in the tip link's frame (`BUNDLED` tips)."""

_TIP_IN_CAMERA = {arm: np.linalg.inv(t) for arm, t in CAMERA_IN_TIP.items()}

_PARALLEL_EPS = 1e-12
"""A ray whose downward component is below this (per unit length) never meets the table."""


@lru_cache(maxsize=None)
def arm_chain(arm: str) -> SerialChain:
    """The bundled chain of a spatial arm, parsed once per process."""
    if arm not in CAMERA_IN_TIP:
        raise ValueError(f"arm: {arm!r} carries no tool camera; known: {sorted(CAMERA_IN_TIP)}")
    return bundled_chain(arm)



def camera_pose(arm: str, q) -> tuple[np.ndarray, np.ndarray]:
    """(eye (3,), rotation (3, 3) whose columns are the camera's x, y, z axes), world frame, at joints q."""
    chain = arm_chain(arm)
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.size != chain.dof:
        raise ValueError(f"q: {arm} has {chain.dof} joints, got {q.size} values")
    if not np.all(np.isfinite(q)):
        raise ValueError("q: joint values must be finite")
    pose = chain.fk(q) @ CAMERA_IN_TIP[arm]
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
        raise ValueError(f"{what} does not point down at the table (its z component is {direction[2]:.3g})")
    return (float(eye[2]) - table_z) / down


def table_point(eye, rotation, point_cam, depth: float, table_z: float = 0.0) -> np.ndarray:
    """World (3,) of the table point seen at camera-frame (x, y) back-projected at `depth`: the
    viewing ray through camera-frame (x, y, −depth), met with the plane z = table_z. For a camera
    looking straight down from `depth` above the table this is eye + R·(x, y, −depth)."""
    eye, rotation = _checked_pose(eye, rotation)
    xy = np.asarray(point_cam, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"point_cam: expected camera-frame (x, y), 2 finite numbers, got {xy.tolist()}")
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


def tip_pose_for_camera(arm: str, eye, yaw: float) -> np.ndarray:
    """The tip pose (4, 4) that puts the camera eye at `eye` looking straight down, its x axis at
    heading `yaw` (rad, about world z): the IK target for looking down from there."""
    if arm not in CAMERA_IN_TIP:
        raise ValueError(f"arm: {arm!r} carries no tool camera; known: {sorted(CAMERA_IN_TIP)}")
    return looking_down(eye, yaw) @ _TIP_IN_CAMERA[arm]
