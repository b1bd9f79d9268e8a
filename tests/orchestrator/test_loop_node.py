"""Transport tier: the loop node on a loopback router, with a stand-in for the pinn service's IK
queryable (the far side of the boundary; the real one is in tests/pinn and tests/test_e2e_loop)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import (
    DetectedObject,
    Detection,
    IKRequest,
    IKResponse,
    JointTarget,
    LoopLatency,
    LoopState,
    Obstacle,
    ObstacleSet,
    RobotDescription,
)
from services.common.runtime import ServiceRuntime
from services.kinematics.planar2r import Planar2R
from services.orchestrator.config import OrchestratorSettings
from services.orchestrator.node import LoopNode
from tests.conftest import wait_until

pytestmark = pytest.mark.transport

ARM = Planar2R()
DESCRIPTION = RobotDescription(
    robot="arm0",
    arm="planar2r",
    link_lengths=[0.5, 0.4],
    joint_names=["joint1", "joint2"],
    joint_limits=[[-np.pi, np.pi], [-np.pi, np.pi]],
)


def make_detection(trace: str, objects=([0.04, 0.01],), stamp: float | None = None) -> Detection:
    stamp = time.time() if stamp is None else stamp
    return Detection(
        stamp=stamp,
        render_started=stamp - 0.001,
        received=stamp,
        detected=stamp,
        trace_id=trace,
        robot="arm0",
        joint_position=[0.2, 0.9],
        objects=[DetectedObject(position=list(o), pixel=[1.0, 1.0], area_px=10.0) for o in objects],
    )


@pytest.fixture
def rig(session, router_endpoint):
    """A loop node in its own session, a fake IK queryable, and a collector of joint targets."""

    def answer(query):
        request = IKRequest.model_validate_json(query.payload.to_bytes())
        q = ARM.ik_analytic(np.asarray(request.targets[0]))
        query.reply(
            query.key_expr,
            encode(IKResponse(model_id="fake", joint_positions=[q.tolist()], reachable=[True])),
        )

    ik = session.declare_queryable(keys.PINN_IK, answer)
    described = session.declare_queryable(
        keys.description("arm0"), lambda q: q.reply(q.key_expr, encode(DESCRIPTION))
    )
    targets: list[JointTarget] = []
    sub = session.declare_subscriber(
        keys.joint_targets("arm0"),
        lambda s: targets.append(JointTarget.model_validate_json(s.payload.to_bytes())),
    )
    settings = OrchestratorSettings(
        zenoh_connect=[router_endpoint], ik_timeout_s=1.0, stale_detection_s=0.5
    )
    try:
        with (
            open_session(settings) as node_session,
            ServiceRuntime(node_session, "orchestrator") as runtime,
            LoopNode(node_session, runtime, settings) as loop,
        ):
            assert loop.wait_described(5.0), "the loop read arm0's description"
            yield loop, runtime, targets
    finally:
        sub.undeclare()
        ik.undeclare()
        described.undeclare()


def test_no_ik_answer_in_time_publishes_nothing_and_is_counted(session, router_endpoint):
    targets: list[bytes] = []
    sub = session.declare_subscriber(
        keys.joint_targets("arm0"), lambda s: targets.append(s.payload.to_bytes())
    )
    described = session.declare_queryable(
        keys.description("arm0"), lambda q: q.reply(q.key_expr, encode(DESCRIPTION))
    )
    settings = OrchestratorSettings(zenoh_connect=[router_endpoint], ik_timeout_s=0.2)
    with (
        open_session(settings) as node_session,
        ServiceRuntime(node_session, "orchestrator") as runtime,
        LoopNode(node_session, runtime, settings) as loop,
    ):
        assert loop.wait_described(5.0)
        wait_until(
            lambda: (
                session.put(keys.detections("arm0"), encode(make_detection("lonely")))
                or runtime.stats().counters.get("loop_ik_unavailable")
            ),
            timeout=5,
            what="an IK timeout",
        )
    sub.undeclare()
    described.undeclare()
    assert not targets


def test_detections_become_joint_targets_over_zenoh(rig, session):
    _loop, runtime, targets = rig
    det = make_detection("trace-1")
    wait_until(
        lambda: session.put(keys.detections("arm0"), encode(det)) or targets,
        timeout=5,
        what="a joint target",
    )
    target = targets[0]
    assert (
        target.trace_id == "trace-1"
        and target.image_stamp == det.stamp
        and target.model_id == "fake"
    )
    world = ARM.camera_to_world(np.array(det.objects[0].position), np.array(det.joint_position))
    assert np.allclose(ARM.fk(np.array(target.position)), world, atol=1e-9)
    state = ask(session, keys.loop("arm0", "state"), LoopState)
    assert np.allclose(state.last_world_target, world)
    assert state.last_target.trace_id == "trace-1" and state.outcomes["published"] >= 1
    stages = ask(session, keys.loop("arm0", "latency"), LoopLatency).stages
    assert {"ik", "publish", "end_to_end", "detection_transport"} <= set(stages)
    assert stages["end_to_end"].count >= 1 and stages["ik"].p50 > 0
    assert runtime.stats().latency_ms["end_to_end"]


def ask(session, key: str, model, payload: bytes | None = None):
    """The answer of the loop's queryable at `key`, decoded; AssertionError on an error reply."""
    for reply in session.get(key, payload=payload, timeout=2.0):
        assert reply.ok is not None, reply.err.payload.to_bytes()
        return model.model_validate_json(reply.ok.payload.to_bytes())
    raise AssertionError(f"no answer on {key}")


def test_latency_queryable_answers_over_a_window_and_refuses_a_bad_one(rig, session):
    _loop, runtime, targets = rig
    wait_until(
        lambda: session.put(keys.detections("arm0"), encode(make_detection("w1"))) or targets,
        timeout=5,
        what="a target",
    )
    all_time = ask(session, keys.loop("arm0", "latency"), LoopLatency)
    assert all_time.window_s is None and all_time.stages["end_to_end"].count >= 1
    time.sleep(0.6)  # nothing new for longer than the window
    recent = ask(session, keys.loop("arm0", "latency"), LoopLatency, b'{"window_s": 0.3}')
    assert recent.window_s == 0.3 and "end_to_end" not in recent.stages
    n = len(targets)
    wait_until(
        lambda: (
            session.put(keys.detections("arm0"), encode(make_detection("w2"))) or len(targets) > n
        ),
        timeout=5,
        what="another target",
    )
    recent = ask(session, keys.loop("arm0", "latency"), LoopLatency, b'{"window_s": 0.3}')
    assert 1 <= recent.stages["end_to_end"].count < all_time.stages["end_to_end"].count + 5
    replies = list(
        session.get(keys.loop("arm0", "latency"), payload=b'{"window_s": -1}', timeout=2.0)
    )
    assert (
        replies and replies[0].err is not None and b"window_s" in replies[0].err.payload.to_bytes()
    )
    assert runtime.drops.snapshot().get("loop_latency") == 1
    assert ask(session, keys.loop("arm0", "state"), LoopState).robot == "arm0"  # still serving


def test_malformed_detections_are_dropped_and_counted_while_the_loop_keeps_going(rig, session):
    _loop, runtime, targets = rig
    wait_until(
        lambda: session.put(keys.detections("arm0"), encode(make_detection("warm"))) or targets,
        timeout=5,
        what="warm-up",
    )
    session.put(keys.detections("arm0"), b"{not json")
    session.put(keys.detections("arm0"), b'{"stamp": 1.0}')
    wait_until(
        lambda: runtime.drops.snapshot().get("detections", 0) >= 2, timeout=5, what="drops counted"
    )
    n = len(targets)
    session.put(keys.detections("arm0"), encode(make_detection("after")))
    wait_until(
        lambda: any(t.trace_id == "after" for t in targets[n:]),
        timeout=5,
        what="a target after the bad ones",
    )


def test_empty_and_stale_detections_publish_nothing(rig, session):
    _loop, runtime, targets = rig
    wait_until(
        lambda: session.put(keys.detections("arm0"), encode(make_detection("warm"))) or targets,
        timeout=5,
        what="warm-up",
    )
    time.sleep(0.3)  # the answers to the other warm-up detections
    n = len(targets)
    session.put(keys.detections("arm0"), encode(make_detection("empty", objects=())))
    wait_until(
        lambda: runtime.stats().counters.get("loop_no_object", 0) >= 1,
        timeout=5,
        what="empty counted",
    )
    session.put(keys.detections("arm0"), encode(make_detection("stale", stamp=time.time() - 5)))
    wait_until(
        lambda: runtime.stats().counters.get("loop_stale", 0) >= 1, timeout=5, what="stale counted"
    )
    state = ask(session, keys.loop("arm0", "state"), LoopState)
    assert (
        state.last_detection.trace_id == "stale"
        and state.outcomes["stale"] >= 1
        and state.outcomes["no_object"] >= 1
    )
    time.sleep(0.1)
    assert len(targets) == n


def test_a_held_by_token_holds_the_loop_off_until_it_goes_even_with_its_session(
    rig, session, client_settings
):
    """The bridge's hold as the node sees it: a liveliness token, taken back by undeclaring it
    or by the holder's session ending (a crashed bridge)."""
    _loop, runtime, targets = rig

    def state() -> LoopState:
        return ask(session, keys.loop("arm0", "state"), LoopState)

    def detect(trace: str) -> None:
        session.put(keys.detections("arm0"), encode(make_detection(trace)))

    token = session.liveliness().declare_token(keys.held_by("arm0", "ros_trajectory", "g1"))
    wait_until(lambda: state().held_by == "ros_trajectory", timeout=5, what="the hold seen")
    for i in range(5):
        detect(f"held-{i}")
        time.sleep(0.02)
    wait_until(lambda: state().outcomes.get("held", 0) >= 5, timeout=5, what="held, counted")
    assert not targets and runtime.stats().counters["loop_held"] >= 5
    token.undeclare()
    wait_until(lambda: state().held_by is None, timeout=5, what="the release seen")
    wait_until(lambda: detect("free") or targets, timeout=5, what="the loop driving again")

    holder = open_session(client_settings)  # a bridge that then dies: its session ends
    kept = holder.liveliness().declare_token(keys.held_by("arm0", "ros_trajectory", "g2"))
    wait_until(lambda: state().held_by == "ros_trajectory", timeout=5, what="held again")
    holder.close()  # the token not undeclared
    wait_until(lambda: state().held_by is None, timeout=5, what="released by the session's end")
    del kept


@pytest.mark.parametrize("avoid_collisions", [True, False])
def test_the_cells_obstacles_guard_the_loops_requests_unless_told_to_ignore_them(
    session, router_endpoint, avoid_collisions
):
    """sim_robot's obstacle sets on the bus make the loop ask for collision-free ways (the core's
    `has_obstacles`); `avoid_collisions=false` (the bench's baseline) leaves them unguarded."""
    settings = OrchestratorSettings(
        zenoh_connect=[router_endpoint], avoid_collisions=avoid_collisions
    )
    pillar = Obstacle(shape="cylinder", position=[0.5, 0.2, 0.2], radius=0.03, height=0.4)
    with (
        open_session(settings) as node_session,
        ServiceRuntime(node_session, "orchestrator") as runtime,
        LoopNode(node_session, runtime, settings) as loop,
    ):
        assert not loop.core._has_obstacles("arm0")
        publisher = session.declare_publisher(keys.obstacles("arm0"))
        wait_until(
            lambda: (
                publisher.put(encode(ObstacleSet(robot="arm0", obstacles=[pillar])))
                or loop._obstacles.get("arm0") == 1
            ),
            timeout=5,
            what="the obstacle set read",
        )
        assert loop.core._has_obstacles("arm0") is avoid_collisions
        publisher.put(encode(ObstacleSet(robot="arm0")))
        wait_until(lambda: loop._obstacles.get("arm0") == 0, timeout=5, what="the cell emptied")
        assert not loop.core._has_obstacles("arm0")
        publisher.undeclare()


def test_a_home_replica_that_leaves_a_query_unanswered_is_passed_over(session, router_endpoint):
    """Two fake pinn replicas (tokens and queryables of their own): the robot's home holds every
    query it gets, as a replica that died and whose link is not seen closed yet. After the first
    query is older than `suspect_after_s`, the next detections go to the other replica, and the
    robot keeps getting its targets; once the held query ends, the home is asked again."""
    from services.common import replicas

    home = replicas.home("arm0", ["0", "1"])
    other = ({"0", "1"} - {home}).pop()
    asked: dict[str, int] = {"0": 0, "1": 0}
    held: list = []

    def replica(instance: str):
        def answer(query):
            asked[instance] += 1
            if instance == home:
                held.append(query)  # never answered: the query ends at the loop's timeout
                return
            request = IKRequest.model_validate_json(query.payload.to_bytes())
            q = ARM.ik_analytic(np.asarray(request.targets[0]))
            query.reply(
                query.key_expr,
                encode(IKResponse(model_id=f"r{instance}", joint_positions=[q.tolist()])),
            )

        return answer

    entities = [session.liveliness().declare_token(keys.alive("pinn", i)) for i in ("0", "1")]
    entities += [
        session.declare_queryable(keys.pinn_replica(i, keys.PINN_IK), replica(i))
        for i in ("0", "1")
    ]
    entities.append(
        session.declare_queryable(
            keys.description("arm0"), lambda q: q.reply(q.key_expr, encode(DESCRIPTION))
        )
    )
    targets: list[JointTarget] = []
    entities.append(
        session.declare_subscriber(
            keys.joint_targets("arm0"),
            lambda s: targets.append(JointTarget.model_validate_json(s.payload.to_bytes())),
        )
    )
    # the default suspect_after_s (20 ms): passed over by the next frame, 33 ms later
    settings = OrchestratorSettings(zenoh_connect=[router_endpoint], ik_timeout_s=0.6)
    try:
        with (
            open_session(settings) as node_session,
            ServiceRuntime(node_session, "orchestrator") as runtime,
            LoopNode(node_session, runtime, settings) as loop,
        ):
            assert loop.wait_described(5.0)
            wait_until(lambda: loop.home_replica("arm0") == home, what="the home replica")
            for n in range(12):  # 0.4 s of detections at 30 Hz: within the held query's life
                session.put(keys.detections("arm0"), encode(make_detection(f"t{n}")))
                time.sleep(1 / 30)
            wait_until(lambda: len(targets) >= 8, timeout=3, what="targets from the other")
            assert asked[home] == 1, asked  # the first; the rest passed it over
            assert {t.model_id for t in targets} == {f"r{other}"}
            wait_until(
                lambda: runtime.stats().counters.get("loop_ik_unavailable") == 1,
                timeout=3,
                what="the held query ended, counted as the one miss",
            )
            session.put(keys.detections("arm0"), encode(make_detection("after")))
            wait_until(lambda: asked[home] == 2, timeout=3, what="the home asked again")
    finally:
        for entity in entities:
            entity.undeclare()
