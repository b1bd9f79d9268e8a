"""The paper's planar arm in the simulated world: `ArmWorld`, a `TableWorld` whose arm is the
planar 2R (with its held prismatic joint) built from the settings' geometry.

    with ArmWorld(SimRobotSettings(watchdog_s=0)) as world:   # watchdog off for open-loop use
        world.set_target([0.3, 1.2])
        world.step(400)                      # 1 s at dt = 1/400 s
        world.place_object([0.6, 0.3])
        rgb, header = world.render()         # ImageHeader with intrinsics and the joint state

Apart from `world` as the spatial arms are in `spatial_world`: `world` holds what every arm
shares, each arm family its own loading, kinematics and camera.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence

import numpy as np

from services.kinematics.planar2r import Planar2R
from services.sim_robot.arm import CAMERA_LINK, JOINT_NAMES, PRISMATIC_JOINT, ArmGeometry, arm_urdf
from services.sim_robot.camera import Camera, CameraSpec
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.pid import PIDGains
from services.sim_robot.world import TableWorld


class ArmWorld(TableWorld):
    """The paper's planar arm (built from the settings' geometry), its controller, its camera and
    the objects on the table, stepped at a fixed dt."""

    joint_names = JOINT_NAMES
    arm_name = "planar2r"

    def __init__(self, settings: SimRobotSettings | None = None) -> None:
        s = settings if settings is not None else SimRobotSettings()
        self.arm = Planar2R(
            s.link_lengths[0], s.link_lengths[1], tuple(tuple(lim) for lim in s.joint_limits)
        )
        self.geometry = ArmGeometry(
            arm=self.arm,
            camera_height=s.camera_height_m,
            max_velocity=tuple(s.max_velocity),
            max_effort=tuple(s.max_effort),
        )
        gains = PIDGains(
            kp=tuple(s.kp),
            ki=tuple(s.ki),
            kd=tuple(s.kd),
            max_velocity=tuple(s.max_velocity),
            max_acceleration=tuple(s.max_acceleration),
            max_effort=tuple(s.max_effort),
        )
        super().__init__(
            s, gains, [lim[0] for lim in s.joint_limits], [lim[1] for lim in s.joint_limits]
        )

    def _load_arm(self) -> None:
        c = self.client
        # loadURDF wants a file; the description lives only as long as the load.
        with tempfile.TemporaryDirectory(prefix="pinnbot_arm_") as tmp:
            path = os.path.join(tmp, "arm.urdf")
            with open(path, "w") as f:
                f.write(arm_urdf(self.geometry))
            self.body = c.loadURDF(
                path,
                basePosition=[0, 0, self.geometry.link_plane_height],
                useFixedBase=True,
                flags=c.URDF_USE_INERTIA_FROM_FILE,
            )
        names = {
            c.getJointInfo(self.body, j)[1].decode(): j for j in range(c.getNumJoints(self.body))
        }
        links = {
            c.getJointInfo(self.body, j)[12].decode(): j for j in range(c.getNumJoints(self.body))
        }
        self.joint_indices = [names[n] for n in JOINT_NAMES]
        self.prismatic_index = names[PRISMATIC_JOINT]
        self.camera_link = links[CAMERA_LINK]
        # The paper's prismatic joint is held at 0 by a stiff position motor and otherwise ignored.
        self.passive = {self.prismatic_index: (0.0, 200.0)}
        self.camera = Camera(
            c,
            CameraSpec(
                width=self.settings.image_width,
                height=self.settings.image_height,
                fov_deg=self.settings.fov_deg,
                depth=self.settings.camera_height_m,
            ),
        )

    def _initial_joint_positions(self) -> Sequence[float]:
        return self.settings.initial_joint_positions

    def prismatic_position(self) -> float:
        return float(self.client.getJointState(self.body, self.prismatic_index)[0])

    def kinematic_eye(self, q: np.ndarray) -> np.ndarray:
        return self.arm.fk(np.asarray(q, dtype=float))

    def measured_eye(self) -> np.ndarray:
        return self.end_effector()

    def _link_lengths(self) -> list[float]:
        return list(self.arm.link_lengths)
