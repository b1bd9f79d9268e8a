"""`/compute_ik` answered in pinn's own process (`PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST=pinn`).

The bridge's `/compute_ik` asks pinn over the bus: a ROS client's call crosses two hops, client →
bridge → pinn, each a wake-up of another process. Hosted here it crosses one: p50 1.48–3.31 ms
against 4.60–6.52 ms through the bridge, three pairs of runs in turn (`python -m
bench.ros2_compute_ik --host pinn|bridge`, the iiwa, load 1.5–2.2). The service is the bridge's own code
(`services.ros2_bridge.compute_ik`: the request read as MoveIt reads it, the error codes, the
rmw_zenoh wire) on pinn's session, with `local_ik` calling pinn's solver on the Zenoh thread
that received the query, as pinn answers its own IK queries.

The ROS side sees a node of its own, `<node_name>_ik`, offering `/compute_ik`; the bridge then
offers none (it reads the same setting). What the bridge's service takes from the bridge, this
host has: the ROS names of its settings (`Ros2BridgeSettings`, read from the same environment),
each robot's model from pinn's descriptions (`RobotModel.of`, as the bridge's `robot_state`), and
each robot's latest joint state (the seed for joints a request does not name), kept as bytes
and read only when a request needs it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from services.common import keys
from services.common.codec import decode, to_bytes
from services.common.messages import IKRequest, IKResponse, JointState, RobotDescription
from services.common.runtime import ServiceRuntime
from services.ros2_bridge import ros_keys
from services.ros2_bridge.compute_ik import ComputeIK
from services.ros2_bridge.config import Ros2BridgeSettings
from services.ros2_bridge.node import Ros2Bridge
from services.ros2_bridge.publisher import undeclare
from services.ros2_bridge.robot_model import RobotModel
from services.ros2_bridge.wire import Codec

log = logging.getLogger(__name__)

NODE_SUFFIX = "_ik"


class PinnComputeIK:
    """What `ComputeIK` takes from a bridge, in pinn's process."""

    _token = Ros2Bridge._token  # the same rmw_zenoh liveliness tokens
    _next_entity = Ros2Bridge._next_entity
    _key = Ros2Bridge._key

    def __init__(
        self,
        settings: Ros2BridgeSettings,
        session: zenoh.Session,
        runtime: ServiceRuntime,
        local_ik: Callable[[IKRequest], IKResponse],
        describe: Callable[[str], RobotDescription | None],
    ) -> None:
        self.s = settings.model_copy(update={"node_name": settings.node_name + NODE_SUFFIX})
        self.session = session
        self.runtime = runtime
        self.codec = Codec(settings.distro)
        self.zid = str(session.info.zid())
        self.local_ik = local_ik
        self._describe = describe
        self._entity_id = 0
        self._entities: list[Any] = []
        self.robots = [r for r in settings.robots if r != settings.ros_robot]
        shown = {*settings.robots, *([settings.ros_robot] if settings.ros_robot else [])}
        self.one_robot = len(shown) == 1
        self.robot_state = self  # `model(robot)`, as the bridge's RobotState answers it
        self._models: dict[str, tuple[RobotDescription, RobotModel | None]] = {}
        self._joints: dict[str, bytes] = {}
        self._lock = threading.Lock()

    def model(self, robot: str) -> RobotModel | None:
        """The robot's model from its newest description, remade only when that changes."""
        description = self._describe(robot)
        if description is None:
            return None
        with self._lock:
            known = self._models.get(robot)
        if known is not None and known[0] is description:
            return known[1]
        try:
            model = RobotModel.of(description, not self.one_robot)
        except (ValueError, OSError) as exc:
            self.runtime.drops.drop("description", f"robot {robot}: {exc}")
            model = None
        with self._lock:
            self._models[robot] = (description, model)
        return model

    def _current_joints(self, robot: str) -> list[float] | None:
        raw = self._joints.get(robot)
        if raw is None:
            return None
        state = decode(JointState, raw, "joint_states", self.runtime.drops)
        return list(state.position) if state is not None else None

    def start(self) -> PinnComputeIK:
        s = self.s
        self._entities.append(
            self.session.liveliness().declare_token(
                ros_keys.node_token(s.domain_id, self.zid, 0, s.node_name, s.namespace)
            )
        )
        for robot in self.robots:

            def keep(sample: zenoh.Sample, robot: str = robot) -> None:
                # 200 Hz a robot: kept as it came, decoded only by a request that needs it
                self._joints[robot] = to_bytes(sample.payload)

            self._entities.append(
                self.session.declare_subscriber(
                    keys.joint_states(robot), zenoh.handlers.Callback(keep, indirect=False)
                )
            )
        ComputeIK(self, self.robots).start()
        log.info(
            "/compute_ik hosted in pinn as ROS node %s (domain %d, %s) for %s",
            s.node_name,
            s.domain_id,
            s.distro,
            self.robots,
        )
        return self

    def close(self) -> None:
        for entity in reversed(self._entities):
            undeclare(entity)
        self._entities.clear()
