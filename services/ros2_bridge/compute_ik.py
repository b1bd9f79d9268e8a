"""`/compute_ik` (`moveit_msgs/srv/GetPositionIK`, the service MoveIt's move_group offers),
answered by pinn's IK over the bus (`pinnbot/pinn/ik_api`, the key for everything but the loop),
or, hosted in pinn's own process (`compute_ik_host` `pinn`: `services.pinn.ros_compute_ik`), by
its solver there with no bus between (the host's `local_ik`).

The request, read as MoveIt's kinematics service reads it:

    ik_request.group_name        a robot id of the bridge, or the arm's name (`ARM`: planar2r,
                                 kuka_iiwa, ...) when the bridge shows one robot; else
                                 INVALID_GROUP_NAME
    ik_request.pose_stamped      the goal: its frame the robot's root link (prefixed as on /tf
                                 with several robots), `world`, or empty (the model frame, the
                                 root); any other frame FRAME_TRANSFORM_FAILURE (no tf lookups)
    ik_request.ik_link_name      empty or the IK's tip (the description's tip link; the planar
                                 arm's `tool`); any other link INVALID_LINK_NAME (as are
                                 `ik_link_names` / `pose_stamped_vector`, which name several tips)
    ik_request.robot_state       its joint_state is the seed (joints it does not name: where the
                                 arm is now)
    ik_request.avoid_collisions  pinn's `avoid_collisions` (spatial arms: itself, the table, the
                                 robot's obstacles)
    ik_request.timeout           how long pinn has (0: `IK_TIMEOUT_S`); no answer in time:
                                 TIMED_OUT

The response: `solution.joint_state` (the chain's joints by their URDF names) and
`error_code.val` from moveit_msgs/msg/MoveItErrorCodes: SUCCESS, NO_IK_SOLUTION (pinn's
answer unreachable or colliding), FAILURE (pinn refused the request: `error_code.message` says
why), and the refusals above; `error_code.source` is the bridge's node name.

pinn solves in the robot's base frame: a `world` pose is moved there by the base's position
(robot_state's world → root transform, which turns by nothing). The planar arm takes the pose's
(x, y) only (its tool's point); a spatial arm the pose, its orientation too (a zero quaternion:
position only).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from services.common import keys
from services.common.codec import encode, to_bytes
from services.common.messages import IKRequest, IKResponse, Pose
from services.kinematics import arms
from services.ros2_bridge import convert
from services.ros2_bridge.interfaces import default
from services.ros2_bridge.publisher import undeclare
from services.ros2_bridge.robot_model import WORLD, RobotModel
from services.ros2_bridge.service import Request, declare_service
from services.ros2_bridge.wire import GET_POSITION_IK, JOINT_STATE

if TYPE_CHECKING:
    from services.ros2_bridge.node import Ros2Bridge

log = logging.getLogger(__name__)

SERVICE_NAME = "compute_ik"
QUERIERS = 8
"""Distinct request timeouts that get a querier of their own (each declared once)."""

# moveit_msgs/msg/MoveItErrorCodes (ros2 branch)
SUCCESS = 1
FAILURE = 99999
TIMED_OUT = -6
INVALID_GROUP_NAME = -15
INVALID_LINK_NAME = -18
FRAME_TRANSFORM_FAILURE = -21
NO_IK_SOLUTION = -31


@dataclass(frozen=True)
class Refused:
    code: int
    message: str


@dataclass(frozen=True)
class Query:
    robot: str
    model: RobotModel
    request: IKRequest
    timeout_s: float


def resolve(
    message: Any,
    models: dict[str, RobotModel | None],
    arm: str,
    one_robot: bool,
    current: dict[str, list[float]],
    default_timeout_s: float,
) -> Query | Refused:
    """The pinn query a GetPositionIK request is, or the MoveIt error code that refuses it."""
    ik = message.ik_request
    group = ik.group_name
    if group in models:
        robot = group
    elif group == arm and one_robot and len(models) == 1:
        robot = next(iter(models))
    else:
        return Refused(INVALID_GROUP_NAME, f"no group {group!r}: the groups are {sorted(models)}")
    model = models[robot]
    if model is None:
        return Refused(FAILURE, f"robot {robot} has not been described yet")
    if list(ik.ik_link_names) or list(ik.pose_stamped_vector):
        return Refused(INVALID_LINK_NAME, "one tip only: ik_link_names are not supported")
    if ik.ik_link_name not in ("", model.tip, model.prefix + model.tip):
        return Refused(INVALID_LINK_NAME, f"link {ik.ik_link_name!r} is not the tip {model.tip!r}")
    frame = ik.pose_stamped.header.frame_id.lstrip("/")
    p, q = ik.pose_stamped.pose.position, ik.pose_stamped.pose.orientation
    position = np.array([p.x, p.y, p.z], dtype=float)
    if frame == WORLD:
        position = position - np.asarray(model.base.translation)
    elif frame not in ("", model.root):
        return Refused(
            FRAME_TRANSFORM_FAILURE, f"frame {frame!r} is neither {model.root!r} nor world"
        )
    quaternion = np.array([q.x, q.y, q.z, q.w], dtype=float)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quaternion))):
        return Refused(FAILURE, "the pose has a non-finite value")
    seed = _seed(ik.robot_state.joint_state, model.joint_names, current.get(robot))
    timeout = convert.seconds(ik.timeout)
    timeout_s = min(timeout if timeout > 0 else default_timeout_s, 30.0)
    trace = f"ros-compute-ik-{robot}"
    if arms.is_planar(arm):
        request = IKRequest(
            robot=robot, targets=[list(position[:2])], joint_positions=seed, trace_id=trace
        )
    else:
        norm = float(np.linalg.norm(quaternion))
        orientation = list(quaternion / norm) if norm > 1e-9 else None
        request = IKRequest(
            robot=robot,
            poses=[Pose(position=list(position), orientation=orientation)],
            joint_positions=seed,
            avoid_collisions=bool(ik.avoid_collisions),
            trace_id=trace,
        )
    return Query(robot, model, request, timeout_s)


def _seed(
    joint_state: Any, names: tuple[str, ...], current: list[float] | None
) -> list[float] | None:
    given = dict(zip(joint_state.name, (float(v) for v in joint_state.position)))
    if current is not None and len(current) != len(names):
        current = None
    if not given:
        return current
    base = current if current is not None else [0.0] * len(names)
    seed = [given.get(n, base[i]) for i, n in enumerate(names)]
    return seed if all(math.isfinite(v) for v in seed) else current


def _ask(timeout_s: float) -> dict:
    """How the bridge asks pinn: no consolidation (the answer handed over as it arrives),
    express (sent at once, not batched); at the default priority, below the loop's IK queries."""
    return {
        "timeout": timeout_s,
        "consolidation": zenoh.ConsolidationMode.NONE,
        "express": True,
    }


def _parsed(reply: zenoh.Reply) -> IKResponse | None:
    """pinn's answer in a reply; None for Zenoh's `Timeout` (pinn did not answer in time)."""
    if reply.ok is not None:
        try:
            return IKResponse.model_validate_json(to_bytes(reply.ok.payload))
        except ValueError as exc:
            return IKResponse(ok=False, error=f"unreadable IK answer: {exc}")
    error = to_bytes(reply.err.payload)
    if error == b"Timeout":
        return None
    return IKResponse(ok=False, error=error.decode(errors="replace")[:200])


def outcome(response: IKResponse | None) -> tuple[int, str, list[float] | None]:
    """(error code, message, joints) of pinn's answer (None: none came in time)."""
    if response is None:
        return TIMED_OUT, "pinn did not answer in time", None
    if not response.ok:
        return FAILURE, response.error or "pinn refused the request", None
    if not response.joint_positions or (response.reachable and not response.reachable[0]):
        reason = response.reason[0] if response.reason and response.reason[0] else "unreachable"
        return NO_IK_SOLUTION, f"no IK solution: {reason}", None
    return SUCCESS, "", list(response.joint_positions[0])


class ComputeIK:
    """The service's handler, run on the Zenoh thread that received the request (`workers=0`):
    it resolves the request, asks pinn with a reply callback and returns; the ROS reply goes out
    from the callback that gets pinn's answer (or its end: no answer, TIMED_OUT). No thread
    between ROS's query and pinn's, none between pinn's answer and the reply: each hand-over
    cost a wake-up of another thread, more than the work itself under load."""

    def __init__(self, bridge: Ros2Bridge, robots: list[str]) -> None:
        self.bridge = bridge
        self.robots = list(robots)
        self._queriers: dict[float, zenoh.Querier] = {}
        self._lock = threading.Lock()

    def start(self) -> ComputeIK:
        if self.robots and self.bridge.s.compute_ik:
            self.bridge._entities.append(self)  # before the service: undeclared after it
            if self.bridge.local_ik is None:
                self._querier(self.bridge.s.ik_timeout_s)
            declare_service(
                self.bridge,
                SERVICE_NAME,
                GET_POSITION_IK,
                self.handle,
                "compute_ik",
                workers=0,
                express=True,  # no sample of the bridge has to reach the client before this reply
            )
        return self

    def undeclare(self) -> None:
        with self._lock:
            queriers, self._queriers = list(self._queriers.values()), {}
        for querier in queriers:
            undeclare(querier)

    def _querier(self, timeout_s: float) -> zenoh.Querier | None:
        """The querier for pinn's API with this timeout (a querier's is fixed), declared once;
        None past `QUERIERS` distinct timeouts (those ask with `session.get`)."""
        key = round(timeout_s, 3)
        with self._lock:
            querier = self._queriers.get(key)
            if querier is None and len(self._queriers) < QUERIERS:
                querier = self.bridge.session.declare_querier(keys.PINN_IK_API, **_ask(key))
                self._queriers[key] = querier
            return querier

    def handle(self, request: Request) -> None:
        b = self.bridge
        resolved = resolve(
            request.message,
            {r: b.robot_state.model(r) if b.robot_state else None for r in self.robots},
            b.s.arm,
            b.one_robot,
            {r: b._current_joints(r) for r in self.robots},
            b.s.ik_timeout_s,
        )
        if isinstance(resolved, Refused):
            b.runtime.count(f"compute_ik_{resolved.code}")
            request.reply(self._response(resolved.code, resolved.message))
            return
        done = threading.Lock()  # pinn's first reply or the query's end, whichever comes first
        asked = time.perf_counter()

        def finish(answer: IKResponse | None) -> None:
            if not done.acquire(blocking=False):
                return
            try:
                answered = time.perf_counter()
                code, text, joints = outcome(answer)
                names = list(resolved.model.joint_names) if joints is not None else []
                request.reply(self._response(code, text, names, joints or []))
                b.runtime.count(f"compute_ik_{code}")
                if code == SUCCESS:  # the bridge's whole handling, pinn's part, and the rest
                    total = time.perf_counter() - request.received
                    b.runtime.record_latency("compute_ik", total * 1e3)
                    b.runtime.record_latency("compute_ik_pinn", (answered - asked) * 1e3)
                    b.runtime.record_latency("compute_ik_own", (total - answered + asked) * 1e3)
            except Exception as exc:  # noqa: BLE001 - a Zenoh callback never raises
                b.runtime.drops.drop("compute_ik", f"{type(exc).__name__}: {exc}")

        local = b.local_ik
        if local is not None:  # hosted in pinn's process: its solver, no bus between
            try:
                answer = local(resolved.request)
            except Exception as exc:  # noqa: BLE001 - a callback never raises
                answer = IKResponse(ok=False, error=f"{type(exc).__name__}: {exc}")
            finish(answer)
            return
        payload = encode(resolved.request)
        querier = self._querier(resolved.timeout_s)
        handler = zenoh.handlers.Callback(
            lambda reply: finish(_parsed(reply)), lambda: finish(None), indirect=False
        )
        try:
            if querier is not None:
                querier.get(handler, payload=payload)
            else:
                b.session.get(
                    keys.PINN_IK_API, handler, payload=payload, **_ask(resolved.timeout_s)
                )
        except Exception as exc:  # noqa: BLE001 - a closing session
            finish(IKResponse(ok=False, error=f"{type(exc).__name__}: {exc}"))

    def _response(self, code: int, text: str, names: list[str] | None = None, joints=()) -> Any:
        codec = self.bridge.codec
        store = codec.store
        state = default(
            store,
            JOINT_STATE,
            header=convert.header(codec, time.time(), ""),
            name=list(names or []),
            position=np.asarray(joints, dtype=np.float64),
        )
        return default(
            store,
            f"{GET_POSITION_IK}_Response",
            solution=default(store, "moveit_msgs/msg/RobotState", joint_state=state),
            error_code=default(
                store,
                "moveit_msgs/msg/MoveItErrorCodes",
                val=code,
                message=text,
                source=self.bridge.s.node_name,
            ),
        )
