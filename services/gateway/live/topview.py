"""The table's top view: where the arm's joints are, seen from above, the end effector's trail,
and the footprints of the cell's obstacles.

Pure numpy. The planar 2R arm from its link lengths (base at the world origin, as sim_robot
places it); a spatial arm as the top projection (x, y) of its joint frames' origins and its tip,
from its URDF chain (`services.kinematics.arms`: a user's arm once its description came). An
obstacle's footprint is computed here, not in the page, so that its geometry has a unit test.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from services.common.messages import Obstacle
from services.kinematics import arms
from services.kinematics.rotations import quaternion_matrix
from services.kinematics.tool_camera import arm_chain


def planar_points(q: Sequence[float], link_lengths: Sequence[float]) -> list[list[float]]:
    """[base, elbow, end effector] (x, y) of the planar 2R arm at joints q."""
    if len(q) != 2 or len(link_lengths) != 2:
        raise ValueError(
            f"joint_position: the planar 2R arm has 2 joints and 2 links, got {len(q)} and {len(link_lengths)}"
        )
    l1, l2 = float(link_lengths[0]), float(link_lengths[1])
    q1, q12 = float(q[0]), float(q[0]) + float(q[1])
    elbow = [l1 * math.cos(q1), l1 * math.sin(q1)]
    tip = [elbow[0] + l2 * math.cos(q12), elbow[1] + l2 * math.sin(q12)]
    return [[0.0, 0.0], elbow, tip]


def spatial_points(arm: str, q: Sequence[float]) -> list[list[float]]:
    """[base, each joint frame's origin, the tip] projected on the table (x, y) at joints q."""
    chain = arm_chain(arm)
    if len(q) != chain.dof:
        raise ValueError(f"joint_position: {arm} has {chain.dof} joints, got {len(q)}")
    frames, tip = chain.joint_frames(np.asarray(q, dtype=float))
    points = [[0.0, 0.0]] + [[float(f[0, 3]), float(f[1, 3])] for f in frames]
    points.append([float(tip[0, 3]), float(tip[1, 3])])
    return points


def arm_points(
    arm: str, q: Sequence[float], link_lengths: Sequence[float] = ()
) -> list[list[float]]:
    """The arm's polyline from base to tip in the top view; ValueError for an unknown arm or wrong q."""
    if arms.is_planar(arm):
        return planar_points(q, link_lengths)
    if arms.is_spatial(arm):
        return spatial_points(arm, q)
    raise ValueError(f"arm: unknown {arm!r}")


class Trail:
    """The end effector's recent path: at most `keep` points, each `min_step_m` from the last."""

    def __init__(self, keep: int = 400, min_step_m: float = 0.002) -> None:
        self.points: deque[tuple[float, float]] = deque(maxlen=keep)
        self.min_step_m = min_step_m

    def add(self, x: float, y: float) -> bool:
        """True if the point was kept (it moved far enough from the last one)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        if self.points:
            px, py = self.points[-1]
            if math.hypot(x - px, y - py) < self.min_step_m:
                return False
        self.points.append((x, y))
        return True

    def as_list(self) -> list[list[float]]:
        return [[round(x, 5), round(y, 5)] for x, y in self.points]


# ---------------------------------------------------------------- obstacles

RIM_POINTS = 24
"""Points per end disc of a tilted cylinder: its drawn outline falls inside the true one by at
most 1 − cos(π/24) ≈ 0.9 % of its radius, under 2 px on the console's canvas for a 1 m radius."""
UPRIGHT_TOLERANCE = 1e-9
"""A cylinder whose axis leans less than this (the sine of the angle) is drawn as its circle."""


def _hull(points: np.ndarray) -> list[list[float]]:
    """The convex hull of 2-D points, counter-clockwise, no point repeated (Andrew's chain)."""
    ordered = sorted({(round(float(x), 9), round(float(y), 9)) for x, y in points})
    if len(ordered) < 3:
        return [list(p) for p in ordered]

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for p in ordered:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(ordered):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return [list(p) for p in lower[:-1] + upper[:-1]]


def obstacle_footprint(obstacle: Obstacle) -> dict:
    """What an obstacle covers of the table seen from above, in world metres: `circle` (`centre`,
    `radius`) for a sphere and an upright cylinder, else the `polygon` (`points`, counter-
    clockwise) of its outline, the convex hull of a box's corners, so a box turned about z is its
    rectangle turned by its yaw and a tilted one is the outline (up to a hexagon) it shows. `z`
    is the [lowest, highest] height it reaches, which a flat view cannot show otherwise;
    `position` and the shape's dimensions are the obstacle's own."""
    rotation = quaternion_matrix(obstacle.orientation or (0.0, 0.0, 0.0, 1.0))
    centre = np.asarray(obstacle.position, dtype=float)
    out: dict = {
        "obstacle_id": obstacle.obstacle_id,
        "shape": obstacle.shape,
        "position": centre.tolist(),
        **{k: getattr(obstacle, k) for k in ("size", "radius", "height") if getattr(obstacle, k)},
    }
    if obstacle.shape == "sphere":
        r = float(obstacle.radius)
        out.update(kind="circle", centre=centre[:2].tolist(), radius=r)
        out["z"] = [float(centre[2] - r), float(centre[2] + r)]
        return out
    if obstacle.shape == "box":
        half = 0.5 * np.asarray(obstacle.size, dtype=float)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        corners = centre + (signs * half) @ rotation.T
        out.update(kind="polygon", points=_hull(corners[:, :2]))
        out["z"] = [float(corners[:, 2].min()), float(corners[:, 2].max())]
        return out
    r, h = float(obstacle.radius), float(obstacle.height)
    axis = rotation[:, 2]
    lean = math.hypot(axis[0], axis[1])
    # The highest point of a tilted cylinder is on its top rim, r·sin(tilt) above the top centre.
    reach = 0.5 * h * abs(axis[2]) + r * lean
    out["z"] = [float(centre[2] - reach), float(centre[2] + reach)]
    if lean < UPRIGHT_TOLERANCE:
        out.update(kind="circle", centre=centre[:2].tolist(), radius=r)
        return out
    angles = np.linspace(0.0, 2.0 * math.pi, RIM_POINTS, endpoint=False)
    rim = r * (np.outer(np.cos(angles), rotation[:, 0]) + np.outer(np.sin(angles), rotation[:, 1]))
    ends = np.vstack([centre + 0.5 * h * axis + rim, centre - 0.5 * h * axis + rim])
    out.update(kind="polygon", points=_hull(ends[:, :2]))
    return out
