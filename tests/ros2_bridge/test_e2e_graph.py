"""The ROS graph the bridge shows is stable (issue 27's "graph flicker"): listed 20 times in a row
through zenoh-ros2-sdk's `ros2 topic list` / `ros2 service list` (one liveliness query per
entity kind, each listing) and 20 times through what rmw_zenoh's graph cache does (one
liveliness subscriber with history on `@ros2_lv/<domain>/**`), every listing has every topic and
service of the bridge, with its type. Both listers run at once, in processes of their own
(`sdk_peer.py list` / `graph`), so each connects and queries while the other is on the router.

The flicker seen (7, 0, 0, 0, 7, 7 topics) is not the bridge's: its tokens are declared once and
parsed by the SDK every time. What empties a listing while the tokens are alive is Zenoh 1.10's:
a `liveliness().get()` on a session that also has a liveliness subscriber on those tokens can
come back empty (the router's DeclareFinal overtakes the tokens the session's own routing
replies with from its cache; docs/capabilities/ros2-bridge.md, "The ROS graph"). Neither lister
here mixes the two."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.ros2_bridge import ros_keys
from services.ros2_bridge.msgdefs import write_msg_files
from tests.conftest import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

HERE = Path(__file__).resolve().parent
LISTINGS = 20

ACTION = "/joint_trajectory_controller/follow_joint_trajectory/_action"
TOPICS = {
    "/joint_states [sensor_msgs/msg/JointState]",
    "/robot_description [std_msgs/msg/String]",
    "/tf [tf2_msgs/msg/TFMessage]",
    "/tf_static [tf2_msgs/msg/TFMessage]",
    "/clock [rosgraph_msgs/msg/Clock]",
    "/arm0/camera/image_raw [sensor_msgs/msg/Image]",
    "/arm0/camera/camera_info [sensor_msgs/msg/CameraInfo]",
    "/arm0/detections [geometry_msgs/msg/PointStamped]",
    "/arm0/joint_trajectory [trajectory_msgs/msg/JointTrajectory]",
    "/arm0/ik_goal [geometry_msgs/msg/PoseStamped]",
    "/arm0/ik_solution [sensor_msgs/msg/JointState]",
    f"{ACTION}/feedback [control_msgs/action/FollowJointTrajectory_FeedbackMessage]",
    f"{ACTION}/status [action_msgs/msg/GoalStatusArray]",
}
SERVICES = {
    "/compute_ik [moveit_msgs/srv/GetPositionIK]",
    f"{ACTION}/send_goal [control_msgs/action/FollowJointTrajectory_SendGoal]",
    f"{ACTION}/cancel_goal [action_msgs/srv/CancelGoal]",
    f"{ACTION}/get_result [control_msgs/action/FollowJointTrajectory_GetResult]",
}


@pytest.fixture(scope="module")
def msgs(tmp_path_factory) -> Path:
    return write_msg_files(tmp_path_factory.mktemp("msgs"))


@pytest.fixture
def bridge(processes, router_endpoint):
    return processes(
        "services.ros2_bridge",
        {
            "PINNBOT_ZENOH_MODE": "client",
            "PINNBOT_ZENOH_CONNECT": router_endpoint,
            "PINNBOT_STALL_RESTART_S": "0",
        },
    )


def bridge_entities(session) -> set[str]:
    """`name [type]` of every endpoint token on the router (a session with no liveliness
    subscriber of its own: its query is answered by the router alone)."""
    out = set()
    for reply in session.liveliness().get("@ros2_lv/0/**", timeout=5.0):
        if reply.ok is None:
            continue
        try:
            token = ros_keys.parse_endpoint_token(str(reply.ok.key_expr))
        except ValueError:
            continue  # the node's own token
        out.add(f"{token['topic']} [{token['type']}]")
    return out


def lister(mode: str, router_endpoint: str, msgs: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            str(HERE / "sdk_peer.py"),
            mode,
            "--router",
            router_endpoint.removeprefix("tcp/"),
            "--msgs",
            str(msgs),
            "--count",
            str(LISTINGS),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def listings(proc: subprocess.Popen) -> list[dict]:
    try:
        out, _ = proc.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"the lister did not finish:\n{out}") from None
    assert proc.returncode == 0, out
    got = []
    for line in out.splitlines():
        try:
            got.append(json.loads(line))
        except ValueError:
            continue  # the SDK's own log lines
    return got


def test_every_listing_shows_every_bridged_topic_and_service(
    bridge, router_endpoint, msgs, session
) -> None:
    wait_until(
        lambda: bridge_entities(session) >= TOPICS | SERVICES,
        timeout=60,
        interval=0.5,
        what="every token of the bridge on the router",
    )
    assert bridge.alive(), bridge.log()
    procs = {mode: lister(mode, router_endpoint, msgs) for mode in ("list", "graph")}
    results = {mode: listings(proc) for mode, proc in procs.items()}
    for mode, got in results.items():
        assert len(got) == LISTINGS, (mode, got)
        counts = [(len(g["topics"]), len(g["services"])) for g in got]
        for i, g in enumerate(got):
            missing = (TOPICS - set(g["topics"])) | (SERVICES - set(g["services"]))
            assert not missing, (
                f"{mode} listing {i} of {LISTINGS} lacks {sorted(missing)}; counts {counts}"
            )
        # and nothing comes and goes: the same graph every time
        assert all(g["topics"] == got[0]["topics"] for g in got), (mode, counts)
        assert all(g["services"] == got[0]["services"] for g in got), (mode, counts)
    assert bridge.alive(), bridge.log()
