"""Fault suite, first slice: the real embedded stack (router + five services as processes on free
loopback ports, a tmp data dir), one stack for the module.

- SIGKILL of each service while the loop tracks an object, then a restart of that service alone:
  /readyz names it while it is gone (the gateway's own death: the loop reaches the object in view
  without it), the loop reaches a newly placed object again within a bound (the measured recovery
  time is printed), and no other process was restarted.
- SIGKILL and restart of the router: every service reconnects by itself.
- Hostile payloads on every subscribed key and queryable: every service lives, the drop counters
  rise, and the loop still reaches an object.
"""

from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.messages import CameraIntrinsics, ImageHeader
from tests.bus_helpers import (
    FAULT_STACK_ENV,
    HUGE_JSON,
    SMALL_HOSTILE,
    JointStates,
    alive_services,
    ask,
    ee_error,
    fault_stack,
    http_status,
    place_in_view,
    reach_new_object,
    readyz,
    remove,
    stack_session_settings,
    stats,
)
from tests.conftest import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

RECOVERY_GOAL_S = 5.0
RECOVERY_BOUND_S = 45.0
"""Generous: pinn's restart imports torch and loads the model on a loaded 2-core box."""
STACK_ENV = {**FAULT_STACK_ENV, "PINNBOT_PINN_TRAIN_NICE": "0"}
JOINT_STATES_TIMEOUT_S = 15
HTTP_TIMEOUT_S = 10
"""For conftest's `states` and `api` fixtures."""
RECOVERY: dict[str, list[float]] = {}
TINY_JOB = {
    "dataset": {"kind": "line", "n_train": 30, "n_eval": 40, "n_collocation": 64},
    "epochs": 40,
    "hidden": 16,
    "layers": 2,
    "deploy": False,
}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with fault_stack(
        tmp_path_factory,
        "faults",
        STACK_ENV,
        times=RECOVERY,
        times_title="recovery times (restart → reach within 2 mm, s)",
    ) as s:
        yield s


# ---------------------------------------------------------------- 1: SIGKILL of each service


@pytest.mark.parametrize("name", ["perception", "pinn", "sim_robot", "orchestrator", "gateway"])
def test_a_killed_service_restarts_alone_and_the_loop_resumes(stack, bus, api, states, name):
    obj = reach_new_object(bus, states, (0.06, 0.04), timeout=20, what="before the kill")
    remove(bus, obj)
    others_before = {n: pid for n, pid in stack.pids.items() if n != name}
    jobs_before = None
    if name == "gateway":
        # A job in the store, so that "the job list is intact" has something to lose.
        submitted = api.post("/train", json=TINY_JOB)
        assert submitted.status_code == 202, submitted.text
        jobs_before = api.get("/train").json()["jobs"]
        assert submitted.json()["job_id"] in [j["job_id"] for j in jobs_before]

    # While it tracks an object: SIGKILL.
    tracking = place_in_view(bus, (0.05, -0.03))
    assert tracking is not None
    start_error = ee_error(states.latest, tracking.position)
    wait_until(
        lambda: ee_error(states.latest, tracking.position) < 0.8 * start_error,
        timeout=10,
        what="the arm moving to the object",
    )
    stack.kill(name, signal.SIGKILL)
    wait_until(lambda: not stack.alive(name), timeout=10, what=f"{name} to die")
    assert stack.returncode(name) == -signal.SIGKILL

    if name != "gateway":
        status, missing = wait_until(
            lambda: (r := readyz(api))[0] == 503 and any(name in m for m in r[1]) and r,
            timeout=20,
            interval=0.1,
            what=f"/readyz 503 naming {name}",
        )
        assert status == 503 and any(name in m for m in missing), missing
    else:
        wait_until(
            lambda: http_status(api, "/healthz") == 0, timeout=10, what="the gateway to be gone"
        )
        # The loop needs no gateway: the object in view is reached while it is gone.
        wait_until(
            lambda: ee_error(states.latest, tracking.position) < 0.002,
            timeout=15,
            what="reached without the gateway",
        )
    remove(bus, tracking)

    t_restart = time.monotonic()
    stack.restart(name)
    obj = reach_new_object(
        bus, states, (-0.05, 0.05), timeout=RECOVERY_BOUND_S + 15, what=f"after restarting {name}"
    )
    recovery_s = time.monotonic() - t_restart
    RECOVERY.setdefault(name, []).append(recovery_s)
    print(f"\n{name}: restart → reach {recovery_s:.2f} s (goal {RECOVERY_GOAL_S} s)")
    remove(bus, obj)
    assert recovery_s < RECOVERY_BOUND_S

    # Ready again, and nobody else was restarted.
    wait_until(
        lambda: readyz(api)[0] == 200,
        timeout=30,
        interval=0.2,
        what=f"/readyz 200 after restarting {name}",
    )
    assert {n: pid for n, pid in stack.pids.items() if n != name} == others_before
    assert alive_services(bus) >= set(keys.SERVICES)
    if name == "gateway":
        # The restarted gateway serves the same job list (SQLite) and the loop's state (over the bus).
        jobs_after = api.get("/train").json()["jobs"]
        assert [j["job_id"] for j in jobs_after] == [j["job_id"] for j in jobs_before]
        state = api.get("/robots/arm0/state").json()
        assert (
            state["loop_available"]
            and state["last_target"] is not None
            and state["outcomes"]["published"] > 0
        )


# ---------------------------------------------------------------- 2: the router


@pytest.fixture(scope="module")
def peer_states(stack):
    """Joint states seen by a peer session: it talks to sim_robot directly once the router has
    introduced them, so it still hears the sim while the router is down."""
    with open_session(stack_session_settings(stack, "peer")) as session:
        js = JointStates(session)
        wait_until(lambda: js.latest, timeout=15, what="joint states (peer)")
        yield js
        js.close()


def test_a_router_restart_is_survived_by_every_service(stack, bus, api, states, peer_states):
    tracked = reach_new_object(bus, states, (0.06, 0.04), timeout=20, what="before the router kill")
    services_before = {n: pid for n, pid in stack.pids.items() if n != "router"}
    stack.kill("router", signal.SIGKILL)
    wait_until(lambda: not stack.alive("router"), timeout=10, what="the router to die")
    t_down = time.time()
    time.sleep(1.5)  # the router stays down for a while (the fault itself, not a correctness wait)
    # The services are peers that also talk directly: none of them may die of a missing router.
    assert all(stack.alive(n) for n in services_before), stack.logs()
    t_restart = time.monotonic()
    t_restart_wall = time.time()
    stack.restart("router")
    wait_until(
        lambda: readyz(api)[0] == 200,
        timeout=40,
        interval=0.2,
        what="/readyz 200 after the router restart",
    )
    wait_until(
        lambda: alive_services(bus) >= set(keys.SERVICES),
        timeout=30,
        interval=0.3,
        what="every liveliness token back",
    )
    remove(bus, tracked)
    obj = reach_new_object(bus, states, (-0.04, -0.05), timeout=40, what="after the router restart")
    recovery_s = time.monotonic() - t_restart
    RECOVERY.setdefault("router", []).append(recovery_s)
    remove(bus, obj)
    # While the router was down the sim kept publishing (to the peer that knew it) and the arm
    # stayed on the object it tracked: it did not run off toward a stale target.
    seen_by_client = [s for s in states.since(t_down) if s.stamp < t_restart_wall]
    seen_by_peer = [s for s in peer_states.since(t_down) if s.stamp < t_restart_wall]
    worst_mm = max((ee_error(s, tracked.position) * 1e3 for s in seen_by_peer), default=math.nan)
    print(
        f"\nrouter: restart → reach {recovery_s:.2f} s; while down: client got {len(seen_by_client)} joint states, "
        f"peer got {len(seen_by_peer)} ({sum(s.holding for s in seen_by_peer)} holding), worst distance to the tracked object {worst_mm:.2f} mm"
    )
    assert len(seen_by_peer) >= 50
    assert worst_mm < 5.0
    assert {n: pid for n, pid in stack.pids.items() if n != "router"} == services_before
    # With nothing in view after the restart the watchdog holds the arm still.
    held = wait_until(
        lambda: states.latest.holding and states.latest, timeout=10, what="the watchdog to hold"
    )
    time.sleep(0.3)
    q = np.asarray(held.position)
    assert (
        max(float(np.max(np.abs(np.asarray(s.position) - q))) for s in states.since(held.stamp))
        < 1e-3
    )


# ---------------------------------------------------------------- 3: hostile payloads

HOSTILE = [*SMALL_HOSTILE, HUGE_JSON]


EXPECTED_DROP_KINDS = {
    "sim_robot": ("joint_targets", "scene_place", "scene_remove"),
    "perception": ("camera_image",),
    "pinn": ("ik", "jobs", "models"),
    "orchestrator": ("detections", "loop_latency"),
}


def test_hostile_payloads_on_every_key_are_dropped_and_counted(stack, bus, api, states):
    assert len(HUGE_JSON) > 8_000_000
    pids_before = dict(stack.pids)
    before = {s: stats(bus, s).dropped for s in keys.SERVICES}
    obj = place_in_view(bus, (0.05, 0.05))  # the loop is tracking while it is attacked
    # A valid header for a 4×4 image: every hostile payload has the wrong size for it.
    header = (
        ImageHeader(
            stamp=time.time(),
            render_started=time.time(),
            trace_id="hostile",
            robot="arm0",
            intrinsics=CameraIntrinsics(
                width=4, height_px=4, fx=100.0, fy=100.0, cx=2.0, cy=2.0, depth=0.3
            ),
            joint_position=[0.0, 0.0],
        )
        .model_dump_json()
        .encode()
    )
    queryables = [
        keys.PINN_IK,
        keys.PINN_IK_API,
        keys.loop("arm0", "latency"),
        keys.loop("arm0", "state"),
        keys.scene("arm0", "place"),
        keys.scene("arm0", "list"),
        keys.scene("arm0", "state"),
        keys.scene("arm0", "remove"),
        keys.pinn_jobs("submit"),
        keys.pinn_jobs("status"),
        keys.pinn_jobs("cancel"),
        keys.pinn_jobs("list"),
        keys.pinn_models("deploy"),
        keys.pinn_models("plot"),
    ]
    for payload in HOSTILE:
        bus.put(keys.detections("arm0"), payload)
        bus.put(keys.joint_targets("arm0"), payload)
        bus.put(keys.camera_image("arm0"), payload)  # no attachment
        bus.put(keys.camera_image("arm0"), payload, attachment=payload[:4096] or b"{")
        bus.put(keys.camera_image("arm0"), payload, attachment=header)  # wrong size for the header
        for key in queryables:
            for reply in bus.get(key, payload=payload, timeout=5):
                pass  # any answer (ok or err) is fine; not answering is not, see below
    # Every service is alive and counted drops.
    # Every service counted drops under the kind of each key it serves (some huge puts may be
    # shed by the transport under congestion, so "rose", not "rose by exactly n").
    for service, kinds in EXPECTED_DROP_KINDS.items():
        for kind in kinds:
            wait_until(
                lambda: stats(bus, service).dropped.get(kind, 0) > before[service].get(kind, 0),  # noqa: B023 - wait_until calls it now
                timeout=10,
                interval=0.2,
                what=f"{service} counting drops of {kind}",
            )
    print(
        "\ndropped after the hostile payloads:", {s: stats(bus, s).dropped for s in keys.SERVICES}
    )
    assert all(stack.alive(n) for n in pids_before), stack.logs()
    assert dict(stack.pids) == pids_before
    assert alive_services(bus) >= set(keys.SERVICES)
    # The queryables still answer a good request after the bad ones.
    assert json.loads(ask(bus, keys.PINN_IK, {"targets": [[0.5, 0.3]]}))["ok"] is True
    assert json.loads(ask(bus, keys.PINN_IK_API, {"targets": [[0.5, 0.3]]}))["ok"] is True
    assert json.loads(ask(bus, keys.loop("arm0", "state")))["robot"] == "arm0"
    assert json.loads(ask(bus, keys.pinn_models("list"))).get("deployed", {}).get("arm0")
    remove(bus, obj)
    # And the loop still reaches an object.
    obj = reach_new_object(
        bus, states, (-0.06, 0.03), timeout=20, what="after the hostile payloads"
    )
    remove(bus, obj)
    assert readyz(api)[0] == 200
    metrics = api.get("/metrics")
    assert metrics.status_code == 200 and "dropped" in metrics.text
