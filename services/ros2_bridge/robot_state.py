"""What robot_state_publisher and a simulator's clock would give ROS, for pinnbot's robots:

    /robot_description   std_msgs/String       TRANSIENT_LOCAL, keep-last 1: the robot's URDF
                         (`/<robot>/robot_description` when the bridge shows several robots)
    /tf_static           tf2_msgs/TFMessage    TRANSIENT_LOCAL, keep-last 1: world → each robot's
                         root, and every fixed joint of every described robot, in one message (as
                         tf2's static broadcaster accumulates them)
    /tf                  tf2_msgs/TFMessage    every movable joint, from each joint state
    /clock               rosgraph_msgs/Clock   the joint states' stamps (sim_robot's), never back

The two latched topics are Zenoh advanced publishers with a cache (`publisher.RosPublisher`), so
a subscriber that comes late (`ros2 topic echo /robot_description`, RViz's RobotModel) gets the
last sample from the cache, the way rmw_zenoh serves TRANSIENT_LOCAL.

A robot's URDF comes from its `RobotDescription` (sim_robot's `description` queryable), asked
for once a second until it answers, and again (at most once a second) while joint states name
joints its URDF lacks (sim_robot restarted with another arm); `/tf` waits for the new one. `robot_model` turns it into frames.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

from services.common import keys
from services.common.codec import decode
from services.common.messages import JointState, RobotDescription
from services.ros2_bridge import convert, ros_keys
from services.ros2_bridge.robot_model import RobotModel
from services.ros2_bridge.wire import CLOCK, STRING, TF_MESSAGE

if TYPE_CHECKING:
    from services.ros2_bridge.node import Ros2Bridge

log = logging.getLogger(__name__)

DESCRIBE_EVERY_S = 1.0
DESCRIPTION_TIMEOUT_S = 1.0


class RobotState:
    def __init__(self, bridge: Ros2Bridge, robots: list[str]) -> None:
        self.bridge = bridge
        self.robots = list(robots)
        self.several = not bridge.one_robot
        self._models: dict[str, RobotModel] = {}
        self._recheck: set[str] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._last_clock = float("-inf")
        self._description_pubs = {}
        self._tf = self._tf_static = self._clock = None

    def start(self) -> RobotState:
        if not self.robots:
            return self
        b = self.bridge
        for robot in self.robots:
            self._description_pubs[robot] = b.ros_publisher(
                ros_keys.robot_description(robot, not self.several),
                STRING,
                ros_keys.QOS_LATCHED,
                cache_depth=1,
            )
        self._tf_static = b.ros_publisher(
            ros_keys.TF_STATIC, TF_MESSAGE, ros_keys.QOS_LATCHED, cache_depth=1
        )
        self._tf = b.ros_publisher(ros_keys.TF, TF_MESSAGE, ros_keys.QOS_TF)
        self._clock = b.ros_publisher(ros_keys.CLOCK, CLOCK, ros_keys.QOS_CLOCK)
        self._thread = threading.Thread(target=self._describe, name="robot-state", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=DESCRIPTION_TIMEOUT_S + 1.0)

    def model(self, robot: str) -> RobotModel | None:
        return self._models.get(robot)

    def wait_described(self, robots: list[str], timeout: float) -> bool:
        """Every one of `robots` has its model (for tests and tools)."""
        deadline = time.monotonic() + timeout
        while not all(r in self._models for r in robots):
            if time.monotonic() > deadline:
                return False
            self._stop.wait(0.02)
        return True

    # ------------------------------------------------------------ each joint state

    def on_joint_state(self, state: JointState) -> None:
        if self._tf is None or state.robot not in self._description_pubs:
            return
        codec = self.bridge.codec
        with self._lock:
            tick = state.stamp > self._last_clock
            if tick:
                self._last_clock = state.stamp
        if tick:
            self._clock.put(convert.clock(codec, state.stamp))
        model = self._models.get(state.robot)
        if model is None:
            return
        if not set(state.name) <= model.movable_names:
            self.bridge.runtime.count("tf_joint_names_unknown")
            self._recheck.add(state.robot)  # ask again: sim_robot may run another arm now
            return
        transforms = model.transforms(list(state.name), list(state.position))
        self._tf.put(convert.tf_message(codec, state.stamp, transforms))
        self.bridge.runtime.count("tf")

    # ------------------------------------------------------------ descriptions (a thread)

    def _describe(self) -> None:
        while not self._stop.is_set():
            for robot in self.robots:
                if self._stop.is_set():
                    break
                if robot not in self._models or robot in self._recheck:
                    self._recheck.discard(robot)
                    self._describe_one(robot)
            self._stop.wait(DESCRIBE_EVERY_S)

    def _describe_one(self, robot: str) -> None:
        b = self.bridge
        description = None
        try:
            for reply in b.session.get(keys.description(robot), timeout=DESCRIPTION_TIMEOUT_S):
                if reply.ok is not None:
                    description = decode(
                        RobotDescription, reply.ok.payload, "description", b.runtime.drops
                    )
                    break
        except Exception as exc:  # noqa: BLE001 - a closing session, an absent robot
            log.debug("description of %s: %s", robot, exc)
            return
        if description is None or description.robot != robot:
            return
        try:
            model = RobotModel.of(description, self.several)
        except (ValueError, OSError) as exc:
            b.runtime.drops.drop("description", f"robot {robot}: {exc}")
            return
        if model is None:
            b.runtime.count("description_without_urdf")
            return
        if self._models.get(robot) == model:
            return  # asked again, the same robot: nothing new to publish
        self._models[robot] = model
        self._description_pubs[robot].put(convert.string(b.codec, model.urdf))
        self._publish_static()
        log.info(
            "robot %s: robot_description (%d chars), %d frames",
            robot,
            len(model.urdf),
            len(model.tree.joints) + 1,
        )

    def _publish_static(self) -> None:
        transforms = [t for m in self._models.values() for t in m.static_transforms()]
        self._tf_static.put(convert.tf_message(self.bridge.codec, time.time(), transforms))
        self.bridge.runtime.count("tf_static")
