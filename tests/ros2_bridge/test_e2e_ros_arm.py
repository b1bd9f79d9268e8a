"""The loop drives an arm only ROS knows: the embedded stack without sim_robot (pinn,
perception, orchestrator) and the bridge with `ros_robot=arm0`, and `bench.ros2_arm`, a simulated
arm whose only traffic is ROS's (zenoh-ros2-sdk): its joint states and camera in, forward
position controller commands out. Also: an SDK client's IK goal answered by the real pinn."""

from __future__ import annotations

import numpy as np
import pytest

from bench.common import ask, free_port
from bench.ros2_bridge import SERVICES, ros_arm
from services.common import keys
from services.common.bus import open_session
from services.common.messages import ServiceStats
from services.kinematics.planar2r import Planar2R
from services.ros2_bridge.msgdefs import write_msg_files
from services.stack.stack import EmbeddedStack
from tests.bus_helpers import stack_session_settings
from tests.ros2_bridge.test_e2e_sdk import lines_of, records, router_arg, sdk_peer

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ros2stack")
    env = {"PINNBOT_ROS2_BRIDGE_ROS_ROBOT": "arm0", "PINNBOT_ARM": "planar2r"}
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=tmp / "data",
        log_dir=tmp / "logs",
        env=env,
        services=SERVICES,
    ) as s:
        s.wait_ready(timeout=180)
        yield s


def test_the_loop_reaches_objects_with_a_ros_only_arm(stack) -> None:
    result = ros_arm(stack.router_endpoint, placements=2, seed=1)
    assert result["reached"] == 2, (result, stack.logs())
    assert result["commands"] > 0
    with open_session(stack_session_settings(stack)) as bus:
        bridge = ServiceStats.model_validate_json(ask(bus, keys.stats("ros2_bridge", "0")))
    # Every command the arm received came through the bridge; the bridge may have sent a few
    # more that were on their way when the arm closed its subscriber (the loop still had the
    # last images' detections in hand).
    in_flight = bridge.counters["ros_commands"] - result["commands"]
    assert bridge.counters["ros_images"] > 0 and 0 <= in_flight <= 5, (bridge.counters, result)
    assert bridge.dropped == {}


def test_an_sdk_ik_goal_is_answered_by_pinn(stack, tmp_path) -> None:
    msgs = write_msg_files(tmp_path / "msgs")
    peer = sdk_peer(
        [
            "goal",
            "--router",
            router_arg(stack.router_endpoint),
            "--msgs",
            str(msgs),
            "--x",
            "0.45",
            "--y",
            "0.35",
        ]
    )
    got = records(lines_of(peer, timeout=60))
    assert peer.returncode == 0, got
    solution = got[-1]
    assert np.linalg.norm(Planar2R().fk(np.asarray(solution["position"])) - [0.45, 0.35]) < 1e-3
