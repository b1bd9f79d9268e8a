"""The simulated world, pure (no Zenoh): the arm on its PyBullet multibody, the PID controller, the
command watchdog, the end-effector camera and the objects on the table.

`TableWorld` holds what every arm shares; `services.sim_robot.planar_world.ArmWorld` is the
paper's planar arm, and `services.sim_robot.spatial_world.SpatialArmWorld` the spatial arms
(`world_for(settings)` there picks by `settings.arm`). One `BulletClient(DIRECT)` per world;
never PyBullet's module-level connection. Not thread-safe: callers that share a world between
threads hold their own lock.

The watchdog counts sim time: with `watchdog_s` > 0 the arm holds where it is once no target has
been set for that long, so a caller stepping long after one `set_target` turns it off (0).
"""

from __future__ import annotations

import itertools
import math
import time
import uuid
from collections.abc import Sequence

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from services.common.messages import (
    CameraIntrinsics,
    ImageHeader,
    JointState,
    SceneObject,
    SceneState,
)
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.obstacles import ObstacleCell
from services.sim_robot.pid import JointPID, PIDGains
from services.sim_robot.scene import SceneError, TableScene, TextureBank, light_kwargs  # noqa: F401 - SceneError re-exported

TABLE_COLOR = (0.78, 0.78, 0.76, 1.0)
TABLE_THICKNESS = 0.02


class TableWorld(TableScene, ObstacleCell):
    """What every simulated arm shares: its BulletClient, the table and the objects on it, the PID
    with its watchdog stepped at a fixed dt, the end-effector camera and the scene's ground truth.

    A subclass loads its arm in `_load_arm` and says where its camera and end effector are; it
    sets `body`, `joint_indices` (the controlled joints, in `joint_names` order), `camera_link`
    with `camera_in_link` (the camera frame's 4×4 pose in that link's frame), `camera` (a
    `Camera`) and `passive` (joint index → (position, force) of the other movable joints, held
    by position motors)."""

    joint_names: tuple[str, ...] = ()
    arm_name: str = "planar2r"
    computed_torque: bool = False
    """Weight the PID's output by the joint-space mass matrix (see `JointPID.update`)."""

    def __init__(
        self,
        settings: SimRobotSettings,
        gains: PIDGains,
        lower: Sequence[float],
        upper: Sequence[float],
    ) -> None:
        self.settings = settings
        s = settings
        self.robot_id = s.robot_id
        self.dof = gains.n_joints
        self.dt = s.sim_dt
        self.sim_time = 0.0
        self.watchdog_s = s.watchdog_s
        self._lower = np.asarray(lower, dtype=float)
        self._upper = np.asarray(upper, dtype=float)
        self.pid = JointPID(gains, self._lower, self._upper)
        self._last_target_time = -math.inf
        self._holding = True
        self._objects: dict[str, tuple[int, SceneObject]] = {}
        self._visuals: dict[
            tuple[str, tuple[float, ...]], tuple[int, list[float], list[float]]
        ] = {}
        self.appearance = s.appearance()
        self._light = light_kwargs(self.appearance)
        self._object_ids = itertools.count(1)
        self._init_obstacles()
        self._image_counter = itertools.count(1)
        self._trace_prefix = f"{s.robot_id}-{uuid.uuid4().hex[:8]}"
        self.last_render_ms = 0.0
        self.use_feedforward = s.feedforward
        self.passive: dict[int, tuple[float, float]] = {}
        self.camera_in_link = np.eye(4)

        self.client = BulletClient(connection_mode=pybullet.DIRECT)
        try:
            self._build()
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------ set-up and tear-down

    def _build(self) -> None:
        c = self.client
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(self.dt)
        half = self.settings.table_half_size_m
        table_visual = c.createVisualShape(
            c.GEOM_BOX, halfExtents=[half, half, TABLE_THICKNESS / 2], rgbaColor=list(TABLE_COLOR)
        )
        self.table_id = c.createMultiBody(
            baseMass=0, baseVisualShapeIndex=table_visual, basePosition=[0, 0, -TABLE_THICKNESS / 2]
        )
        self._textures = TextureBank(c)
        if self.appearance.table_texture != "plain":
            self.set_appearance(self.appearance)
        self._load_arm()
        for j in range(-1, c.getNumJoints(self.body)):
            # No hidden damping: the PID alone decides how the joints move.
            c.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0)
        # The default velocity motors would fight the torque commands: switch them off.
        c.setJointMotorControlArray(
            self.body,
            self.joint_indices,
            c.VELOCITY_CONTROL,
            targetVelocities=[0.0] * self.dof,
            forces=[0.0] * self.dof,
        )
        for index, (position, force) in self.passive.items():
            c.setJointMotorControl2(
                self.body, index, c.POSITION_CONTROL, targetPosition=position, force=force
            )
        # Inverse dynamics takes every movable joint, in the body's order.
        self._movable = [
            j
            for j in range(c.getNumJoints(self.body))
            if c.getJointInfo(self.body, j)[2] != c.JOINT_FIXED
        ]
        self._controlled_slots = [self._movable.index(j) for j in self.joint_indices]
        self._rest = [self.passive.get(j, (0.0, 0.0))[0] for j in self._movable]
        self.intrinsics = self.camera.spec.intrinsics()
        self.reset_joints(self._initial_joint_positions())

    def _load_arm(self) -> None:
        raise NotImplementedError

    def _initial_joint_positions(self) -> Sequence[float]:
        raise NotImplementedError

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            if hasattr(self, "_textures"):
                self._textures.close()
            try:
                client.disconnect()
            except pybullet.error:
                pass
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ joints and control

    def reset_joints(self, q: Sequence[float]) -> None:
        """Teleport the arm to q at rest and hold it there (tests and benchmarks start from a pose)."""
        q = self._checked_joints(q, "position")
        q = np.clip(q, self._lower, self._upper)
        for index, value in zip(self.joint_indices, q):
            self.client.resetJointState(self.body, index, float(value), 0.0)
        for index, (position, _) in self.passive.items():
            self.client.resetJointState(self.body, index, position, 0.0)
        self.pid.reset(q)

    def set_target(self, q: Sequence[float]) -> np.ndarray:
        """Track the joint target q (`dof` finite angles, rad); answers the resolved in-limits target."""
        q = self._checked_joints(q, "position")
        self._last_target_time = self.sim_time
        if self._holding:
            self._holding = False
        return self.pid.set_target(q, self.joint_positions())

    def hold(self) -> None:
        """Stop where the arm is: the watchdog's action when targets stop coming."""
        self.pid.reset(self.joint_positions())
        self._holding = True

    @property
    def holding(self) -> bool:
        """True while the watchdog holds position (also before the first target)."""
        return self._holding

    @property
    def target(self) -> np.ndarray:
        return self.pid.target.copy()

    def step(self, n: int = 1) -> None:
        """Advance the simulation n steps of dt, running the controller and the watchdog each step."""
        c = self.client
        for _ in range(n):
            if (
                not self._holding
                and self.watchdog_s > 0
                and self.sim_time - self._last_target_time > self.watchdog_s
            ):
                self.hold()
            states = c.getJointStates(self.body, self.joint_indices)
            q = np.array([s[0] for s in states])
            q_dot = np.array([s[1] for s in states])
            effort = self.pid.update(
                q,
                q_dot,
                self.dt,
                self._feedforward if self.use_feedforward else None,
                self._mass_matrix if self.computed_torque else None,
            )
            c.setJointMotorControlArray(
                self.body, self.joint_indices, c.TORQUE_CONTROL, forces=effort.tolist()
            )
            c.stepSimulation()
            self.sim_time += self.dt
            self.count_contacts()

    def _all_movable(self, q: np.ndarray) -> list[float]:
        """Values for every movable joint: q at the controlled ones, the held positions elsewhere."""
        values = list(self._rest)
        for j, slot in enumerate(self._controlled_slots):
            values[slot] = float(q[j])
        return values

    def _feedforward(self, r: np.ndarray, r_dot: np.ndarray, r_ddot: np.ndarray) -> np.ndarray:
        """Inverse dynamics of the reference motion, the passive joints at rest where they are held."""
        rest = [0.0] * len(self._rest)
        velocity, acceleration = list(rest), list(rest)
        for j, slot in enumerate(self._controlled_slots):
            velocity[slot], acceleration[slot] = float(r_dot[j]), float(r_ddot[j])
        tau = self.client.calculateInverseDynamics(
            self.body, self._all_movable(r), velocity, acceleration
        )
        return np.array([tau[slot] for slot in self._controlled_slots])

    def _mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The controlled joints' block of the joint-space mass matrix at q."""
        full = np.array(self.client.calculateMassMatrix(self.body, self._all_movable(q)))
        return full[np.ix_(self._controlled_slots, self._controlled_slots)]

    def kinematic_eye(self, q: np.ndarray) -> np.ndarray:
        """Where the kinematics put the end effector at joints q, as `measured_eye` measures it."""
        raise NotImplementedError

    def measured_eye(self) -> np.ndarray:
        """The end effector in the simulation, in the coordinates `step_until_settled` compares."""
        raise NotImplementedError

    def step_until_settled(self, tolerance_m: float = 1e-3, timeout_s: float = 2.0) -> float | None:
        """Step until the end effector is within `tolerance_m` of the target's forward kinematics
        and the joints are at rest (|q̇| < 0.01 rad/s); the sim time that took, or None on timeout."""
        goal = self.kinematic_eye(self.target)
        started = self.sim_time
        while self.sim_time - started < timeout_s:
            self.step()
            if np.linalg.norm(self.measured_eye() - goal) <= tolerance_m and np.all(
                np.abs(self.joint_velocities()) < 0.01
            ):
                return self.sim_time - started
        return None

    def joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self.client.getJointStates(self.body, self.joint_indices)])

    @property
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of the controlled joints (rad)."""
        return self._lower.copy(), self._upper.copy()

    def joint_velocities(self) -> np.ndarray:
        return np.array([s[1] for s in self.client.getJointStates(self.body, self.joint_indices)])

    def joint_efforts(self) -> np.ndarray:
        """The torques applied during the last step (N·m)."""
        return self.pid.last_effort.copy()

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(eye xyz, 3×3 rotation whose columns are the camera frame's x, y, z axes), world frame."""
        state = self.client.getLinkState(self.body, self.camera_link, computeForwardKinematics=True)
        link_position = np.array(state[4])
        link_rotation = np.array(self.client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        rotation = link_rotation @ self.camera_in_link[:3, :3]
        return link_position + link_rotation @ self.camera_in_link[:3, 3], rotation

    def end_effector(self) -> np.ndarray:
        """World (x, y) of the end effector (the camera eye), from the simulated links."""
        return self.camera_pose()[0][:2].copy()

    def _joint_state_end_effector(self) -> np.ndarray:
        return self.end_effector()

    def joint_state(self, stamp: float | None = None) -> JointState:
        states = self.client.getJointStates(self.body, self.joint_indices)
        return JointState(
            stamp=time.time() if stamp is None else stamp,
            robot=self.robot_id,
            name=list(self.joint_names),
            position=[s[0] for s in states],
            velocity=[s[1] for s in states],
            effort=self.pid.last_effort.tolist(),
            end_effector=self._joint_state_end_effector().tolist(),
            holding=self._holding,
        )

    # ------------------------------------------------------------ camera

    def _intrinsics_at(self, eye: np.ndarray, rotation: np.ndarray) -> CameraIntrinsics:
        return self.intrinsics

    def render(self) -> tuple[np.ndarray, ImageHeader]:
        """(rgb H×W×3 uint8, ImageHeader with render stamps, a unique trace_id, the intrinsics and
        the joint positions the image was rendered at)."""
        q = self.joint_positions()
        eye, rotation = self.camera_pose()
        rgb, started, finished = self.camera.render(eye, rotation, self._light)
        self.last_render_ms = (finished - started) * 1000.0
        header = ImageHeader(
            stamp=finished,
            render_started=started,
            trace_id=f"{self._trace_prefix}-{next(self._image_counter)}",
            robot=self.robot_id,
            intrinsics=self._intrinsics_at(eye, rotation),
            joint_position=q.tolist(),
            arm=self.arm_name,
        )
        return rgb, header

    # ------------------------------------------------------------ scene

    def _link_lengths(self) -> list[float]:
        return []

    def scene_state(self) -> SceneState:
        return SceneState(
            robot=self.robot_id,
            joint_positions=self.joint_positions().tolist(),
            end_effector=self.end_effector().tolist(),
            objects=self.objects(),
            link_lengths=self._link_lengths(),
            appearance=self.appearance,
            obstacles=self.obstacle_set().obstacles,
            arm_contacts=self.arm_contacts,
        )

    # ------------------------------------------------------------ helpers

    def _checked_joints(self, q: Sequence[float], field: str) -> np.ndarray:
        try:
            arr = np.asarray(q, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{field}: not a list of numbers ({exc})") from None
        if arr.size != self.dof:
            raise ValueError(f"{field}: expected {self.dof} joint values, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{field}: joint values must be finite")
        return arr
