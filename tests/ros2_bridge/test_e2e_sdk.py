"""The bridge process against zenoh-ros2-sdk, an rmw_zenoh implementation nobody here wrote: its
`zenoh-ros2 topic list -t` lists the bridged topics with their types, its subscriber receives
pinnbot's joint states, its publisher's IK goal is answered. The SDK runs in processes of its own
(`sdk_peer.py`, the CLI) with the message definitions handed over as files.

The IK queryable is a stand-in in this process answering with the analytic planar solution
(pinn's own IK is the loop bench's, `python -m bench.ros2_bridge`)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from services.common import keys
from services.common.codec import encode
from services.common.messages import IKRequest, IKResponse, JointState
from services.kinematics.planar2r import Planar2R
from services.ros2_bridge.msgdefs import write_msg_files
from services.ros2_bridge.wire import Codec
from tests.conftest import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

HERE = Path(__file__).resolve().parent
CLI = str(Path(sys.executable).parent / "zenoh-ros2")


@pytest.fixture(scope="module")
def msgs(tmp_path_factory) -> Path:
    return write_msg_files(tmp_path_factory.mktemp("msgs"))


@pytest.fixture
def bridge(processes, router_endpoint):
    p = processes(
        "services.ros2_bridge",
        {
            "PINNBOT_ZENOH_MODE": "client",
            "PINNBOT_ZENOH_CONNECT": router_endpoint,
            "PINNBOT_STALL_RESTART_S": "0",
        },
    )
    return p


def router_arg(endpoint: str) -> str:
    return endpoint.removeprefix("tcp/")


def sdk_peer(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(HERE / "sdk_peer.py"), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def lines_of(proc: subprocess.Popen, timeout: float) -> list[str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"sdk peer did not finish:\n{out}")
    return out.splitlines()


def records(lines: list[str]) -> list[dict]:
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except ValueError:
            continue  # the SDK's own log lines
    return out


def test_topic_list_shows_the_bridged_topics_with_types(bridge, router_endpoint) -> None:
    expected = {
        "/joint_states [sensor_msgs/msg/JointState]",  # at the root: the bridge shows one robot
        "/robot_description [std_msgs/msg/String]",
        "/tf [tf2_msgs/msg/TFMessage]",
        "/tf_static [tf2_msgs/msg/TFMessage]",
        "/clock [rosgraph_msgs/msg/Clock]",
        "/arm0/camera/image_raw [sensor_msgs/msg/Image]",
        "/arm0/detections [geometry_msgs/msg/PointStamped]",
        "/arm0/joint_trajectory [trajectory_msgs/msg/JointTrajectory]",
        "/arm0/ik_goal [geometry_msgs/msg/PoseStamped]",
        "/arm0/ik_solution [sensor_msgs/msg/JointState]",
    }

    def listed() -> set[str] | None:
        assert bridge.alive(), bridge.log()
        cmd = [
            CLI,
            "--router",
            router_arg(router_endpoint),
            "--timeout",
            "1.5",
            "--no-daemon",
            "topic",
            "list",
            "-t",
        ]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False).stdout
        shown = set(out.splitlines())
        return shown if expected <= shown else None

    wait_until(
        listed, timeout=30, interval=0.5, what="the bridged topics in `zenoh-ros2 topic list -t`"
    )


def test_sdk_subscriber_receives_pinnbot_joint_states(
    bridge, router_endpoint, msgs, session
) -> None:
    peer = sdk_peer(
        [
            "echo",
            "--router",
            router_arg(router_endpoint),
            "--msgs",
            str(msgs),
            "--count",
            "3",
            "--timeout",
            "40",
        ]
    )
    stop = threading.Event()

    def publish() -> None:  # sim_robot's part: pinnbot JSON joint states at 50 Hz
        i = 0
        while not stop.is_set():
            i += 1
            state = JointState(
                stamp=1000.0 + i * 0.02,
                robot="arm0",
                name=["joint1", "joint2"],
                position=[0.1 * i, -0.5],
            )
            session.put(keys.joint_states("arm0"), encode(state))
            stop.wait(0.02)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        got = records(lines_of(peer, timeout=60))
    finally:
        stop.set()
        thread.join()
    assert peer.returncode == 0, got
    ready, *states = got
    # The SDK computed the type hash from the definitions by itself: it is the bridge's.
    assert ready["type_hash"] == Codec("jazzy").type_hash("sensor_msgs/msg/JointState")
    assert len(states) == 3
    for s in states:
        assert s["name"] == ["joint1", "joint2"] and s["position"][1] == -0.5 and s["sec"] >= 1000


def test_sdk_goal_is_answered_with_an_ik_solution(bridge, router_endpoint, msgs, session) -> None:
    arm = Planar2R()
    asked: list[IKRequest] = []

    def answer(query) -> None:
        request = IKRequest.model_validate_json(query.payload.to_bytes())
        asked.append(request)
        q = arm.ik_analytic(np.asarray(request.targets[0]))
        query.reply(
            query.key_expr,
            encode(IKResponse(joint_positions=[[float(v) for v in q]], reachable=[True])),
        )

    queryable = session.declare_queryable(keys.PINN_IK, answer)
    try:
        peer = sdk_peer(
            [
                "goal",
                "--router",
                router_arg(router_endpoint),
                "--msgs",
                str(msgs),
                "--x",
                "0.5",
                "--y",
                "0.3",
                "--timeout",
                "40",
            ]
        )
        got = records(lines_of(peer, timeout=60))
    finally:
        queryable.undeclare()
    assert peer.returncode == 0, got
    ready, solution = got
    assert ready["type_hash"] == Codec("jazzy").type_hash("geometry_msgs/msg/PoseStamped")
    assert asked and asked[0].targets == [[0.5, 0.3]]
    assert np.allclose(arm.fk(np.asarray(solution["position"])), [0.5, 0.3], atol=1e-9)
    assert (solution["sec"], solution["nanosec"]) == (42, 7)  # the goal's stamp, carried over


def test_bad_settings_end_the_process_naming_the_field() -> None:
    env = {
        "PATH": "/usr/bin:/bin",
        "PYTHONPATH": str(HERE.parents[1]),
        "PINNBOT_ROS2_BRIDGE_DOMAIN_ID": "999",
    }
    done = subprocess.run(
        [sys.executable, "-m", "services.ros2_bridge"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=HERE.parents[1],
        check=False,
    )
    assert done.returncode == 2
    # named by the variable it was read from
    assert "PINNBOT_ROS2_BRIDGE_DOMAIN_ID" in done.stderr and "Traceback" not in done.stderr
