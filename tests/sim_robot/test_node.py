"""Transport tier: the sim_robot node on a loopback router (real Zenoh, real PyBullet)."""

import json
import math
import signal
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import (
    ImageHeader,
    JointState,
    JointTarget,
    Obstacle,
    ObstacleSet,
    SceneAppearance,
    SceneObject,
    SceneState,
)
from services.kinematics import arms, tool_camera
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.node import run
from services.sim_robot.spatial_world import planned_views
from tests.conftest import wait_until

pytestmark = pytest.mark.transport


@contextmanager
def node_running(client_settings, **overrides):
    """The node in a thread with its own session and stop event; yields its settings."""
    settings = SimRobotSettings(
        **{**client_settings.model_dump(), "instance": "t", "camera_rate_hz": 10.0, **overrides}
    )
    stop = threading.Event()
    node_session = open_session(settings)
    thread = threading.Thread(target=run, args=(settings, node_session, stop), daemon=True)
    thread.start()
    try:
        yield settings
    finally:
        stop.set()
        thread.join(10)
        node_session.close()
        assert not thread.is_alive()


@pytest.fixture
def sim_node(client_settings):
    with node_running(client_settings) as settings:
        yield settings


def collect(session, key: str):
    got: list = []
    sub = session.declare_subscriber(
        key, lambda s: got.append((time.monotonic(), s.payload.to_bytes(), s.attachment))
    )
    return got, sub


def query(session, key: str, payload: bytes | None = None, timeout: float = 0.5):
    """(ok payload or None, error payload or None) of the single reply."""
    for _ in range(40):
        replies = list(session.get(key, payload=payload, timeout=timeout))
        if replies:
            reply = replies[0]
            if reply.ok is not None:
                return reply.ok.payload.to_bytes(), None
            return None, reply.err.payload.to_bytes()
        time.sleep(0.05)  # the queryable is not declared yet
    raise AssertionError(f"no reply on {key}")


def stats(session, instance: str = "t") -> dict:
    body, err = query(session, keys.stats("sim_robot", instance))
    assert err is None
    return json.loads(body)


def target(position, robot: str = "arm0", image_stamp: float = 0.0) -> bytes:
    return encode(
        JointTarget(
            stamp=time.time(),
            trace_id="t1",
            robot=robot,
            position=position,
            image_stamp=image_stamp,
        )
    )


def test_joint_states_arrive_at_100_hz_or_more(session, sim_node):
    got, sub = collect(session, keys.joint_states("arm0"))
    wait_until(lambda: len(got) > 5, timeout=10, what="joint states")
    start = len(got)
    time.sleep(1.0)
    window = got[start:]
    sub.undeclare()
    rate = (len(window) - 1) / (window[-1][0] - window[0][0])
    print(f"joint states: {rate:.0f} Hz")
    assert rate >= 100
    state = JointState.model_validate_json(window[-1][1])
    assert (
        state.robot == "arm0"
        and state.name == ["joint1", "joint2"]
        and len(state.end_effector) == 2
    )
    assert state.holding  # no target has come yet
    assert state.position == pytest.approx([0.0, 1.0], abs=1e-3)


def test_camera_images_carry_their_header(session, sim_node):
    got, sub = collect(session, keys.camera_image("arm0"))
    wait_until(lambda: len(got) >= 2, timeout=10, what="camera images")
    sub.undeclare()
    _, raw, attachment = got[-1]
    header = ImageHeader.model_validate_json(attachment.to_bytes())
    assert len(raw) == header.intrinsics.width * header.intrinsics.height_px * 3 == 128 * 128 * 3
    assert header.intrinsics.depth == pytest.approx(0.3) and header.render_started <= header.stamp
    assert ImageHeader.model_validate_json(got[-2][2].to_bytes()).trace_id != header.trace_id


def test_scene_place_list_remove_and_errors(session, sim_node):
    body, err = query(session, keys.scene("arm0", "place"), b'{"position": [0.6, 0.3]}')
    assert err is None
    placed = SceneObject.model_validate_json(body)
    assert placed.position == [0.6, 0.3]
    body, _ = query(session, keys.scene("arm0", "list"))
    assert [o.object_id for o in SceneState.model_validate_json(body).objects] == [placed.object_id]
    body, _ = query(session, keys.scene("arm0", "state"))
    state = SceneState.model_validate_json(body)
    assert state.objects[0].position == [0.6, 0.3] and len(state.end_effector) == 2
    body, err = query(
        session, keys.scene("arm0", "remove"), json.dumps({"object_id": placed.object_id}).encode()
    )
    assert err is None and SceneObject.model_validate_json(body).object_id == placed.object_id
    _, err = query(
        session, keys.scene("arm0", "remove"), json.dumps({"object_id": placed.object_id}).encode()
    )
    error = json.loads(err)
    assert (
        error["status"] == 404
        and error["field"] == "object_id"
        and "unknown object_id" in error["error"]
    )
    _, err = query(session, keys.scene("arm0", "place"), b'{"position": [0.6, NaN]}')
    assert json.loads(err)["field"].startswith("position") and json.loads(err)["status"] == 422
    _, err = query(session, keys.scene("arm0", "place"), b'{"position": [9.0, 0.0]}')
    assert json.loads(err)["field"] == "position" and "off the table" in json.loads(err)["error"]
    body, _ = query(session, keys.scene("arm0", "list"))
    assert SceneState.model_validate_json(body).objects == []
    assert stats(session)["dropped"] == {"scene_place": 1}


def test_a_joint_target_moves_the_arm(session, sim_node):
    got, sub = collect(session, keys.joint_states("arm0"))
    goal = [0.8, -0.6]

    def arrived():
        session.put(
            keys.joint_targets("arm0"), target(goal)
        )  # a stream of targets, as the loop sends
        if not got:
            return False
        state = JointState.model_validate_json(got[-1][1])
        return not state.holding and np.allclose(state.position, goal, atol=1e-3) and state

    state = wait_until(arrived, timeout=10, interval=0.05, what="the arm at its target")
    sub.undeclare()
    planar_fk = [
        0.5 * math.cos(0.8) + 0.4 * math.cos(0.2),
        0.5 * math.sin(0.8) + 0.4 * math.sin(0.2),
    ]
    assert state.end_effector == pytest.approx(planar_fk, abs=1e-3)


def test_malformed_and_foreign_targets_are_dropped_and_counted_and_the_node_keeps_running(
    session, sim_node
):
    # A first counted target proves the route is up, so that no bad one below is lost in transit.
    wait_until(
        lambda: (
            session.put(keys.joint_targets("arm0"), target([0.0, 1.0]))
            or stats(session)["counters"].get("joint_targets")
        ),
        interval=0.05,
        what="a first target",
    )
    time.sleep(0.3)  # the warm-up targets still in flight arrive
    before = stats(session)["counters"]["joint_targets"]
    bad = [
        b"{not json",
        b'{"stamp": 1, "trace_id": "x", "robot": "arm0", "position": [0.1, NaN]}',
        target([0.1, 0.2, 0.3]),  # wrong length
        b'{"stamp": 1, "trace_id": "x", "robot": "arm0"}',  # no position
    ]
    for payload in bad:
        session.put(keys.joint_targets("arm0"), payload)
    session.put(keys.joint_targets("arm0"), target([2.0, 0.0], robot="arm1"))
    counted = wait_until(
        lambda: (
            (s := stats(session))["dropped"].get("joint_targets") == 4
            and s["counters"].get("joint_targets_other_robot") == 1
            and s
        ),
        timeout=5,
        what="drops counted",
    )
    assert counted["counters"]["joint_targets"] == before
    # Still alive and still obeying valid targets.
    got, sub = collect(session, keys.joint_states("arm0"))
    wait_until(
        lambda: (
            session.put(keys.joint_targets("arm0"), target([0.2, 1.2]))
            or (
                got
                and np.allclose(
                    JointState.model_validate_json(got[-1][1]).position, [0.2, 1.2], atol=1e-3
                )
            )
        ),
        timeout=10,
        interval=0.05,
        what="a valid target after the bad ones",
    )
    sub.undeclare()


def test_a_loop_target_from_an_older_image_than_the_last_taken_is_not_taken(session, sim_node):
    # Two pinn replicas may each publish loop targets: one from an older image comes too late.
    base = time.time() + 1000.0  # newer than any image a test before this one stamped
    got, sub = collect(session, keys.joint_states("arm0"))

    def at(position) -> bool:
        return bool(got) and np.allclose(
            JointState.model_validate_json(got[-1][1]).position, position, atol=1e-3
        )

    wait_until(
        lambda: (
            session.put(keys.joint_targets("arm0"), target([0.3, 0.3], image_stamp=base))
            or at([0.3, 0.3])
        ),
        timeout=10,
        interval=0.05,
        what="the arm at the newer image's target",
    )
    time.sleep(0.3)  # the targets still in flight arrive
    session.put(keys.joint_targets("arm0"), target([1.1, -0.4], image_stamp=base - 0.5))
    wait_until(
        lambda: stats(session)["counters"].get("joint_targets_out_of_date") == 1,
        timeout=5,
        what="the older one counted",
    )
    time.sleep(0.3)
    assert at([0.3, 0.3])  # it stayed on the newer one
    # A target not from the camera (a trajectory's, image_stamp 0) is always taken.
    wait_until(
        lambda: session.put(keys.joint_targets("arm0"), target([0.6, 0.2])) or at([0.6, 0.2]),
        timeout=10,
        interval=0.05,
        what="the trajectory's target",
    )
    sub.undeclare()


def test_a_loop_target_from_an_image_before_the_last_command_is_superseded(session, sim_node):
    # A ROS trajectory's first point (image_stamp 0) can meet a loop target already on its way:
    # the loop decided it from an image taken before the trajectory began, and must not win.
    got, sub = collect(session, keys.joint_states("arm0"))

    def at(position) -> bool:
        return bool(got) and np.allclose(
            JointState.model_validate_json(got[-1][1]).position, position, atol=1e-3
        )

    wait_until(
        lambda: session.put(keys.joint_targets("arm0"), target([0.6, 0.2])) or at([0.6, 0.2]),
        timeout=10,
        interval=0.05,
        what="the arm at the trajectory's target",
    )
    before = time.time() - 1.0  # an image from before the trajectory's targets arrived
    session.put(keys.joint_targets("arm0"), target([1.1, -0.4], image_stamp=before))
    wait_until(
        lambda: stats(session)["counters"].get("joint_targets_superseded") == 1,
        timeout=5,
        what="the loop's late target counted superseded",
    )
    time.sleep(0.3)
    assert at([0.6, 0.2])  # the trajectory's target stayed
    assert stats(session)["counters"].get("joint_targets_out_of_date", 0) == 0
    # An image taken after the trajectory's last target is the loop's again to act on.
    wait_until(
        lambda: (
            session.put(keys.joint_targets("arm0"), target([0.3, 0.3], image_stamp=time.time()))
            or at([0.3, 0.3])
        ),
        timeout=10,
        interval=0.05,
        what="the arm at a target from a later image",
    )
    sub.undeclare()


def test_a_7_joint_target_moves_the_iiwa_and_a_planar_one_is_dropped(session, client_settings):
    with node_running(client_settings, arm="kuka_iiwa"):
        states, states_sub = collect(session, keys.joint_states("arm0"))
        images, images_sub = collect(session, keys.camera_image("arm0"))
        ready = np.array(planned_views(arms.get("kuka_iiwa")).ready_pose)
        goal = (ready + np.array([0.4, -0.3, 0.5, 0.4, -0.5, 0.3, 0.6])).tolist()

        def arrived():
            session.put(keys.joint_targets("arm0"), target(goal))
            if not states:
                return False
            state = JointState.model_validate_json(states[-1][1])
            return not state.holding and np.allclose(state.position, goal, atol=1e-3) and state

        state = wait_until(arrived, timeout=15, interval=0.05, what="the iiwa at its target")
        assert state.name == tool_camera.arm_chain("kuka_iiwa").joint_names
        eye, _ = tool_camera.camera_pose("kuka_iiwa", goal)
        assert state.end_effector == pytest.approx(eye.tolist(), abs=2e-3)  # the camera eye, xyz

        wait_until(lambda: len(images) >= 1, timeout=5, what="a camera image")
        header = ImageHeader.model_validate_json(images[-1][2].to_bytes())
        assert (
            header.arm == "kuka_iiwa"
            and len(header.joint_position) == 7
            and header.intrinsics.depth > 0
        )

        session.put(keys.joint_targets("arm0"), target([0.1, 0.2]))  # the planar arm's length
        wait_until(
            lambda: stats(session)["dropped"].get("joint_targets") == 1,
            timeout=5,
            what="the 2-joint target dropped",
        )
        states_sub.undeclare()
        images_sub.undeclare()


@pytest.mark.e2e
def test_the_real_process_publishes_and_stops_cleanly_on_sigterm(
    session, router_endpoint, processes
):
    proc = processes(
        "services.sim_robot",
        env={
            "PINNBOT_ZENOH_CONNECT": router_endpoint,
            "PINNBOT_SIM_ROBOT_ID": "arm7",
            "PINNBOT_SIM_CAMERA_RATE_HZ": "5",
        },
    )
    got, sub = collect(session, keys.joint_states("arm7"))
    wait_until(
        lambda: len(got) > 20, timeout=20, what=f"joint states from the process; log:\n{proc.log()}"
    )
    start = len(got)
    time.sleep(1.0)
    window = got[start:]
    rate = (len(window) - 1) / (window[-1][0] - window[0][0])
    print(f"joint states from the process: {rate:.0f} Hz")
    assert rate >= 100
    alive = [
        str(r.ok.key_expr)
        for r in session.liveliness().get(keys.alive("sim_robot"), timeout=2.0)
        if r.ok
    ]
    assert alive == ["pinnbot/alive/sim_robot/0"]
    proc.signal(signal.SIGTERM)
    proc.proc.wait(10)
    assert proc.proc.returncode == 0, proc.log()
    sub.undeclare()


def test_scene_shape_colour_and_appearance_over_the_bus(session, sim_node):
    body, err = query(
        session,
        keys.scene("arm0", "place"),
        b'{"position": [0.6, 0.3], "shape": "cube", "color": [0, 0, 1]}',
    )
    assert err is None
    placed = SceneObject.model_validate_json(body)
    assert placed.shape == "cube" and placed.color == [0.0, 0.0, 1.0]
    _, err = query(
        session, keys.scene("arm0", "place"), b'{"position": [0.6, 0.3], "color": [0, 2, 1]}'
    )
    assert json.loads(err)["field"].startswith("color") and json.loads(err)["status"] == 422
    body, err = query(session, keys.scene("arm0", "appearance"))
    assert err is None and SceneAppearance.model_validate_json(body) == SceneAppearance()
    # A new texture is drawn and loaded in the query (0.1-0.3 s here): more than the default wait.
    body, err = query(
        session,
        keys.scene("arm0", "appearance"),
        b'{"light_ambient": 0.4, "table_texture": "wood"}',
        timeout=5.0,
    )
    assert err is None, err
    changed = SceneAppearance.model_validate_json(body)
    assert (
        changed.light_ambient == 0.4
        and changed.table_texture == "wood"
        and changed.light_intensity == 0.3
    )
    _, err = query(session, keys.scene("arm0", "appearance"), b'{"light_direction": [0, 0, 0]}')
    assert json.loads(err)["field"].startswith("light_direction")
    body, _ = query(session, keys.scene("arm0", "state"))
    state = SceneState.model_validate_json(body)
    assert state.appearance == changed and state.objects[0].shape == "cube"


def test_obstacles_are_added_listed_published_and_removed_over_the_bus(session, sim_node):
    published, sub = collect(session, keys.obstacles("arm0"))
    try:
        box = b'{"shape": "box", "position": [0.6, 0.3, 0.1], "size": [0.1, 0.2, 0.2]}'
        body, err = query(session, keys.scene("arm0", "obstacle_add"), box)
        assert err is None
        added = Obstacle.model_validate_json(body)
        assert added.obstacle_id == "obs1" and added.size == [0.1, 0.2, 0.2]
        body, _ = query(session, keys.scene("arm0", "obstacles"))
        assert ObstacleSet.model_validate_json(body).obstacles == [added]
        # every change is published whole, the revision counting up
        latest = wait_until(
            lambda: published and ObstacleSet.model_validate_json(published[-1][1]),
            timeout=5,
            what="the obstacles publication",
        )
        assert latest.revision == 1 and latest.obstacles == [added]

        for bad, field in (
            (b'{"shape": "box", "position": [0.6, 0.3, 0.1]}', "size"),
            (b'{"shape": "cone", "position": [0.6, 0.3, 0.1], "radius": 0.1}', "shape"),
            (b'{"shape": "sphere", "position": [0.6, 0.3, 0.1], "radius": -1}', "radius"),
        ):
            _, err = query(session, keys.scene("arm0", "obstacle_add"), bad)
            error = json.loads(err)
            assert error["status"] == 422 and error["field"] == field, error

        body, err = query(
            session, keys.scene("arm0", "obstacle_remove"), b'{"obstacle_id": "obs1"}'
        )
        assert err is None and Obstacle.model_validate_json(body) == added
        wait_until(
            lambda: ObstacleSet.model_validate_json(published[-1][1]).obstacles == [],
            timeout=5,
            what="the removal published",
        )
        assert stats(session)["dropped"] == {"scene_obstacle_add": 3}
    finally:
        sub.undeclare()
