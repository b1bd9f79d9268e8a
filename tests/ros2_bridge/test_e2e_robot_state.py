"""The robot as a ROS user sees it, end to end: the real sim_robot process (the planar arm in
PyBullet), the bridge process, and zenoh-ros2-sdk subscribers in processes of their own
(`sdk_peer.py`), each started after the bridge published what it is asked for: a late
`robot_description` and `/tf_static` (TRANSIENT_LOCAL: the SDK queries the bridge's advanced
publisher caches), `/tf` and `/joint_states` (at the root: one robot) as the sim publishes them,
`/clock` from the sim's stamps."""

from __future__ import annotations

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.messages import RobotDescription, ServiceStats
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R
from services.ros2_bridge import ros_keys
from services.ros2_bridge.msgdefs import write_msg_files
from services.ros2_bridge.robot_model import WORLD, Transform, compose, planar_urdf
from tests.conftest import wait_until
from tests.ros2_bridge.test_e2e_sdk import lines_of, records, router_arg, sdk_peer

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]


@pytest.fixture(scope="module")
def msgs(tmp_path_factory):
    return write_msg_files(tmp_path_factory.mktemp("msgs"))


@pytest.fixture
def robot(processes, router_endpoint):
    """sim_robot and the bridge as processes; the bridge has published robot_description."""
    common = {
        "PINNBOT_ZENOH_MODE": "client",
        "PINNBOT_ZENOH_CONNECT": router_endpoint,
        "PINNBOT_STALL_RESTART_S": "0",
    }
    sim = processes("services.sim_robot", {**common, "PINNBOT_SIM_CAMERA_RATE_HZ": "2"})
    bridge = processes("services.ros2_bridge", common)
    with open_session(
        ServiceSettings(zenoh_mode="client", zenoh_connect=[router_endpoint])
    ) as session:

        def counters() -> dict:
            replies = list(session.get(keys.stats("ros2_bridge", "0"), timeout=1.0))
            if not replies or replies[0].ok is None:
                return {}
            return ServiceStats.model_validate_json(replies[0].ok.payload.to_bytes()).counters

        wait_until(
            lambda: counters().get("tf_static") and counters().get("tf", 0) > 5,
            timeout=60,
            interval=0.5,
            what=f"the bridge's tf; sim:\n{sim.log()}\nbridge:\n{bridge.log()}",
        )
        reply = next(iter(session.get(keys.description("arm0"), timeout=2)))
        yield RobotDescription.model_validate_json(reply.ok.payload.to_bytes())


def echo(router_endpoint: str, msgs, topic: str, type_name: str, count: int, qos=None) -> list:
    args = ["echo", "--router", router_arg(router_endpoint), "--msgs", str(msgs)]
    args += ["--topic", topic, "--type", type_name, "--count", str(count), "--timeout", "40"]
    if qos is not None:
        args += ["--qos", qos]
    peer = sdk_peer(args)
    got = records(lines_of(peer, timeout=60))
    assert peer.returncode == 0, got
    return got[1:]  # after its "ready" line


def frames(record: dict) -> list[Transform]:
    return [
        Transform(t["parent"], t["child"], tuple(t["xyz"]), tuple(t["xyzw"]))
        for t in record["transforms"]
    ]


def test_sdk_late_subscriber_gets_the_sims_robot_description(robot, router_endpoint, msgs) -> None:
    (message,) = echo(
        router_endpoint,
        msgs,
        "/robot_description",
        "std_msgs/msg/String",
        1,
        ros_keys.QOS_LATCHED,
    )
    assert message["data"] == planar_urdf(robot)  # sim_robot's geometry, as its description says
    assert '<joint name="joint1" type="revolute">' in message["data"]


def test_sdk_tf_and_late_tf_static_compose_to_the_sims_arm(robot, router_endpoint, msgs) -> None:
    (static,) = echo(
        router_endpoint, msgs, "/tf_static", "tf2_msgs/msg/TFMessage", 1, ros_keys.QOS_LATCHED
    )
    moving = echo(router_endpoint, msgs, "/tf", "tf2_msgs/msg/TFMessage", 3)
    states = echo(router_endpoint, msgs, "/joint_states", "sensor_msgs/msg/JointState", 1)
    assert states[0]["name"] == ["joint1", "joint2"]  # at the root, the URDF's joint names
    arm = Planar2R(*robot.link_lengths)
    for record in moving:
        parts = {t.child: t for t in frames(record)}
        assert set(parts) == {"link1", "link2", "tool"}
        camera = compose([*frames(static), *parts.values()], WORLD, "camera_link")
        # the camera eye at the sim's camera height, on a circle the two links can reach
        assert abs(camera[2, 3] - robot.camera.depth) < 1e-9
        assert arm.r_min - 1e-9 <= np.hypot(*camera[:2, 3]) <= arm.r_max + 1e-9


def test_sdk_clock_ticks_with_the_sims_stamps(robot, router_endpoint, msgs) -> None:
    ticks = echo(router_endpoint, msgs, "/clock", "rosgraph_msgs/msg/Clock", 3)
    stamps = [sec + nanosec * 1e-9 for sec, nanosec in (t["clock"] for t in ticks)]
    assert stamps == sorted(stamps) and stamps[-1] > stamps[0]
