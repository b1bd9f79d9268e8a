"""The bridge's state that is not transport: what it knows of a robot that only ROS drives
(its joint order, recent joint states, its camera's intrinsics), and the IK request a ROS goal
becomes. No zenoh here.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque

from services.common.messages import (
    ArmName,
    CameraIntrinsics,
    IKRequest,
    ImageHeader,
    JointState,
    Pose,
    RobotDescription,
)
from services.kinematics import arms

HISTORY = 512
"""Joint states kept to find the one an image was taken at (2.5 s at 200 Hz)."""


class RosRobot:
    """A robot whose joint states and camera come from ROS topics (thread-safe)."""

    def __init__(self, robot: str, arm: ArmName, history: int = HISTORY) -> None:
        self.robot = robot
        self.arm = arm
        self._lock = threading.Lock()
        self._stamps: deque[float] = deque(maxlen=history)
        self._states: deque[JointState] = deque(maxlen=history)
        self.intrinsics: CameraIntrinsics | None = None
        self._images = 0

    def add_state(self, state: JointState) -> None:
        with self._lock:
            if self._stamps and state.stamp < self._stamps[-1]:
                # Out of order (a publisher restarted with another clock): start over.
                self._stamps.clear()
                self._states.clear()
            self._stamps.append(state.stamp)
            self._states.append(state)

    @property
    def latest(self) -> JointState | None:
        with self._lock:
            return self._states[-1] if self._states else None

    def state_at(self, stamp: float) -> JointState | None:
        """The newest joint state not after `stamp` (the oldest kept one if all are later)."""
        with self._lock:
            if not self._states:
                return None
            i = bisect.bisect_right(list(self._stamps), stamp)
            return self._states[max(i - 1, 0)]

    def image_header(self, stamp: float) -> ImageHeader | None:
        """The header pinnbot's perception needs for an image taken at `stamp`; None until both
        a CameraInfo and a joint state have come in."""
        state = self.state_at(stamp)
        if state is None or self.intrinsics is None:
            return None
        with self._lock:
            self._images += 1
            n = self._images
        return ImageHeader(
            stamp=stamp,
            render_started=stamp,
            trace_id=f"ros-{self.robot}-{n}",
            robot=self.robot,
            intrinsics=self.intrinsics,
            joint_position=list(state.position),
            arm=self.arm,
        )


def ik_request(
    robot: str, arm: ArmName, pose: Pose, current: list[float] | None, trace_id: str
) -> IKRequest:
    """A PoseStamped goal as pinnbot's IK query: the planar arm takes the (x, y) of the position
    (world frame), a spatial arm the whole pose; the current joints pick the branch."""
    if arms.is_planar(arm):
        return IKRequest(
            robot=robot, targets=[pose.position[:2]], joint_positions=current, trace_id=trace_id
        )
    return IKRequest(robot=robot, poses=[pose], joint_positions=current, trace_id=trace_id)


def ros_robot_description(
    robot: RosRobot, link_lengths: list[float], joint_limits: list[list[float]]
) -> RobotDescription | None:
    """What sim_robot answers on `description`, for the ROS robot: its joints as its joint states
    name them (None before the first), limits as set (±π when not), its camera as CameraInfo says."""
    latest = robot.latest
    if latest is None:
        return None
    n = len(latest.name)
    limits = joint_limits if len(joint_limits) == n else [[-math.pi, math.pi]] * n
    return RobotDescription(
        robot=robot.robot,
        arm=robot.arm,
        link_lengths=list(link_lengths) if arms.is_planar(robot.arm) else [],
        joint_names=list(latest.name),
        joint_limits=limits,
        camera=robot.intrinsics,
    )
