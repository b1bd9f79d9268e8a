"""Transport tier: the perception node on a loopback router, fed real rendered images."""

import json
import threading
import time

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import Detection
from services.perception.config import PerceptionSettings
from services.perception.node import run
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.node import run as run_sim
from services.sim_robot.planar_world import ArmWorld
from tests.conftest import wait_until

pytestmark = pytest.mark.transport


def start_in_thread(target, settings):
    stop = threading.Event()
    node_session = open_session(settings)
    thread = threading.Thread(target=target, args=(settings, node_session, stop), daemon=True)
    thread.start()
    return stop, thread, node_session


def stop_thread(stop, thread, node_session):
    stop.set()
    thread.join(10)
    node_session.close()
    assert not thread.is_alive()


@pytest.fixture
def perception_node(client_settings):
    settings = PerceptionSettings(**{**client_settings.model_dump(), "instance": "t"})
    handles = start_in_thread(run, settings)
    try:
        yield settings
    finally:
        stop_thread(*handles)


def perception_stats(session) -> dict | None:
    replies = [r.ok for r in session.get(keys.stats("perception", "t"), timeout=2.0) if r.ok]
    return json.loads(replies[0].payload.to_bytes()) if replies else None


@pytest.fixture(scope="module")
def rendered():
    """A real image of one object 6 cm ahead and 4 cm to the left of the camera."""
    with ArmWorld(SimRobotSettings(watchdog_s=0)) as world:
        q = np.array([0.5, 1.3])
        world.reset_joints(q)
        truth = world.arm.camera_to_world(np.array([0.06, 0.04]), q)
        world.place_object(truth)
        rgb, header = world.render()
        return rgb, header, truth, world.arm


def test_a_rendered_image_becomes_a_correct_detection(session, perception_node, rendered):
    rgb, header, truth, arm = rendered
    got = []
    sub = session.declare_subscriber(
        keys.detections("arm0"), lambda s: got.append(s.payload.to_bytes())
    )
    wait_until(lambda: perception_stats(session), what="the perception node")
    wait_until(
        lambda: (
            session.put(keys.camera_image("arm0"), rgb.tobytes(), attachment=encode(header)) or got
        ),
        timeout=10,
        interval=0.1,
        what="a detection",
    )
    sub.undeclare()
    detection = Detection.model_validate_json(got[0])
    assert detection.trace_id == header.trace_id and detection.stamp == header.stamp
    assert detection.joint_position == header.joint_position
    assert detection.received >= header.stamp and detection.detected >= detection.received
    assert len(detection.objects) == 1 and not detection.objects[0].partial
    seen = detection.objects[0].position
    assert seen == pytest.approx([0.06, 0.04], abs=1e-3)
    world_xy = arm.camera_to_world(np.array(seen), np.array(detection.joint_position))
    assert np.linalg.norm(world_xy - truth) <= 1e-3
    # The node times each detection (the speed itself is asserted in the pure tier).
    assert perception_stats(session)["latency_ms"]["detect"]


def test_malformed_images_are_dropped_and_counted_and_the_node_keeps_running(
    session, perception_node, rendered
):
    rgb, header, _, _ = rendered
    got = []
    sub = session.declare_subscriber(
        keys.detections("arm0"), lambda s: got.append(s.payload.to_bytes())
    )
    key = keys.camera_image("arm0")
    # A first detection proves both routes are up, so that no bad image below is lost in transit.
    wait_until(
        lambda: session.put(key, rgb.tobytes(), attachment=encode(header)) or got,
        timeout=10,
        interval=0.1,
        what="a first detection",
    )
    time.sleep(0.5)  # the warm-up images still in flight arrive
    before = perception_stats(session)["counters"]["detections"]
    got.clear()
    session.put(key, rgb.tobytes())  # no attachment
    session.put(key, rgb.tobytes(), attachment=b'{"stamp": "soon"}')  # malformed header
    session.put(key, rgb.tobytes()[:-3], attachment=encode(header))  # wrong byte count
    other = header.model_copy(update={"robot": "arm9"})
    session.put(key, rgb.tobytes(), attachment=encode(other))  # another robot's camera
    counted = wait_until(
        lambda: (s := perception_stats(session)) and s["dropped"].get("camera_image") == 3 and s,
        timeout=5,
        what="three drops",
    )
    assert counted["counters"].get("camera_image_other_robot") == 1
    assert counted["counters"]["detections"] == before and got == []
    wait_until(
        lambda: session.put(key, rgb.tobytes(), attachment=encode(header)) or got,
        timeout=5,
        interval=0.1,
        what="a detection after the bad images",
    )
    sub.undeclare()
    assert Detection.model_validate_json(got[0]).objects


def test_sim_robot_and_perception_see_a_placed_object_together(session, client_settings):
    """Both nodes on the bus: an object placed through the scene queryable shows up in detections."""
    sim_settings = SimRobotSettings(
        **{**client_settings.model_dump(), "instance": "t", "camera_rate_hz": 15.0}
    )
    perception_settings = PerceptionSettings(**{**client_settings.model_dump(), "instance": "t"})
    sim, perception = (
        start_in_thread(run_sim, sim_settings),
        start_in_thread(run, perception_settings),
    )
    try:
        got = []
        sub = session.declare_subscriber(
            keys.detections("arm0"),
            lambda s: got.append(Detection.model_validate_json(s.payload.to_bytes())),
        )
        wait_until(lambda: got, timeout=10, what="detections of the empty scene")
        assert got[-1].objects == []
        q = np.array(got[-1].joint_position)
        with ArmWorld(SimRobotSettings(watchdog_s=0)) as reference:
            truth = reference.arm.camera_to_world(np.array([-0.05, 0.08]), q)
        replies = wait_until(
            lambda: [
                r
                for r in session.get(
                    keys.scene("arm0", "place"),
                    payload=json.dumps({"position": truth.tolist()}).encode(),
                    timeout=2.0,
                )
                if r.ok
            ],
            what="the place reply",
        )
        assert replies
        seen = wait_until(
            lambda: next((d for d in reversed(got) if d.objects), None),
            timeout=10,
            what="a detection of the placed object",
        )
        sub.undeclare()
        from services.kinematics.planar2r import Planar2R

        world_xy = Planar2R().camera_to_world(
            np.array(seen.objects[0].position), np.array(seen.joint_position)
        )
        assert np.linalg.norm(world_xy - truth) <= 1e-3
    finally:
        stop_thread(*perception)
        stop_thread(*sim)
