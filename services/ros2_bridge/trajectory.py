"""A `FollowJointTrajectory` goal as the bridge executes it (pure: no zenoh, no messages).

`plan(...)` checks a goal the way ros2_control's joint_trajectory_controller would and turns it
into a `Plan`: the robot's joints (in its own order; those the goal does not name stay where the
arm was when the goal came), a start point (the arm's position at time 0) and the goal's points.
`Plan.at(t)` is the desired position at `t` seconds after the start: a cubic Hermite spline
between points when every point has velocities, else linear interpolation (what JTC does with
position-only points), held at the last point after its time.

Refusals (`Refusal.code` is control_msgs' `FollowJointTrajectory_Result` error code):
INVALID_JOINTS (a name the robot lacks, a name twice, no names), INVALID_GOAL (no points, a point
whose positions or velocities do not match the names, non-finite values, times that do not
increase, a position outside the joint's limits, a segment that needs more than the joint's URDF
velocity limit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SUCCESSFUL = 0
INVALID_GOAL = -1
INVALID_JOINTS = -2
OLD_HEADER_TIMESTAMP = -3
PATH_TOLERANCE_VIOLATED = -4
GOAL_TOLERANCE_VIOLATED = -5

DEFAULT_GOAL_TOLERANCE = 0.02
"""rad (m for a prismatic joint): a joint's goal tolerance when the goal gives none (0)."""
DEFAULT_GOAL_TIME_S = 1.0
"""How long after the last point's time the arm may take to settle within the goal tolerance,
when the goal's `goal_time_tolerance` is 0."""
START_JUMP = 0.05
"""A first point at time 0 may differ from where the arm is by this much (MoveIt's first point is
the start state) without counting as a jump at infinite velocity."""


@dataclass(frozen=True)
class Refusal:
    code: int
    message: str


@dataclass(frozen=True)
class Joint:
    name: str
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = 0.0
    """URDF velocity limit; 0: none known."""


@dataclass(frozen=True)
class GoalPoint:
    time: float
    positions: tuple[float, ...]
    velocities: tuple[float, ...] = ()


@dataclass(frozen=True)
class Plan:
    names: tuple[str, ...]
    """The robot's joints, in its order (the targets' order)."""
    goal_names: tuple[str, ...]
    """The goal's joints, in its order (the feedback's)."""
    index: tuple[int, ...]
    """Of each goal joint, its place in `names`."""
    times: np.ndarray  # (K+1,), times[0] == 0: the start
    positions: np.ndarray  # (K+1, n), robot order
    velocities: np.ndarray | None  # (K+1, n) when every goal point has them
    goal_tolerance: np.ndarray  # (n,), robot order; < 0: not checked
    path_tolerance: np.ndarray  # (n,), robot order; <= 0: not checked
    goal_time_s: float

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def final(self) -> np.ndarray:
        return self.positions[-1]

    def at(self, t: float) -> np.ndarray:
        """The desired position of every robot joint at `t` s after the start."""
        times = self.times
        if t <= 0.0:
            return self.positions[0].copy()
        if t >= times[-1]:
            return self.positions[-1].copy()
        k = int(np.searchsorted(times, t, side="right")) - 1
        t0, t1 = times[k], times[k + 1]
        h = t1 - t0
        s = (t - t0) / h
        p0, p1 = self.positions[k], self.positions[k + 1]
        if self.velocities is None:
            return p0 + s * (p1 - p0)
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1

    def goal_order(self, values: np.ndarray) -> list[float]:
        """Robot-order values in the goal's joint order (for feedback)."""
        return [float(values[i]) for i in self.index]


def plan(
    joints: list[Joint],
    current: list[float],
    goal_names: list[str],
    points: list[GoalPoint],
    goal_tolerance: dict[str, float] | None = None,
    path_tolerance: dict[str, float] | None = None,
    goal_time_s: float = 0.0,
) -> Plan | Refusal:
    """The plan of a goal for a robot with `joints` now at `current`, or why it is refused."""
    names = [j.name for j in joints]
    if len(current) != len(names):
        return Refusal(INVALID_GOAL, f"no joint state of the robot's {len(names)} joints yet")
    if not goal_names:
        return Refusal(INVALID_JOINTS, "the trajectory names no joints")
    unknown = [n for n in goal_names if n not in names]
    if unknown:
        return Refusal(INVALID_JOINTS, f"joints {unknown} are not the robot's {names}")
    if len(set(goal_names)) != len(goal_names):
        return Refusal(INVALID_JOINTS, f"a joint is named twice in {goal_names}")
    if not points:
        return Refusal(INVALID_GOAL, "the trajectory has no points")
    index = tuple(names.index(n) for n in goal_names)
    start = np.asarray(current, dtype=float)
    rows, vel_rows, times = [start], [np.zeros(len(names))], [0.0]
    with_velocities = all(len(p.velocities) == len(goal_names) for p in points)
    for k, point in enumerate(points):
        if len(point.positions) != len(goal_names):
            return Refusal(
                INVALID_GOAL,
                f"point {k} has {len(point.positions)} positions for {len(goal_names)} joints",
            )
        if point.velocities and len(point.velocities) != len(goal_names):
            return Refusal(INVALID_GOAL, f"point {k} has {len(point.velocities)} velocities")
        values = [*point.positions, *point.velocities, point.time]
        if not all(math.isfinite(v) for v in values):
            return Refusal(INVALID_GOAL, f"point {k} has a non-finite value")
        if point.time < times[-1] or (k > 0 and point.time <= times[-1]):
            return Refusal(INVALID_GOAL, f"point {k}'s time_from_start does not increase")
        row = rows[-1].copy()
        vel = np.zeros(len(names))
        for j, i in enumerate(index):
            row[i] = point.positions[j]
            if with_velocities:
                vel[i] = point.velocities[j]
        for i, joint in enumerate(joints):
            if not joint.lower - 1e-9 <= row[i] <= joint.upper + 1e-9:
                return Refusal(
                    INVALID_GOAL,
                    f"point {k}: {joint.name} = {row[i]:.4f} outside [{joint.lower:.4f}, {joint.upper:.4f}]",
                )
        refusal = _speed(joints, rows[-1], row, point.time - times[-1], k)
        if refusal is not None:
            return refusal
        if point.time == times[-1]:  # a first point at 0: it replaces the start
            rows[-1], vel_rows[-1] = row, vel
            continue
        rows.append(row)
        vel_rows.append(vel)
        times.append(point.time)
    return Plan(
        names=tuple(names),
        goal_names=tuple(goal_names),
        index=index,
        times=np.asarray(times),
        positions=np.vstack(rows),
        velocities=np.vstack(vel_rows) if with_velocities else None,
        goal_tolerance=_tolerances(names, goal_tolerance, DEFAULT_GOAL_TOLERANCE),
        path_tolerance=_tolerances(names, path_tolerance, 0.0),
        goal_time_s=goal_time_s if goal_time_s > 0 else DEFAULT_GOAL_TIME_S,
    )


def _speed(joints: list[Joint], a: np.ndarray, b: np.ndarray, dt: float, k: int) -> Refusal | None:
    for i, joint in enumerate(joints):
        step = abs(b[i] - a[i])
        if dt <= 0:
            if step > START_JUMP:
                return Refusal(
                    INVALID_GOAL,
                    f"point {k} at time 0 is {step:.3f} away from where {joint.name} is",
                )
            continue
        if joint.velocity > 0 and step / dt > joint.velocity * 1.0001:
            return Refusal(
                INVALID_GOAL,
                f"point {k}: {joint.name} would move at {step / dt:.3f}, over its limit {joint.velocity:g}",
            )
    return None


def _tolerances(names: list[str], given: dict[str, float] | None, default: float) -> np.ndarray:
    """JointTolerance's convention: > 0 the tolerance, 0 the default, < 0 not checked."""
    out = np.full(len(names), default, dtype=float)
    for i, name in enumerate(names):
        value = (given or {}).get(name, 0.0)
        if value != 0.0 and math.isfinite(value):
            out[i] = value
    return out


def path_violation(plan_: Plan, desired: np.ndarray, actual: np.ndarray) -> str | None:
    """The first joint off the path by more than its path tolerance, said; None when none is."""
    for i, tol in enumerate(plan_.path_tolerance):
        if tol > 0 and abs(actual[i] - desired[i]) > tol:
            return f"{plan_.names[i]} is {abs(actual[i] - desired[i]):.4f} off the path (tolerance {tol:g})"
    return None


def goal_reached(plan_: Plan, actual: np.ndarray) -> bool:
    err = np.abs(np.asarray(actual, dtype=float) - plan_.final)
    checked = plan_.goal_tolerance >= 0
    return bool(np.all(err[checked] <= plan_.goal_tolerance[checked]))
