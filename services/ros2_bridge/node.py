"""The bridge node: pinnbot's keys on one side, rmw_zenoh's on the other, on one Zenoh session.

    pinnbot → ROS   joint_states(r)  → /r/joint_states        sensor_msgs/JointState (/joint_states
                                       when the bridge shows one robot); /tf, /clock
                    description(r)   → /robot_description, /tf_static (`robot_state`)
                    camera_image(r)  → /r/camera/image_raw    sensor_msgs/Image (rgb8)
                                       /r/camera/camera_info  sensor_msgs/CameraInfo (its intrinsics)
                    detections(r)    → /r/detections          geometry_msgs/PointStamped (per object)
                    joint_targets(r) → /r/joint_trajectory    trajectory_msgs/JointTrajectory (1 point)
    ROS → pinnbot   /r/ik_goal PoseStamped → pinnbot/pinn/ik → /r/ik_solution JointState
                    /compute_ik GetPositionIK → pinnbot/pinn/ik_api (`compute_ik`)
                    /<controller>/follow_joint_trajectory → joint_targets(r) (`action`)
    ROS robot       ros_joint_states_topic → joint_states(R); /R/camera/image_raw + camera_info →
                    camera_image(R); joint_targets(R) → /<controller>/commands Float64MultiArray;
                    description(R) answered as sim_robot answers it (`ros_driven`)

Every ROS endpoint has its rmw_zenoh liveliness token (and the node its own), so `ros2 node list`
and `ros2 topic list` show them. A sample that does not decode (bad CDR, bad JSON, wrong sizes) is
dropped and counted under its key's kind in the service stats; callbacks never raise.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Self

import zenoh

from services.common import keys
from services.common.codec import decode, encode, to_bytes
from services.common.messages import Detection, IKResponse, ImageHeader, JointState, JointTarget
from services.common.runtime import ServiceRuntime
from services.ros2_bridge import convert, ros_keys
from services.ros2_bridge.action import start_actions
from services.ros2_bridge.compute_ik import ComputeIK
from services.ros2_bridge.config import Ros2BridgeSettings
from services.ros2_bridge.core import RosRobot, ik_request
from services.ros2_bridge.publisher import RosPublisher, undeclare
from services.ros2_bridge.robot_state import RobotState
from services.ros2_bridge.ros_driven import bridge_ros_robot
from services.ros2_bridge.wire import (
    CAMERA_INFO,
    IMAGE,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    POINT_STAMPED,
    POSE_STAMPED,
    Codec,
    WireError,
)

if TYPE_CHECKING:
    from services.common.messages import IKRequest

log = logging.getLogger(__name__)

SERVICE = "ros2_bridge"
IK_QUEUE = 8


class Ros2Bridge:
    def __init__(
        self, settings: Ros2BridgeSettings, session: zenoh.Session, runtime: ServiceRuntime
    ) -> None:
        self.s = settings
        self.session = session
        self.runtime = runtime
        self.codec = Codec(settings.distro)
        self.zid = str(session.info.zid())
        self._entity_id = 0
        self._entities: list[Any] = []
        self._joint_names: dict[str, list[str]] = {}
        self._current: dict[str, list[float]] = {}
        self.ros_robot = RosRobot(settings.ros_robot, settings.arm) if settings.ros_robot else None
        self._ik_queue: queue.Queue = queue.Queue(maxsize=IK_QUEUE)
        self._ik_thread: threading.Thread | None = None
        self._querier: zenoh.Querier | None = None
        self._stop = threading.Event()
        shown = {*settings.robots, *([settings.ros_robot] if settings.ros_robot else [])}
        self.one_robot = len(shown) == 1
        """One robot shown to ROS: its joint states and description at the root (`/joint_states`,
        `/robot_description`), its tf frames unprefixed."""
        self.robot_state: RobotState | None = None
        self.actions: dict = {}  # robot → its `action.TrajectoryAction`
        self.local_ik: Callable[[IKRequest], IKResponse] | None = None
        """pinn's solver, where `/compute_ik` runs in pinn's process (`services.pinn.
        ros_compute_ik`); None here: the bridge asks pinn over the bus."""

    # ------------------------------------------------------------ the ROS graph

    def _next_entity(self) -> int:
        self._entity_id += 1
        return self._entity_id

    def _token(self, kind: str, topic: str, type_name: str, qos: str) -> str:
        s = self.s
        return ros_keys.endpoint_token(
            s.domain_id,
            self.zid,
            0,
            self._next_entity(),
            kind,
            s.node_name,
            topic,
            type_name,
            self.codec.type_hash(type_name),
            qos,
            namespace=s.namespace,
        )

    def _key(self, topic: str, type_name: str) -> str:
        return ros_keys.topic_key(
            self.s.domain_id, topic, type_name, self.codec.type_hash(type_name)
        )

    def ros_publisher(
        self,
        topic: str,
        type_name: str,
        qos: str = ros_keys.QOS_DEFAULT,
        express: bool = False,
        cache_depth: int | None = None,
    ) -> RosPublisher:
        """`cache_depth`: a TRANSIENT_LOCAL publisher keeping its last samples for late
        subscribers (its `qos` must say so: `ros_keys.QOS_LATCHED`)."""
        topic = ros_keys.fully_qualified(self.s.namespace, topic)
        pub = RosPublisher(
            self.session,
            self.codec,
            self._key(topic, type_name),
            self._token(ros_keys.PUBLISHER, topic, type_name, qos),
            express,
            cache_depth,
        )
        self._entities.append(pub)
        return pub

    def ros_subscriber(
        self, topic: str, type_name: str, kind: str, handler: Callable[[Any], None]
    ) -> None:
        """Subscribe to a ROS topic; `handler` gets the deserialized message. Bad CDR and any
        error of the handler are dropped and counted under `kind`."""
        topic = ros_keys.fully_qualified(self.s.namespace, topic)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = self.codec.deserialize(to_bytes(sample.payload), type_name)
                handler(message)
            except (WireError, ValueError) as exc:
                self.runtime.drops.drop(kind, str(exc))
            except Exception as exc:  # noqa: BLE001 - a callback must never raise
                self.runtime.drops.drop(kind, f"{type(exc).__name__}: {exc}")

        self._entities.append(
            self.session.declare_subscriber(
                self._key(topic, type_name), zenoh.handlers.Callback(on_sample, indirect=False)
            )
        )
        self._entities.append(
            self.session.liveliness().declare_token(
                self._token(ros_keys.SUBSCRIPTION, topic, type_name, ros_keys.QOS_DEFAULT)
            )
        )

    def pinnbot_subscriber(
        self, key: str, handler: Callable[[zenoh.Sample], None], kind: str
    ) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                handler(sample)
            except Exception as exc:  # noqa: BLE001 - a callback must never raise
                self.runtime.drops.drop(kind, f"{type(exc).__name__}: {exc}")

        self._entities.append(
            self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
        )

    # ------------------------------------------------------------ lifecycle

    def start(self) -> Ros2Bridge:
        s = self.s
        self._entities.append(
            self.session.liveliness().declare_token(
                ros_keys.node_token(s.domain_id, self.zid, 0, s.node_name, s.namespace)
            )
        )
        self._querier = self.session.declare_querier(
            keys.PINN_IK, timeout=s.ik_timeout_s, consolidation=zenoh.ConsolidationMode.NONE
        )
        self.robot_state = RobotState(self, [r for r in s.robots if r != s.ros_robot]).start()
        for robot in s.robots:
            self._bridge_out(robot, ros_driven=robot == s.ros_robot)
        if s.ros_robot:
            bridge_ros_robot(self, s.ros_robot)
        if s.compute_ik_host == "bridge":  # else pinn serves it (services.pinn.ros_compute_ik)
            ComputeIK(self, [r for r in s.robots if r != s.ros_robot]).start()
        self.actions = start_actions(self)
        self._ik_thread = threading.Thread(target=self._ik_worker, name="ik-goals", daemon=True)
        self._ik_thread.start()
        log.info(
            "ros2_bridge %s (domain %d, %s) for %s%s",
            s.node_name,
            s.domain_id,
            s.distro,
            s.robots,
            f", ROS robot {s.ros_robot}" if s.ros_robot else "",
        )
        return self

    def close(self) -> None:
        self._stop.set()
        if self.robot_state is not None:
            self.robot_state.close()
        if self._ik_thread is not None:
            self._ik_thread.join(timeout=self.s.ik_timeout_s + 1.0)
        for entity in reversed(self._entities):
            undeclare(entity)
        self._entities.clear()
        undeclare(self._querier)
        self._querier = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ pinnbot → ROS

    def _bridge_out(self, robot: str, ros_driven: bool) -> None:
        if not ros_driven:  # a ROS-driven robot's joint states and camera are ROS's already
            js_pub = self.ros_publisher(
                ros_keys.joint_states(robot, self.one_robot), JOINT_STATE, express=True
            )
            self.pinnbot_subscriber(
                keys.joint_states(robot),
                lambda sample: self._on_joint_state(robot, js_pub, sample),
                "joint_states",
            )
            image_pub = self.ros_publisher(
                ros_keys.camera_image(robot), IMAGE, ros_keys.QOS_SENSOR_DATA, express=True
            )
            info_pub = self.ros_publisher(
                ros_keys.camera_info(robot), CAMERA_INFO, ros_keys.QOS_SENSOR_DATA
            )
            self.pinnbot_subscriber(
                keys.camera_image(robot),
                lambda sample: self._on_image(robot, image_pub, info_pub, sample),
                "camera_image",
            )
        det_pub = self.ros_publisher(ros_keys.detections(robot), POINT_STAMPED)
        self.pinnbot_subscriber(
            keys.detections(robot), lambda sample: self._on_detection(det_pub, sample), "detections"
        )
        traj_pub = self.ros_publisher(ros_keys.joint_trajectory(robot), JOINT_TRAJECTORY)
        self.pinnbot_subscriber(
            keys.joint_targets(robot),
            lambda sample: self._on_target(robot, traj_pub, sample),
            "joint_targets",
        )
        solution_pub = self.ros_publisher(ros_keys.ik_solution(robot), JOINT_STATE)
        self.ros_subscriber(
            ros_keys.ik_goal(robot),
            POSE_STAMPED,
            "ik_goal",
            lambda goal: self._on_ik_goal(robot, solution_pub, goal),
        )

    def _on_joint_state(self, robot: str, pub: RosPublisher, sample: zenoh.Sample) -> None:
        t0 = time.perf_counter()
        state = decode(JointState, sample.payload, "joint_states", self.runtime.drops)
        if state is None:
            return
        if state.robot != robot:
            self.runtime.count("joint_states_other_robot")
            return
        self._joint_names[robot] = list(state.name)
        self._current[robot] = list(state.position)
        pub.put(convert.joint_state(self.codec, state))
        self.runtime.count("joint_states")
        # The bridge's own share of the pinnbot → ROS latency (decode, convert, serialize, put).
        self.runtime.record_latency("joint_state_bridge", (time.perf_counter() - t0) * 1e3)
        self.robot_state.on_joint_state(state)  # /tf and /clock, after the joint state went out

    def _on_image(
        self, robot: str, pub: RosPublisher, info_pub: RosPublisher, sample: zenoh.Sample
    ) -> None:
        if sample.attachment is None:
            self.runtime.drops.drop("camera_image", "no ImageHeader attachment")
            return
        header = decode(ImageHeader, sample.attachment, "camera_image", self.runtime.drops)
        if header is None:
            return
        i = header.intrinsics
        try:
            message = convert.image(
                self.codec,
                to_bytes(sample.payload),
                i.width,
                i.height_px,
                header.stamp,
                f"{robot}_camera",
            )
        except WireError as exc:
            self.runtime.drops.drop("camera_image", str(exc))
            return
        info_pub.put(convert.camera_info(self.codec, i, header.stamp, f"{robot}_camera"))
        pub.put(message)
        self.runtime.count("images")

    def _on_detection(self, pub: RosPublisher, sample: zenoh.Sample) -> None:
        detection = decode(Detection, sample.payload, "detections", self.runtime.drops)
        if detection is None:
            return
        for point in convert.detection_points(self.codec, detection):
            pub.put(point)
        self.runtime.count("detections")

    def _on_target(self, robot: str, pub: RosPublisher, sample: zenoh.Sample) -> None:
        target = decode(JointTarget, sample.payload, "joint_targets", self.runtime.drops)
        if target is None:
            return
        pub.put(convert.joint_trajectory(self.codec, target, self._names(robot)))
        self.runtime.count("joint_trajectories")

    def _names(self, robot: str) -> list[str]:
        if self.ros_robot is not None and robot == self.ros_robot.robot:
            latest = self.ros_robot.latest
            return list(latest.name) if latest else []
        return self._joint_names.get(robot, [])

    # ------------------------------------------------------------ IK goals (a worker thread)

    def _on_ik_goal(self, robot: str, pub: RosPublisher, goal: Any) -> None:
        pose = convert.from_pose_stamped(goal)
        try:
            self._ik_queue.put_nowait((robot, pub, pose, convert.seconds(goal.header.stamp)))
        except queue.Full:
            self.runtime.count("ik_goals_busy")

    def _ik_worker(self) -> None:
        while not self._stop.is_set():
            try:
                robot, pub, pose, stamp = self._ik_queue.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self._solve(robot, pub, pose, stamp)
            except Exception as exc:  # noqa: BLE001 - one bad goal must not end the worker
                self.runtime.drops.drop("ik_goal", f"{type(exc).__name__}: {exc}")

    def _solve(self, robot: str, pub: RosPublisher, pose: Any, stamp: float) -> None:
        current = self._current_joints(robot)
        request = ik_request(robot, self.s.arm, pose, current, trace_id=f"ros-ik-{robot}")
        t0 = time.perf_counter()
        response = None
        for reply in self._querier.get(payload=encode(request)):
            if reply.ok is not None:
                response = IKResponse.model_validate_json(to_bytes(reply.ok.payload))
            break
        if response is None or not response.ok or not response.joint_positions:
            self.runtime.count("ik_failed")
            log.warning(
                "IK goal for %s not solved: %s", robot, response.error if response else "no answer"
            )
            return
        self.runtime.record_latency("ik_goal", (time.perf_counter() - t0) * 1e3)
        pub.put(
            convert.ik_solution(
                self.codec, stamp, robot, self._names(robot), response.joint_positions[0]
            )
        )
        self.runtime.count("ik_solutions")

    def _current_joints(self, robot: str) -> list[float] | None:
        if self.ros_robot is not None and robot == self.ros_robot.robot:
            latest = self.ros_robot.latest
            return list(latest.position) if latest else None
        return self._current.get(robot)


def run(settings: Ros2BridgeSettings, session: zenoh.Session, stop: threading.Event) -> None:
    """The bridge until `stop` is set."""
    with (
        ServiceRuntime(session, SERVICE, settings.instance) as runtime,
        Ros2Bridge(settings, session, runtime),
    ):
        runtime.freeze_startup_heap()
        stop.wait()
