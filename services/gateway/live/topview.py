"""The table's top view: where the arm's joints are, seen from above, and the end effector's trail.

Pure numpy. The planar 2R arm from its link lengths (base at the world origin, as sim_robot
places it); a spatial arm as the top projection (x, y) of its joint frames' origins and its tip,
from its URDF chain (`services.kinematics.arms`: a user's arm once its description came).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from services.kinematics import arms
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
