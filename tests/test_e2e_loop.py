"""End to end: the real stack (router, sim_robot, perception, pinn, orchestrator) as processes on
free loopback ports with a tmp data dir. An object placed in the camera's view is reached; a
malformed payload on every subscribed key is dropped and counted while the loop keeps running;
the watchdog holds the arm once targets stop; everything stops.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from services.common import keys
from services.common.messages import SceneObject, SceneState
from services.kinematics.planar2r import Planar2R
from services.stack.stack import EmbeddedStack
from tests.bus_helpers import REACH_TOL_M, alive_services, ask, ee_error, proc_alive, stats
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

ARM = Planar2R()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    env = {"PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60", "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500"}
    s = EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=env,
    )
    with s:
        s.wait_ready(timeout=90)
        pids = dict(s.pids)
        yield s
    for name, pid in pids.items():
        assert not proc_alive(pid), f"{name} (pid {pid}) still running after stop"


def place_in_view(bus, relative=(0.06, 0.04)) -> SceneObject:
    """An object at `relative` (camera frame) from the arm's current pose."""
    scene = SceneState.model_validate_json(ask(bus, keys.scene("arm0", "state")))
    world = ARM.camera_to_world(np.asarray(relative), np.asarray(scene.joint_positions))
    return SceneObject.model_validate_json(
        ask(bus, keys.scene("arm0", "place"), {"position": world.tolist()})
    )


def remove(bus, obj: SceneObject) -> None:
    ask(bus, keys.scene("arm0", "remove"), {"object_id": obj.object_id})


def test_the_arm_reaches_an_object_placed_in_view(bus, states):
    obj = place_in_view(bus)
    try:
        t0 = time.time()
        wait_until(
            lambda: ee_error(states.latest, obj.position) < REACH_TOL_M,
            timeout=10,
            what="the end effector within 2 mm",
        )
        reached_s = time.time() - t0
        assert reached_s < 10
        orch = stats(bus, "orchestrator")
        assert orch.counters.get("joint_targets", 0) > 0 and orch.latency_ms.get("end_to_end")
        # pinn put them on the bus itself (`publish_target`, the default), not the orchestrator.
        assert stats(bus, "pinn").counters.get("loop_targets", 0) > 0
        assert orch.latency_ms.get("ik_target") and not orch.latency_ms.get("publish")
        # And it stays there (the loop keeps it centred).
        time.sleep(0.3)
        assert ee_error(states.latest, obj.position) < REACH_TOL_M
    finally:
        remove(bus, obj)


def _dropped(bus, service: str) -> int:
    return sum(stats(bus, service).dropped.values())


def test_malformed_payloads_are_dropped_and_counted_while_the_loop_keeps_running(bus, states):
    before = {s: _dropped(bus, s) for s in keys.SERVICES}
    bus.put(keys.detections("arm0"), b"{not a detection")
    bus.put(keys.joint_targets("arm0"), b'{"stamp": "soon", "position": [NaN]}')
    bus.put(keys.camera_image("arm0"), b"\x00" * 17, attachment=b"{no header")
    replies = [
        r.ok
        for r in bus.get(keys.PINN_IK, payload=b'{"targets": [[1e999, 0]]}', timeout=5)
        if r.ok is not None
    ]
    assert replies and json.loads(replies[0].payload.to_bytes())["ok"] is False
    for service in keys.SERVICES:
        wait_until(
            lambda: _dropped(bus, service) > before[service],  # noqa: B023 - wait_until calls it now
            timeout=5,
            what=f"{service} counting the drop",
        )
    # Still a closed loop: a new object is reached.
    obj = place_in_view(bus, relative=(-0.05, 0.05))
    try:
        wait_until(
            lambda: ee_error(states.latest, obj.position) < REACH_TOL_M,
            timeout=10,
            what="reaching after the bad messages",
        )
    finally:
        remove(bus, obj)
    assert alive_services(bus) >= set(keys.SERVICES)


def test_the_watchdog_holds_the_arm_when_targets_stop(bus, states):
    obj = place_in_view(bus, relative=(0.05, -0.03))
    wait_until(
        lambda: ee_error(states.latest, obj.position) < REACH_TOL_M, timeout=10, what="reaching"
    )
    assert not states.latest.holding
    remove(bus, obj)  # nothing in view: perception sees nothing, the loop publishes nothing
    t_removed = time.time()
    held = wait_until(
        lambda: states.latest.holding and states.latest, timeout=5, what="the watchdog to hold"
    )
    assert held.stamp - t_removed < 2.0
    q_held = np.asarray(held.position)
    time.sleep(0.5)
    drift = max(
        float(np.max(np.abs(np.asarray(s.position) - q_held))) for s in states.since(held.stamp)
    )
    assert drift < 1e-3 and states.latest.holding


def _visits(states, objects, until_count: int, timeout: float) -> list[str]:
    """The objects the end effector came within 2 mm of, in order (each stay counted once)."""
    visits: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(set(visits)) < until_count:
        state = states.latest
        near = [o.object_id for o in objects if ee_error(state, o.position) < REACH_TOL_M]
        if near and (not visits or visits[-1] != near[0]):
            visits.append(near[0])
        time.sleep(0.01)
    return visits


def test_five_objects_in_view_are_reached_one_after_another_with_no_return(bus, states):
    from services.common.messages import LoopState

    before = LoopState.model_validate_json(ask(bus, keys.loop("arm0", "state"))).reached
    # 5 cm apart (the objects are 4 cm wide): all five in view from wherever the arm is among them.
    objects = [
        place_in_view(bus, relative=r)
        for r in ((0.0, 0.0), (0.05, 0.0), (0.0, 0.05), (-0.05, 0.0), (0.0, -0.05))
    ]
    try:
        visits = _visits(states, objects, until_count=5, timeout=40)
        assert sorted(visits) == sorted(o.object_id for o in objects), visits
        time.sleep(1.0)  # nothing left: the arm stays where it is
        assert len(_visits(states, objects, until_count=6, timeout=1.0)) <= 1
        state = LoopState.model_validate_json(ask(bus, keys.loop("arm0", "state")))
        assert state.reached - before >= 5 and state.goal.status == "done"
    finally:
        for o in objects:
            remove(bus, o)


def test_a_chosen_object_is_reached_before_the_nearest(bus, states):
    from services.common.messages import LoopState

    # The last test's objects were taken away: the loop forgets them once it has seen them gone.
    wait_until(
        lambda: not LoopState.model_validate_json(ask(bus, keys.loop("arm0", "state"))).done,
        timeout=5,
        what="done markers cleared",
    )
    near = place_in_view(bus, relative=(0.03, 0.0))
    chosen = place_in_view(bus, relative=(-0.06, 0.02))
    try:
        ask(
            bus,
            keys.loop("arm0", "goal"),
            {"position": chosen.position, "object_id": chosen.object_id},
        )
        visits = _visits(states, [near, chosen], until_count=2, timeout=30)
        assert visits[:2] == [chosen.object_id, near.object_id], visits
    finally:
        remove(bus, near)
        remove(bus, chosen)


def test_every_service_process_froze_its_start_up_heap(bus, states):
    """services.common.heap: each service's main() opts in and its node freezes once set up, so
    that a full garbage collection never walks the start-up objects in the middle of the loop."""
    for service in ("sim_robot", "perception", "pinn", "orchestrator", "gateway"):
        assert stats(bus, service).counters.get("heap_frozen_objects", 0) > 10_000, service
