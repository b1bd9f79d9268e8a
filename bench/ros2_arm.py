"""A ROS 2 arm that speaks only ROS: a simulated planar arm on rmw_zenoh's wire through
zenoh-ros2-sdk (an implementation nobody here wrote), the way a ros2_control robot looks on the
bus:

    /joint_states                           sensor_msgs/JointState      (published, 200 Hz)
    /<robot>/camera/image_raw, camera_info  sensor_msgs/Image, CameraInfo (published, 30 Hz)
    /forward_position_controller/commands   std_msgs/Float64MultiArray  (subscribed: joint targets)

Physics and camera are sim_robot's PyBullet world (DIRECT); its Zenoh traffic is ROS's alone.
It places objects in its own scene one after another and reports whether the end effector
reached each (within `tolerance` for `hold` s), as one JSON object on stdout:

    python -m bench.ros2_arm --router 127.0.0.1:PORT --placements 10
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from services.kinematics.planar2r import Planar2R
from services.ros2_bridge.msgdefs import write_msg_files
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.spatial_world import world_for

ARM = Planar2R()
JOINT_STATE_HZ = 200.0
CAMERA_HZ = 30.0
MAX_LAG_S = 0.25


class RosArm:
    def __init__(self, router: str, robot: str, controller: str, msgs: Path) -> None:
        from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber
        from zenoh_ros2_sdk.message_registry import get_registry

        get_registry(str(msgs))  # the definitions as files, not from Git
        ip, port = router.removeprefix("tcp/").rsplit(":", 1)
        common = {"router_ip": ip, "router_port": int(port), "node_name": "ros_arm"}
        self.world = world_for(SimRobotSettings(robot_id=robot, realtime=True))
        self.robot = robot
        self.lock = threading.Lock()
        self._pending: list[float] | None = None
        self.commands = 0
        self.js_pub = ROS2Publisher("/joint_states", "sensor_msgs/msg/JointState", **common)
        self.image_pub = ROS2Publisher(
            f"/{robot}/camera/image_raw", "sensor_msgs/msg/Image", **common
        )
        self.info_pub = ROS2Publisher(
            f"/{robot}/camera/camera_info", "sensor_msgs/msg/CameraInfo", **common
        )
        self.sub = ROS2Subscriber(
            f"/{controller}/commands", "std_msgs/msg/Float64MultiArray", self._on_command, **common
        )
        self.T = self.js_pub.session_mgr.store.types

    def _on_command(self, msg) -> None:
        with self.lock:
            self._pending = [float(v) for v in msg.data]
            self.commands += 1

    def _header(self, stamp: float, frame: str):
        sec = math.floor(stamp)
        t = self.T["builtin_interfaces/msg/Time"](
            sec=int(sec), nanosec=min(int((stamp - sec) * 1e9), 999_999_999)
        )
        return self.T["std_msgs/msg/Header"](stamp=t, frame_id=frame)

    def publish_state(self, stamp: float) -> None:
        state = self.world.joint_state(stamp)
        self.js_pub.publish(
            header=self._header(stamp, "base"),
            name=state.name,
            position=np.asarray(state.position),
            velocity=np.asarray(state.velocity),
            effort=np.asarray(state.effort),
        )

    def publish_image(self) -> None:
        rgb, header = self.world.render()
        i = header.intrinsics
        self.publish_state(header.stamp)  # the pose the image was taken at, at the image's stamp
        h = self._header(header.stamp, f"{self.robot}_camera")
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        self.info_pub.publish(
            header=h,
            height=i.height_px,
            width=i.width,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=np.array([i.fx, 0, i.cx, 0, i.fy, i.cy, 0, 0, 1.0]),
            r=np.eye(3).ravel(),
            p=np.array([i.fx, 0, i.cx, 0, 0, i.fy, i.cy, 0, 0, 0, 1.0, 0]),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self.image_pub.publish(
            header=h,
            height=i.height_px,
            width=i.width,
            encoding="rgb8",
            is_bigendian=0,
            step=3 * i.width,
            data=np.ascontiguousarray(rgb, dtype=np.uint8).ravel(),
        )

    def run_for(self, seconds: float, watch=None) -> None:
        """Step the world paced to the wall clock for `seconds`, publishing as a ROS driver would;
        `watch()` after each step (it returns True to stop early)."""
        w = self.world
        start_wall, start_sim = time.monotonic(), w.sim_time
        next_js = next_image = w.sim_time
        while w.sim_time - start_sim < seconds:
            lag = (time.monotonic() - start_wall) - (w.sim_time - start_sim)
            if lag < 0:
                time.sleep(-lag)
                continue
            if lag > MAX_LAG_S:
                start_wall = time.monotonic() - (w.sim_time - start_sim)
            with self.lock:
                target, self._pending = self._pending, None
            if target is not None and len(target) == w.dof:
                w.set_target(target)
            w.step(1)
            if w.sim_time >= next_image - 1e-9:
                next_image += 1.0 / CAMERA_HZ
                self.publish_image()
            elif w.sim_time >= next_js - 1e-9:
                next_js += 1.0 / JOINT_STATE_HZ
                self.publish_state(time.time())
            if watch is not None and watch():
                return

    def close(self) -> None:
        for entity in (self.sub, self.js_pub, self.image_pub, self.info_pub):
            entity.close()
        self.world.close()


def place_and_reach(
    arm: RosArm, rng: np.random.Generator, tolerance: float, hold: float, timeout: float
) -> dict:
    q = arm.world.joint_positions()
    for _ in range(100):
        radius, angle = rng.uniform(0.04, 0.12), rng.uniform(-math.pi, math.pi)
        world = ARM.camera_to_world(
            np.array([radius * math.cos(angle), radius * math.sin(angle)]), q
        )
        if ARM.r_min + 0.05 < float(np.hypot(*world)) < ARM.r_max - 0.03:
            break
    obj = arm.world.place_object(world.tolist())
    goal = np.asarray(obj.position)
    started, within_since, closest = time.monotonic(), None, math.inf
    record = {"object": obj.position, "reached": False, "seconds": None}

    def watch() -> bool:
        nonlocal within_since, closest
        error = float(np.linalg.norm(arm.world.end_effector() - goal))
        closest = min(closest, error)
        now = time.monotonic()
        if error > tolerance:
            within_since = None
            return False
        within_since = within_since or now
        if now - within_since >= hold:
            record.update(
                reached=True, seconds=round(within_since - started, 3), final_error_m=error
            )
            return True
        return False

    arm.run_for(timeout, watch)
    record["closest_m"] = closest
    arm.world.remove_object(obj.object_id)
    arm.run_for(0.3)  # let the loop see the empty table before the next object
    return record


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--router",
        required=True,
        help="the router endpoint, e.g. 127.0.0.1:7447 or tcp/127.0.0.1:7447",
    )
    p.add_argument("--robot", default="arm0")
    p.add_argument("--controller", default="forward_position_controller")
    p.add_argument("--placements", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--tolerance", type=float, default=0.002, help="reached: end effector within this (m) ..."
    )
    p.add_argument("--hold", type=float, default=0.2, help="... for this long (s)")
    p.add_argument("--timeout", type=float, default=6.0, help="per object (s)")
    p.add_argument(
        "--warmup", type=float, default=3.0, help="publish this long before the first object (s)"
    )
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory(prefix="ros-arm-msgs-") as msgs:
        arm = RosArm(args.router, args.robot, args.controller, write_msg_files(Path(msgs)))
        try:
            arm.run_for(args.warmup)
            runs = [
                place_and_reach(arm, rng, args.tolerance, args.hold, args.timeout)
                for _ in range(args.placements)
            ]
        finally:
            arm.close()
            from zenoh_ros2_sdk import ZenohSession

            if ZenohSession._instance is not None:
                ZenohSession._instance.close()
    reached = sum(r["reached"] for r in runs)
    print(
        json.dumps(
            {"reached": reached, "placements": len(runs), "commands": arm.commands, "runs": runs}
        ),
        flush=True,
    )
    return 0 if reached == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
