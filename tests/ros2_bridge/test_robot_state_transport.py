"""The robot as ROS sees it, on real Zenoh sessions (an in-process router on a free loopback
port): `robot_description` and `/tf_static` served to a late subscriber through the advanced
publisher's cache (the subscriber declared as rmw_zenoh declares a TRANSIENT_LOCAL one), `/tf`
as the arm moves, `/joint_states` at the root with one robot, `/clock` from the joint states'
stamps. sim_robot's part (its `description` answer, its joint states) is played by this test's
session with real `RobotDescription` / `JointState` messages."""

from __future__ import annotations

import queue
import time

import numpy as np
import pytest
import zenoh
import zenoh.ext

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import CameraIntrinsics, JointState, RobotDescription, ServiceStats
from services.common.runtime import ServiceRuntime
from services.kinematics.planar2r import Planar2R
from services.ros2_bridge import ros_keys
from services.ros2_bridge.config import Ros2BridgeSettings
from services.ros2_bridge.node import Ros2Bridge
from services.ros2_bridge.robot_model import WORLD, Transform, compose, planar_urdf
from services.ros2_bridge.wire import CLOCK, JOINT_STATE, STRING, TF_MESSAGE, Codec
from tests.conftest import wait_until

pytestmark = pytest.mark.transport

CODEC = Codec("jazzy")


def key(topic: str, type_name: str) -> str:
    return ros_keys.topic_key(0, topic, type_name, CODEC.type_hash(type_name))


def description(robot: str = "arm0", urdf: str = "") -> RobotDescription:
    return RobotDescription(
        robot=robot,
        arm="planar2r",
        link_lengths=[0.5, 0.4],
        joint_names=["joint1", "joint2"],
        joint_limits=[[-3.0, 3.0], [-3.0, 3.0]],
        camera=CameraIntrinsics(width=64, height_px=48, fx=50, fy=50, cx=32, cy=24, depth=0.3),
        urdf=urdf,
    )


@pytest.fixture
def sim(session):
    """sim_robot's `description` answers, one per robot the test gives."""
    queryables = []

    def describe(*described: RobotDescription) -> None:
        for d in described:
            queryables.append(
                session.declare_queryable(
                    keys.description(d.robot),
                    lambda q, d=d: q.reply(q.key_expr, encode(d)),
                )
            )

    yield describe
    for q in queryables:
        q.undeclare()


def start_bridge(router_endpoint: str, robots: list[str]):
    settings = Ros2BridgeSettings(
        zenoh_mode="client", zenoh_connect=[router_endpoint], robots=robots
    )
    session = open_session(settings)
    runtime = ServiceRuntime(session, "ros2_bridge").__enter__()
    bridge = Ros2Bridge(settings, session, runtime).start()

    def stop() -> None:
        bridge.close()
        runtime.__exit__(None, None, None)
        session.close()

    return bridge, stop


@pytest.fixture
def bridges(router_endpoint):
    stops = []

    def start(robots: list[str]) -> Ros2Bridge:
        bridge, stop = start_bridge(router_endpoint, robots)
        stops.append(stop)
        return bridge

    yield start
    for stop in reversed(stops):
        stop()


def late_transient_local(client_settings, key_expr: str) -> tuple[zenoh.Session, queue.Queue]:
    """A subscription as rmw_zenoh declares a TRANSIENT_LOCAL one (`rmw_subscription_data.cpp`):
    an advanced subscriber with history (late publishers detected, depth 1) and recovery."""
    session = open_session(client_settings)
    got: queue.Queue = queue.Queue()
    zenoh.ext.declare_advanced_subscriber(
        session,
        key_expr,
        lambda sample: got.put(sample.payload.to_bytes()),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True,
    )
    return session, got


def collect(session, key_expr: str) -> queue.Queue:
    got: queue.Queue = queue.Queue()
    session.declare_subscriber(key_expr, lambda sample: got.put(sample.payload.to_bytes()))
    return got


def stats(session) -> ServiceStats:
    reply = next(iter(session.get(keys.stats("ros2_bridge", "0"), timeout=2)))
    return ServiceStats.model_validate_json(reply.ok.payload.to_bytes())


def put_state(session, q: list[float], stamp: float, robot: str = "arm0") -> None:
    state = JointState(stamp=stamp, robot=robot, name=["joint1", "joint2"], position=q)
    session.put(keys.joint_states(robot), encode(state))


def transforms_of(raw: bytes) -> list[Transform]:
    message = CODEC.deserialize(raw, TF_MESSAGE)
    return [
        Transform(
            t.header.frame_id,
            t.child_frame_id,
            (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z),
            (
                t.transform.rotation.x,
                t.transform.rotation.y,
                t.transform.rotation.z,
                t.transform.rotation.w,
            ),
        )
        for t in message.transforms
    ]


def test_a_late_subscriber_gets_robot_description_through_the_cache(
    sim, bridges, client_settings, session
) -> None:
    sim(description())
    bridge = bridges(["arm0"])
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    wait_until(lambda: stats(session).counters.get("tf_static"), what="the description published")
    late, got = late_transient_local(client_settings, key("/robot_description", STRING))
    try:
        urdf = CODEC.deserialize(got.get(timeout=5), STRING).data
    finally:
        late.close()
    assert urdf == planar_urdf(description())
    tokens = [
        ros_keys.parse_endpoint_token(str(r.ok.key_expr))
        for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
        if r.ok is not None and "/MP/" in str(r.ok.key_expr)
    ]
    latched = {t["topic"]: t["qos"] for t in tokens if t["qos"] == ros_keys.QOS_LATCHED}
    # and the trajectory action's status, TRANSIENT_LOCAL as rcl_action's status QoS
    status = "/joint_trajectory_controller/follow_joint_trajectory/_action/status"
    assert set(latched) == {"/robot_description", "/tf_static", status}


def test_a_late_subscriber_gets_tf_static_with_the_world_and_fixed_joints(
    sim, bridges, client_settings, session
) -> None:
    sim(description())
    bridge = bridges(["arm0"])
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    wait_until(lambda: stats(session).counters.get("tf_static"), what="tf_static published")
    late, got = late_transient_local(client_settings, key("/tf_static", TF_MESSAGE))
    try:
        static = transforms_of(got.get(timeout=5))
    finally:
        late.close()
    assert {(t.parent, t.child) for t in static} == {(WORLD, "base_link"), ("tool", "camera_link")}
    base = next(t for t in static if t.child == "base_link")
    assert base.translation == (0.0, 0.0, 0.35)  # sim_robot's link plane: camera 0.3 + tool 0.05


def test_tf_arrives_as_the_arm_moves_and_composes_to_the_fk(sim, bridges, session) -> None:
    sim(description())
    bridge = bridges(["arm0"])
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    static = bridge.robot_state.model("arm0").static_transforms()
    tf = collect(session, key("/tf", TF_MESSAGE))
    wait_until(
        lambda: put_state(session, [0.0, 0.0], time.time()) or not tf.empty(),
        what="the first /tf",
    )
    arm = Planar2R(0.5, 0.4)
    for q in ([0.3, 0.5], [0.6, -0.4], [1.2, 1.0]):
        put_state(session, q, time.time())
        deadline = time.monotonic() + 5
        while True:  # the /tf of this state (earlier ones may still be queued)
            camera = compose([*static, *transforms_of(tf.get(timeout=5))], WORLD, "camera_link")
            if np.allclose(camera[:2, 3], arm.fk(np.asarray(q)), atol=1e-9):
                break
            assert time.monotonic() < deadline, f"no /tf for {q}"
        assert abs(camera[2, 3] - 0.3) < 1e-9


def test_joint_states_at_the_root_with_one_robot(bridges, session) -> None:
    bridges(["arm0"])
    states = collect(session, key("/joint_states", JOINT_STATE))
    raw = wait_until(
        lambda: put_state(session, [0.25, 1.5], 100.0) or (not states.empty() and states.get()),
        what="/joint_states",
    )
    message = CODEC.deserialize(raw, JOINT_STATE)
    assert message.name == ["joint1", "joint2"] and message.position.tolist() == [0.25, 1.5]
    topics = {
        ros_keys.parse_endpoint_token(str(r.ok.key_expr))["topic"]
        for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
        if r.ok is not None and "/MP/" in str(r.ok.key_expr)
    }
    assert "/joint_states" in topics and "/arm0/joint_states" not in topics
    assert {"/robot_description", "/tf", "/tf_static", "/clock"} <= topics


def test_several_robots_are_namespaced_with_prefixed_frames(sim, bridges, session) -> None:
    sim(description("arm0"), description("arm1"))
    bridge = bridges(["arm0", "arm1"])
    assert bridge.robot_state.wait_described(["arm0", "arm1"], timeout=10)
    states = collect(session, key("/arm1/joint_states", JOINT_STATE))
    tf = collect(session, key("/tf", TF_MESSAGE))
    wait_until(
        lambda: put_state(session, [0.1, 0.2], time.time(), robot="arm1") or not states.empty(),
        what="/arm1/joint_states",
    )
    frames = transforms_of(tf.get(timeout=5))
    assert {t.child for t in frames} == {"arm1/link1", "arm1/link2", "arm1/tool"}
    topics = {
        ros_keys.parse_endpoint_token(str(r.ok.key_expr))["topic"]
        for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
        if r.ok is not None and "/MP/" in str(r.ok.key_expr)
    }
    assert {"/arm0/robot_description", "/arm1/robot_description", "/arm0/joint_states"} <= topics
    assert "/joint_states" not in topics and "/robot_description" not in topics


def test_clock_follows_the_joint_state_stamps_and_never_goes_back(bridges, session) -> None:
    bridges(["arm0"])
    clock = collect(session, key("/clock", CLOCK))
    wait_until(lambda: put_state(session, [0.0, 0.0], 50.0) or not clock.empty(), what="/clock")
    while not clock.empty():
        clock.get()
    for stamp in (51.25, 51.0, 52.5):  # 51.0 is older than 51.25: no tick
        put_state(session, [0.0, 0.0], stamp)
    ticks = [CODEC.deserialize(clock.get(timeout=5), CLOCK).clock for _ in range(2)]
    assert [(c.sec, c.nanosec) for c in ticks] == [(51, 250_000_000), (52, 500_000_000)]
    time.sleep(0.2)
    assert clock.empty()


def test_a_description_whose_urdf_is_broken_is_dropped_and_counted(sim, bridges, session) -> None:
    sim(description(urdf="<robot><link name='a'/><link name='b'/></robot>"))
    bridge = bridges(["arm0"])
    wait_until(
        lambda: stats(session).dropped.get("description", 0) >= 1, what="the bad URDF counted"
    )
    assert bridge.robot_state.model("arm0") is None
    states = collect(session, key("/joint_states", JOINT_STATE))  # and the bridge goes on
    wait_until(
        lambda: put_state(session, [0.1, 0.2], 1.0) or not states.empty(), what="/joint_states"
    )


def test_joint_names_the_urdf_lacks_get_no_tf_and_the_same_description_is_not_sent_again(
    sim, bridges, session
) -> None:
    sim(description())
    bridge = bridges(["arm0"])
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    tf = collect(session, key("/tf", TF_MESSAGE))
    wait_until(
        lambda: put_state(session, [0.0, 0.0], time.time()) or not tf.empty(), what="the first /tf"
    )
    stranger = JointState(stamp=time.time(), robot="arm0", name=["hip", "knee"], position=[0, 0])
    for _ in range(20):  # sim_robot runs another arm now, say
        session.put(keys.joint_states("arm0"), encode(stranger))
    wait_until(
        lambda: stats(session).counters.get("tf_joint_names_unknown", 0) >= 20,
        what="the strange joint states counted",
    )
    time.sleep(1.5)  # the bridge asks sim_robot again (once a second at most): the same robot
    counters = stats(session).counters
    assert counters["tf_static"] == 1  # robot_description and /tf_static were sent once only
    while not tf.empty():
        assert {t.child for t in transforms_of(tf.get())} == {"link1", "link2", "tool"}
