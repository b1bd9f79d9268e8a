"""Transport tier: pinn publishing the loop's joint target itself (`IKRequest.publish_target`).

A loop query that asks for it has its `JointTarget` on `keys.joint_targets(robot)` before the
reply, which says when (`published_stamp`); none goes out for a robot another driver holds (a
`held_by` token), for an image older than the last one published, for an answer the loop would
not act on, or for a request on the API key. The node and its registry are
`tests.pinn.test_node`'s (a tiny planar model, trained once).
"""

from __future__ import annotations

import itertools
import queue
import time

import numpy as np
import pytest

from services.common import keys
from services.common.messages import JointTarget
from tests.pinn.test_node import ARM, ik, node, trained_dir, wait_for_ik  # noqa: F401 - fixtures

pytestmark = pytest.mark.transport

_images = itertools.count(1)
_robots = itertools.count(1)


def loop_request(robot: str, target=(0.5, 0.3), image_stamp: float | None = None) -> dict:
    """A request as the loop sends it, from an image newer than every one before."""
    n = next(_images)
    return {
        "robot": robot,
        "targets": [list(target)],
        "joint_positions": [0.2, 0.9],
        "trace_id": f"{robot}-w-{n}",
        "publish_target": True,
        "image_stamp": time.time() + n * 1e-3 if image_stamp is None else image_stamp,
    }


class Targets:
    """The joint targets published for a robot, as sim_robot receives them."""

    def __init__(self, session, robot: str) -> None:
        self.received: queue.Queue[JointTarget] = queue.Queue()
        self._sub = session.declare_subscriber(
            keys.joint_targets(robot),
            lambda s: self.received.put(JointTarget.model_validate_json(s.payload.to_bytes())),
        )

    def get(self, timeout: float = 5.0) -> JointTarget:
        return self.received.get(timeout=timeout)

    def none_within(self, seconds: float) -> bool:
        try:
            self.received.get(timeout=seconds)
        except queue.Empty:
            return True
        return False

    def drain(self) -> None:
        while not self.received.empty():
            self.received.get_nowait()

    def close(self) -> None:
        self._sub.undeclare()


@pytest.fixture
def targets(node, session):  # noqa: F811
    """(robot, its targets): a robot of its own (no last image from another test) with the first
    model deployed, once a target of it has been seen: the subscription has reached pinn, so
    that a check that none comes means something."""
    pinn, _runtime, ids = node
    robot = f"direct{next(_robots)}"
    wait_for_ik(session)
    pinn.deploy(robot, ids[0])
    seen = Targets(session, robot)
    deadline = time.monotonic() + 10.0
    while ik(session, loop_request(robot)).published_stamp is None or seen.none_within(0.2):
        assert time.monotonic() < deadline, "no target of the robot ever seen"
    seen.drain()
    yield robot, seen
    seen.close()


def test_the_loops_target_is_published_before_the_reply(node, session, targets):  # noqa: F811
    _pinn, runtime, ids = node
    robot, seen = targets
    request = loop_request(robot)
    answer = ik(session, request)
    assert answer.ok and answer.withheld == "" and answer.published_stamp is not None
    target = seen.get()
    assert target.stamp == answer.published_stamp
    assert target.robot == robot and target.trace_id == request["trace_id"]
    assert target.image_stamp == request["image_stamp"] and target.model_id == ids[0]
    assert target.position == answer.joint_positions[0]
    assert np.linalg.norm(ARM.fk(np.array(target.position)) - [0.5, 0.3]) < 1e-6
    # the time from the query's arrival to the put, for the loop's benchmark
    assert runtime.stats().latency_ms.get("loop_target_out")


def test_no_target_for_an_older_image_than_the_last_published(node, session, targets):  # noqa: F811
    robot, seen = targets
    newer = loop_request(robot)
    assert ik(session, newer).published_stamp is not None
    seen.get()
    older = ik(session, loop_request(robot, image_stamp=newer["image_stamp"] - 0.01))
    assert older.ok and older.published_stamp is None and older.withheld == "out_of_order"
    assert seen.none_within(0.3)


def test_no_target_for_a_held_robot_until_the_hold_ends(node, session, targets):  # noqa: F811
    robot, seen = targets
    token = session.liveliness().declare_token(keys.held_by(robot, "ros_trajectory", "g1"))
    try:
        deadline = time.monotonic() + 5.0  # the token reaches pinn through the router
        while ik(session, loop_request(robot)).withheld != "held":
            assert time.monotonic() < deadline, "pinn never saw the hold"
            time.sleep(0.05)
        seen.drain()  # what went out before the token arrived
        held = ik(session, loop_request(robot))
        assert held.ok and held.published_stamp is None and held.withheld == "held"
        assert seen.none_within(0.3)
    finally:
        token.undeclare()
    deadline = time.monotonic() + 5.0
    released = ik(session, loop_request(robot))
    while released.published_stamp is None and time.monotonic() < deadline:
        time.sleep(0.05)
        released = ik(session, loop_request(robot))
    assert released.published_stamp is not None and seen.get().stamp == released.published_stamp


def test_no_target_for_an_answer_the_loop_would_not_act_on(node, session, targets):  # noqa: F811
    robot, seen = targets
    # A model that does not exist: the answer is an error, and nothing moves.
    refused = ik(session, {**loop_request(robot), "model_id": "no-such-model"})
    assert not refused.ok and refused.withheld == "error" and refused.published_stamp is None
    assert seen.none_within(0.3)


def test_the_api_key_never_publishes_a_target(node, session, targets):  # noqa: F811
    robot, seen = targets
    answer = ik(session, loop_request(robot), key=keys.PINN_IK_API)
    assert answer.ok and answer.published_stamp is None and answer.withheld == ""
    assert seen.none_within(0.3)


@pytest.mark.parametrize(
    "change, field",
    [
        ({"trace_id": ""}, "trace_id"),
        ({"image_stamp": 0.0}, "image_stamp"),
        ({"targets": [[0.5, 0.3], [0.4, 0.2]]}, "publish_target"),
    ],
)
def test_a_publish_request_without_what_it_needs_is_refused_naming_it(
    node,  # noqa: F811
    session,
    targets,
    change,
    field,
):
    _pinn, runtime, _ids = node
    robot, seen = targets
    before = runtime.drops.snapshot().get("ik", 0)
    answer = ik(session, {**loop_request(robot), **change})
    assert not answer.ok and field in answer.error
    assert runtime.drops.snapshot().get("ik", 0) == before + 1
    assert seen.none_within(0.2)


def test_a_detection_after_a_loop_query_rehearses_it_and_publishes_nothing(
    node,  # noqa: F811
    session,
    targets,
):
    """The detection that precedes the loop's next query cues a rehearsal of the last one
    (`services.pinn.warm`), which publishes, counts and remembers nothing: one target per query,
    the request count up by the queries only, the next query answered and published as ever."""
    _pinn, runtime, _ids = node
    robot, seen = targets
    before = runtime.stats().counters
    queries = 0
    # A detection cues a rehearsal from 5 ms to 0.1 s after the robot's last query: on a loaded
    # machine the first try may come later than that.
    while runtime.stats().counters.get("ik_rehearsals", 0) == before.get("ik_rehearsals", 0):
        assert queries < 5, "no rehearsal after five queries, each followed by a detection"
        assert ik(session, loop_request(robot)).published_stamp is not None
        queries += 1
        time.sleep(0.02)  # as a camera's next frame: the path has had time to go cold
        session.put(keys.detections(robot), b"{}")
        session.put(keys.detections("no-such-robot"), b"{}")  # nothing to rehearse for it
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and runtime.stats().counters.get(
            "ik_rehearsals", 0
        ) == before.get("ik_rehearsals", 0):
            time.sleep(0.01)
    after = runtime.stats().counters
    assert after["ik_rehearsals"] - before.get("ik_rehearsals", 0) == 1
    assert after["ik_requests"] - before["ik_requests"] == queries
    assert after["loop_targets"] - before["loop_targets"] == queries
    for _ in range(queries):
        seen.get()
    assert seen.none_within(0.3), "a rehearsal published a target"
    answer = ik(session, loop_request(robot))
    assert answer.published_stamp is not None and seen.get().stamp == answer.published_stamp
