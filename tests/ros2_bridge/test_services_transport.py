"""`/compute_ik` and `follow_joint_trajectory` on real Zenoh sessions (an in-process router),
called as rmw_zenoh_cpp's client calls a service (`ros_client.py`): the bridge in this process;
for IK a real pinn node (in this process, a tiny model, as tests/pinn trains it; the sim's
`description` played by this test's session), for trajectories the real sim_robot process (the
planar arm in PyBullet)."""

from __future__ import annotations

import queue
import time

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import IKResponse, JointState, ServiceStats
from services.common.runtime import ServiceRuntime
from services.kinematics.planar2r import Planar2R
from services.ros2_bridge import compute_ik
from services.ros2_bridge.interfaces import default
from services.ros2_bridge.wire import GET_POSITION_IK, Codec
from tests.conftest import wait_until
from tests.ros2_bridge.ros_client import ActionClient, ServiceClient
from tests.ros2_bridge.test_robot_state_transport import description, start_bridge

pytestmark = [pytest.mark.transport, pytest.mark.timeout(180)]

CODEC = Codec("jazzy")
ACTION = "/joint_trajectory_controller/follow_joint_trajectory"


@pytest.fixture
def pinn(router_endpoint, tmp_path):
    from services.pinn.config import PinnSettings
    from services.pinn.node import PinnNode, registry_root
    from services.pinn.registry import Registry
    from tests.pinn.test_node import tiny_model_ids

    (model,) = tiny_model_ids(registry_root(tmp_path), 1)
    Registry(registry_root(tmp_path)).deploy("arm0", model)
    settings = PinnSettings(zenoh_connect=[router_endpoint], data_dir=tmp_path, bootstrap=False)
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as node,
    ):
        node.deploy("arm0", model)
        yield node


@pytest.fixture
def bridge(router_endpoint):
    bridge, stop = start_bridge(router_endpoint, ["arm0"])
    yield bridge
    stop()


def ik_call(client: ServiceClient, x: float, y: float, group="arm0", frame="world", timeout_s=5.0):
    s = CODEC.store
    ik = default(s, "moveit_msgs/msg/PositionIKRequest", group_name=group)
    ik.pose_stamped.header.frame_id = frame
    ik.pose_stamped.pose.position.x, ik.pose_stamped.pose.position.y = x, y
    ik.pose_stamped.pose.orientation.w = 1.0
    ik.timeout.sec, ik.timeout.nanosec = int(timeout_s), round(timeout_s % 1 * 1e9)
    return client.call(client.request(ik_request=ik))


def stats(session) -> ServiceStats:
    reply = next(iter(session.get(keys.stats("ros2_bridge", "0"), timeout=2)))
    return ServiceStats.model_validate_json(reply.ok.payload.to_bytes())


def test_compute_ik_is_answered_by_pinn(pinn, bridge, session) -> None:
    described = description()  # sim_robot's answer, played by this session
    session.declare_queryable(
        keys.description("arm0"), lambda q: q.reply(q.key_expr, encode(described))
    )
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    tokens = [
        str(r.ok.key_expr)
        for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
        if r.ok is not None and "/SS/" in str(r.ok.key_expr)
    ]
    (token,) = [t for t in tokens if "%compute_ik/" in t]
    assert token.endswith(
        f"/moveit_msgs::srv::dds_::GetPositionIK_/{CODEC.type_hash(GET_POSITION_IK)}/::,10:,:,:,,"
    )
    client = ServiceClient(session, CODEC, "/compute_ik", GET_POSITION_IK)
    answer = wait_until(lambda: _try(ik_call, client, 0.45, 0.35), timeout=20, what="IK")
    assert answer.error_code.val == compute_ik.SUCCESS, answer.error_code.message
    state = answer.solution.joint_state
    assert list(state.name) == ["joint1", "joint2"]
    assert np.linalg.norm(Planar2R().fk(np.asarray(state.position)) - [0.45, 0.35]) < 1e-3
    # the arm's name is its group too (one robot), and its base frame a frame
    assert ik_call(client, 0.3, -0.4, "planar2r", "base_link").error_code.val == 1

    bad = ik_call(client, 0.45, 0.35, group="manipulator")
    assert (
        bad.error_code.val == compute_ik.INVALID_GROUP_NAME
        and len(bad.solution.joint_state.name) == 0
    )
    far = ik_call(client, 2.0, 0.0)
    assert far.error_code.val == compute_ik.NO_IK_SOLUTION
    assert (
        ik_call(client, 0.4, 0.0, frame="map").error_code.val == compute_ik.FRAME_TRANSFORM_FAILURE
    )

    client.send(raw=b"\x00\x01\x00\x00garbage")  # malformed CDR: dropped, counted, bridge up
    wait_until(lambda: stats(session).dropped.get("compute_ik"), what="the drop counted")
    assert ik_call(client, 0.45, 0.35).error_code.val == compute_ik.SUCCESS


def test_compute_ik_hosted_in_pinn_answers_once_and_the_bridge_offers_none(
    router_endpoint, tmp_path, session, monkeypatch
) -> None:
    """`compute_ik_host` `pinn` (`PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST`, read by both): pinn's
    process serves `/compute_ik` as the ROS node `pinnbot_bridge_ik`, its solver called with no
    bus between; the bridge serves none, so a call gets exactly one reply; bad CDR is dropped
    and counted in pinn's stats, pinn answering on."""
    from services.pinn.config import PinnSettings
    from services.pinn.node import PinnNode, registry_root
    from services.pinn.registry import Registry
    from tests.pinn.test_node import tiny_model_ids

    monkeypatch.setenv("PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST", "pinn")
    # sim_robot's answer, played by this session; the tiny model's full circle, so that it fits
    described = description().model_copy(update={"joint_limits": [[-np.pi, np.pi]] * 2})
    session.declare_queryable(
        keys.description("*"),
        lambda q: q.reply(keys.description("arm0"), encode(described)),
    )
    (model,) = tiny_model_ids(registry_root(tmp_path), 1)
    Registry(registry_root(tmp_path)).deploy("arm0", model)
    settings = PinnSettings(zenoh_connect=[router_endpoint], data_dir=tmp_path, bootstrap=False)
    assert settings.ros2_compute_ik_host == "pinn"
    bridge, stop_bridge = start_bridge(router_endpoint, ["arm0"])
    try:
        assert bridge.s.compute_ik_host == "pinn"
        with (
            open_session(settings) as s,
            ServiceRuntime(s, "pinn") as runtime,
            PinnNode(s, runtime, settings) as node,
        ):
            node.deploy("arm0", model)
            tokens = wait_until(
                lambda: [
                    str(r.ok.key_expr)
                    for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0)
                    if r.ok is not None and "/SS/" in str(r.ok.key_expr)
                    if "%compute_ik/" in str(r.ok.key_expr)
                ],
                timeout=10,
                what="the /compute_ik token",
            )
            (token,) = tokens  # pinn's, none of the bridge's
            assert "/pinnbot_bridge_ik/" in token
            client = ServiceClient(session, CODEC, "/compute_ik", GET_POSITION_IK)
            answer = wait_until(lambda: _try(ik_call, client, 0.45, 0.35), timeout=20, what="IK")
            assert answer.error_code.val == compute_ik.SUCCESS, answer.error_code.message
            assert answer.error_code.source == "pinnbot_bridge_ik"
            state = answer.solution.joint_state
            assert list(state.name) == ["joint1", "joint2"]
            assert np.linalg.norm(Planar2R().fk(np.asarray(state.position)) - [0.45, 0.35]) < 1e-3
            replies = client.send(client.request(ik_request=_ik(0.4, 0.3)))
            replies.get(timeout=10)
            time.sleep(0.5)
            assert replies.empty()  # one reply: the bridge did not answer as well
            assert ik_call(client, 2.0, 0.0).error_code.val == compute_ik.NO_IK_SOLUTION

            client.send(raw=b"\x00\x01\x00\x00garbage")  # dropped, counted, pinn answering on
            wait_until(
                lambda: _pinn_stats(session).dropped.get("compute_ik"), what="the drop counted"
            )
            assert ik_call(client, 0.45, 0.35).error_code.val == compute_ik.SUCCESS
    finally:
        stop_bridge()


def _ik(x: float, y: float):
    ik = default(CODEC.store, "moveit_msgs/msg/PositionIKRequest", group_name="arm0")
    ik.pose_stamped.header.frame_id = "world"
    ik.pose_stamped.pose.position.x, ik.pose_stamped.pose.position.y = x, y
    ik.pose_stamped.pose.orientation.w = 1.0
    ik.timeout.sec = 5
    return ik


def _pinn_stats(session) -> ServiceStats:
    reply = next(iter(session.get(keys.stats("pinn", "0"), timeout=2)))
    return ServiceStats.model_validate_json(reply.ok.payload.to_bytes())


def test_compute_ik_times_out_when_pinn_does_not_answer(bridge, session) -> None:
    """The handler runs on Zenoh's thread and never waits there: a pinn that holds the query
    (Zenoh's `Timeout` at the request's timeout) and no pinn at all are TIMED_OUT; a pinn error
    reply is FAILURE; requests with more distinct timeouts than the bridge keeps queriers for
    are answered all the same (asked with `session.get`), each on its own clock."""
    described = description()
    session.declare_queryable(
        keys.description("arm0"), lambda q: q.reply(q.key_expr, encode(described))
    )
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    client = ServiceClient(session, CODEC, "/compute_ik", GET_POSITION_IK)
    # no pinn: the query ends without a reply
    answer = wait_until(lambda: _try(ik_call, client, 0.45, 0.35), timeout=20, what="IK")
    assert answer.error_code.val == compute_ik.TIMED_OUT, answer.error_code.message

    held: list = []
    mode = {"now": "hold"}

    def pinn(query) -> None:  # a stand-in on pinn's API key
        if mode["now"] == "hold":
            held.append(query)  # kept alive: no reply, the query stays open
        elif mode["now"] == "error":
            query.reply_err(b"pinn is restarting")
        else:
            query.reply(query.key_expr, encode(IKResponse(joint_positions=[[0.1, 0.2]])))

    fake = session.declare_queryable(keys.PINN_IK_API, pinn)
    try:
        wait_until(lambda: ik_call(client, 0.45, 0.35, timeout_s=0.3) and held, what="pinn asked")
        t0 = time.monotonic()
        answer = ik_call(client, 0.45, 0.35, timeout_s=0.3)
        assert answer.error_code.val == compute_ik.TIMED_OUT, answer.error_code.message
        assert 0.25 <= time.monotonic() - t0 < 2.0  # the request's own timeout, not the default

        mode["now"] = "error"
        answer = ik_call(client, 0.45, 0.35)
        assert answer.error_code.val == compute_ik.FAILURE
        assert "restarting" in answer.error_code.message

        mode["now"] = "answer"
        for i in range(compute_ik.QUERIERS + 3):  # past the queriers kept: session.get
            answer = ik_call(client, 0.45, 0.35, timeout_s=1.0 + i * 0.01)
            assert answer.error_code.val == compute_ik.SUCCESS, (i, answer.error_code.message)
            assert list(answer.solution.joint_state.position) == [0.1, 0.2]
    finally:
        fake.undeclare()
        held.clear()


# ---------------------------------------------------------------- trajectories on the real sim


@pytest.fixture
def arm(processes, router_endpoint, session):
    """sim_robot (the planar arm) as a process, the bridge here; joint states collected."""
    env = {
        "PINNBOT_ZENOH_MODE": "client",
        "PINNBOT_ZENOH_CONNECT": router_endpoint,
        "PINNBOT_STALL_RESTART_S": "0",
        "PINNBOT_SIM_CAMERA_RATE_HZ": "1",
    }
    sim_process = processes("services.sim_robot", env)
    states: list[JointState] = []
    session.declare_subscriber(
        keys.joint_states("arm0"),
        lambda s: states.append(JointState.model_validate_json(s.payload.to_bytes())),
    )
    bridge, stop = start_bridge(f"{router_endpoint}", ["arm0"])
    try:
        wait_until(
            lambda: bridge.robot_state.wait_described(["arm0"], 0.5) and len(states) > 10,
            timeout=60,
            interval=0.5,
            what=f"the sim described and moving:\n{sim_process.log()}",
        )
        yield bridge, states, ActionClient(session, CODEC, ACTION)
    finally:
        stop()


LAG_S = 0.3
"""How far behind (or ahead of) a trajectory's timing the sim's arm may be in a test."""


def test_a_trajectory_moves_the_sim_arm_through_its_points(arm) -> None:
    _, states, client = arm
    start = np.asarray(states[-1].position)
    points = [(0.5, start + [0.2, -0.1]), (1.0, [0.6, 0.4]), (1.5, [0.9, 0.9]), (2.0, [0.5, 1.2])]
    goal = client.goal(["joint1", "joint2"], [(t, list(p)) for t, p in points])
    gid, _ = wait_until(lambda: _accepted(client, goal), timeout=20, what="goal accepted")
    began = time.time()
    body, _, _ = client.result(gid).get(timeout=15)
    assert body.status == 4 and body.result.error_code == 0, body.result.error_string  # SUCCEEDED
    final = np.asarray(states[-1].position)
    assert np.max(np.abs(final - [0.5, 1.2])) <= 0.02
    # Followed the points: at each point's time the arm was on the way through them, within
    # LAG_S of where the trajectory puts it then. Not closer in time: on a loaded machine the
    # sim's steps fall behind the wall clock (0.2 s seen in CI, a render taking 58 ms). How
    # closely it follows on a machine that keeps up: the serial tier's test_e2e_loop_hold.py.
    times = [0.0] + [t for t, _ in points]
    path = np.array([start] + [p for _, p in points], dtype=float)
    for t, p in points[1:]:
        near = min(states, key=lambda s: abs(s.stamp - (began + t)))
        around = np.linspace(max(0.0, t - LAG_S), min(times[-1], t + LAG_S), 61)
        expected = np.stack([np.interp(around, times, path[:, j]) for j in range(2)], axis=1)
        off = np.min(np.max(np.abs(expected - np.asarray(near.position)), axis=1))
        assert off < 0.15, (t, near.position, p, off)
    feedback = client.feedback.get(timeout=1)
    assert list(feedback.feedback.joint_names) == ["joint1", "joint2"]
    assert bytes(feedback.goal_id.uuid) == bytes(gid.uuid)
    # The status topic and the result travel apart (a publication, a query's reply), so the
    # SUCCEEDED status may reach the client just after the result: the latest one must say so.
    seen = _statuses_until(client.status, lambda statuses: statuses[-1:] == [4])
    assert seen[-1] == 4, seen


def test_a_cancel_stops_the_arm_where_it_is_and_a_new_goal_preempts(arm) -> None:
    _, states, client = arm
    q0 = list(states[-1].position)
    far = client.goal(["joint1", "joint2"], [(4.0, [q0[0] + 2.0, q0[1]])])
    gid, _ = wait_until(lambda: _accepted(client, far), timeout=20, what="goal accepted")
    results = client.result(gid)
    time.sleep(1.0)
    cancel = client.cancel_goal(gid)
    assert cancel.return_code == 0 and len(cancel.goals_canceling) == 1
    body, _, _ = results.get(timeout=5)
    assert body.status == 5 and body.result.error_code == 0  # CANCELED
    time.sleep(0.5)
    stopped = states[-1].position[0]
    assert q0[0] + 0.2 < stopped < q0[0] + 1.5  # part of the way: about a quarter
    time.sleep(0.5)
    assert abs(states[-1].position[0] - stopped) < 0.01  # and stays there

    slow = client.goal(["joint1"], [(4.0, [stopped - 1.0])])
    first, _ = wait_until(lambda: _accepted(client, slow), timeout=5, what="goal accepted")
    first_result = client.result(first)
    second, _ = _accepted(client, client.goal(["joint1"], [(1.0, [stopped])]))
    body, _, _ = first_result.get(timeout=5)
    assert body.status == 6 and "pre-empted" in body.result.error_string  # ABORTED
    body, _, _ = client.result(second).get(timeout=10)
    assert body.status == 4, body.result.error_string

    bad = client.goal(["joint1", "elbow"], [(1.0, [0.0, 0.0])])
    gid, _ = _accepted(client, bad)
    body, _, _ = client.result(gid).get(timeout=5)
    assert body.status == 6 and body.result.error_code == -2  # INVALID_JOINTS


def _holds(session) -> list[str]:
    return [
        str(r.ok.key_expr)
        for r in session.liveliness().get(keys.held_by("arm0"), timeout=1.0)
        if r.ok is not None
    ]


def test_a_goal_holds_the_robot_while_it_runs_though_the_loop_drove_it(arm, session) -> None:
    """The loop's targets just before do not refuse the goal: the loop yields to its hold."""
    from services.common.messages import JointTarget

    _, states, client = arm
    q = list(states[-1].position)
    for _ in range(3):  # the loop's targets
        target = JointTarget(stamp=time.time(), trace_id="loop-1", robot="arm0", position=q)
        session.put(keys.joint_targets("arm0"), encode(target))
        time.sleep(0.05)
    assert not _holds(session)
    gid, _ = wait_until(
        lambda: _accepted(client, client.goal(["joint1"], [(1.5, [q[0] + 0.3])])),
        timeout=20,
        what="goal accepted",
    )
    results = client.result(gid)
    (hold,) = _holds(session)
    assert hold == keys.held_by("arm0", "ros_trajectory", bytes(gid.uuid).hex())
    body, _, _ = results.get(timeout=10)
    assert body.status == 4, body.result.error_string  # SUCCEEDED
    wait_until(lambda: not _holds(session), timeout=5, what="the hold withdrawn")


def test_a_publisher_that_does_not_hold_off_aborts_the_goal_and_is_refused(arm, session) -> None:
    import threading

    from services.common.messages import JointTarget

    _, states, client = arm
    q = list(states[-1].position)
    stop = threading.Event()

    def tool() -> None:  # knows no holds: keeps the arm where it was
        while not stop.is_set():
            target = JointTarget(stamp=time.time(), trace_id="tool-1", robot="arm0", position=q)
            session.put(keys.joint_targets("arm0"), encode(target))
            stop.wait(0.05)

    thread = threading.Thread(target=tool, daemon=True)
    thread.start()
    try:
        gid, _ = wait_until(
            lambda: _accepted(client, client.goal(["joint1"], [(3.0, [q[0] + 0.5])])),
            timeout=20,
            what="goal accepted",
        )
        body, _, _ = client.result(gid).get(timeout=10)
        assert body.status == 6 and body.result.error_code == -4  # ABORTED, PATH_TOLERANCE
        assert "does not hold off" in body.result.error_string
        _, sent = client.send(client.goal(["joint1"], [(1.0, [q[0]])]))
        assert not sent.accepted
        assert not _holds(session)
        assert stats(session).counters["fjt_rejected_driven"] >= 1
    finally:
        stop.set()
        thread.join()


def _try(call, *args):
    try:
        return call(*args)
    except queue.Empty:  # the service not discovered yet
        return None


def _accepted(client: ActionClient, goal):
    try:
        gid, sent = client.send(goal)
    except queue.Empty:  # the services not discovered yet
        return None
    assert sent.accepted
    return gid, sent


def _statuses_until(q, done, timeout: float = 5.0) -> list[int]:
    """The goal statuses of the latest status message, read until `done` holds for them or
    `timeout` passes (then the latest, for the assertion to show)."""
    deadline = time.monotonic() + timeout
    seen = [s.status for s in _last(q).status_list]
    while not done(seen) and time.monotonic() < deadline:
        try:
            seen = [s.status for s in q.get(timeout=0.1).status_list]
        except queue.Empty:
            continue
    return seen


def _last(q):
    item = q.get(timeout=2)
    while not q.empty():
        item = q.get_nowait()
    return item


def test_zenoh_ros2_sdks_service_client_calls_compute_ik(pinn, bridge, session, tmp_path) -> None:
    """An rmw_zenoh client nobody here wrote: its key, its attachment, its CDR; the answer pinn's.

    Its own type hash for GetPositionIK is not ROS 2's: zenoh-ros2-sdk 0.1.8's msg parser reads
    a bounded sequence of numbers (`float64[<=3] dimensions` of shape_msgs/SolidPrimitive, which
    the request pulls in through RobotState's collision objects) as a type named
    `float64[<=3]`; rosbags and rosidl read it as FIELD_TYPE_FLOAT64_BOUNDED_SEQUENCE (107),
    capacity 3. So the client is handed the service's hash (what `ros2 service list -t` and the
    SS token say). Its request type also needs the .srv's own-package names written out
    (`msgdefs.qualified`): it resolves `PositionIKRequest` to `moveit_msgs/srv/msg/...`."""
    from services.ros2_bridge.msgdefs import write_msg_files
    from tests.ros2_bridge.test_e2e_sdk import lines_of, records, router_arg, sdk_peer

    described = description()
    session.declare_queryable(
        keys.description("arm0"), lambda q: q.reply(q.key_expr, encode(described))
    )
    assert bridge.robot_state.wait_described(["arm0"], timeout=10)
    msgs = write_msg_files(tmp_path / "msgs")
    router = router_arg(bridge.s.zenoh_connect[0])
    args = ["compute_ik", "--router", router, "--msgs", str(msgs), "--x", "0.45", "--y", "0.35"]
    peer = sdk_peer([*args, "--type-hash", CODEC.type_hash(GET_POSITION_IK)])
    lines = lines_of(peer, timeout=60)
    got = records(lines)
    assert peer.returncode == 0, (lines[-30:], stats(session))
    assert got[0]["own_hash"] != CODEC.type_hash(GET_POSITION_IK)  # the SDK's bug, above
    assert got[-1]["val"] == compute_ik.SUCCESS and got[-1]["name"] == ["joint1", "joint2"]
    assert np.linalg.norm(Planar2R().fk(np.asarray(got[-1]["position"])) - [0.45, 0.35]) < 1e-3
