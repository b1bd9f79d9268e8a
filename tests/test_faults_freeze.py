"""Fault suite, the loop under stress: the real embedded stack, one stack for the module, watched
through a Zenoh *peer* session (it talks to the services directly once the router introduced
them, so it still sees them while the router is down).

- Hostile payloads sprayed at a few hundred per second for 5 s while an object is tracked: the
  joint target rate stays ≥ 80 % of the camera rate and the drop counters in /metrics rise.
- The router down: the loop goes on peer to peer (a new object is reached during the outage), and
  when joint targets stop coming the watchdog holds the arm within watchdog_s + margin.
- SIGSTOP of pinn: IK queries time out, no joint targets, the watchdog holds, /readyz and
  POST /infer answer (503) within their timeouts; SIGCONT: pinn restarts in place (it was stopped
  past its stall limit) and the loop reaches a new object.
- SIGSTOP of sim_robot: no joint states; /readyz names it once its liveliness lease expires;
  SIGCONT: sim_robot restarts in place and the loop reaches a new object.
- Five SIGKILL + restarts of perception in a row: the loop resumes after each; no process of the
  stack leaks; the orchestrator's stats are sane.
"""

from __future__ import annotations

import math
import re
import signal
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest

from services.common import keys
from tests.bus_helpers import (
    FAULT_STACK_ENV,
    HUGE_JSON,
    SMALL_HOSTILE,
    JointStates,
    JointTargets,
    alive_services,
    ee_error,
    fault_stack,
    http_status,
    proc_alive,
    processes_in_groups,
    reach_new_object,
    readyz,
    remove,
    stats,
)
from tests.conftest import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

WATCHDOG_S = 0.5
"""sim_robot's default `watchdog_s`."""
HOLD_MARGIN_S = 1.5
"""Beyond `watchdog_s`: the sim paces itself to the wall clock, and on the suite's two workers
beside another stack and a browser its hold came 1.44 s after the targets stopped (CI,
2026-12-21; 0.5-0.8 s on a quiet machine). Still far from an arm left moving on a stale target."""
BUS_MODE = "peer"
JOINT_STATES_TIMEOUT_S = 15
"""For conftest's `bus` and `states` fixtures."""
GATEWAY_QUERY_TIMEOUT_S = 3.0
INFER_TIMEOUT_S = 5.0
TIMES: dict[str, list[float]] = {}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with fault_stack(
        tmp_path_factory,
        "faults_freeze",
        FAULT_STACK_ENV,
        times=TIMES,
        times_title="freeze/restart times (s)",
    ) as s:
        yield s


@pytest.fixture(scope="module")
def targets(bus):
    jt = JointTargets(bus)
    yield jt
    jt.close()


def _rate(bus, service: str, counter: str, seconds: float) -> float:
    c0, t0 = stats(bus, service).counters.get(counter, 0), time.monotonic()
    time.sleep(seconds)
    c1, t1 = stats(bus, service).counters.get(counter, 0), time.monotonic()
    return (c1 - c0) / (t1 - t0)


def _assert_holding_still(states: JointStates, since_wall: float, what: str) -> None:
    """The watchdog holds the arm within watchdog_s + margin of `since_wall`, and it stays put."""
    held = wait_until(
        lambda: (s := states.latest) and s.holding and s.stamp > since_wall and s,
        timeout=5,
        what=f"the watchdog to hold ({what})",
    )
    assert held.stamp - since_wall < WATCHDOG_S + HOLD_MARGIN_S, (
        f"{what}: held {held.stamp - since_wall:.2f} s after targets stopped"
    )
    time.sleep(0.3)
    later = states.since(held.stamp)
    assert later and all(s.holding for s in later)
    assert max(abs(v) for s in later[-10:] for v in s.velocity) < 1e-2  # rad/s
    q = np.asarray(held.position)
    assert max(float(np.max(np.abs(np.asarray(s.position) - q))) for s in later) < 1e-3


@contextmanager
def _frozen(stack, name: str):
    """`name` stopped with SIGSTOP for the block (the wall time it stopped is the value), then SIGCONT."""
    stack.kill(name, signal.SIGSTOP)
    try:
        yield time.time()
    finally:
        stack.kill(name, signal.SIGCONT)


def _reach_after_sigcont(stack, bus, api, states, name: str, tracked) -> None:
    """Once `name` is thawed: it restarts in place, a newly placed object is reached (the time is
    kept) and /readyz says 200."""
    t_cont = time.monotonic()
    # Frozen past its stall limit (5 s), the service closes and starts over under the same pid
    # (services/common/stall.py): its peers have dropped it, and a Zenoh session thawed after
    # that does not always get its peer links back (the loop stayed broken without this).
    pid = stack.pids[name]
    wait_until(
        lambda: "restarting in place" in stack.log(name, 20000),
        timeout=10,
        what=f"{name} restarting in place",
    )
    assert stack.pids[name] == pid and stack.alive(name)
    remove(bus, tracked)
    obj = reach_new_object(bus, states, (-0.05, 0.05), timeout=30, what=f"after SIGCONT of {name}")
    TIMES.setdefault(f"{name} SIGCONT → reach", []).append(time.monotonic() - t_cont)
    remove(bus, obj)
    wait_until(
        lambda: readyz(api)[0] == 200, timeout=30, interval=0.2, what="/readyz 200 after SIGCONT"
    )


def _dropped_in_metrics(api) -> dict[str, float]:
    """Dropped messages per service, as /metrics shows them."""
    out: dict[str, float] = {}
    for line in api.get("/metrics").text.splitlines():
        m = re.match(r"pinnbot_dropped_messages_total\{(.*)\} (\S+)$", line)
        if m:
            service = re.search(r'service="([^"]+)"', m.group(1)).group(1)
            out[service] = out.get(service, 0.0) + float(m.group(2))
    return out


# ---------------------------------------------------------------- 1: the loop keeps its rate

QUERYABLES = [
    keys.PINN_IK,
    keys.scene("arm0", "place"),
    keys.scene("arm0", "remove"),
    keys.pinn_jobs("submit"),
    keys.pinn_jobs("status"),
    keys.pinn_models("deploy"),
]


def _spray(bus, stop: threading.Event, sent: dict[str, int], rate_hz: float = 300.0) -> None:
    """Hostile puts on every subscribed key at ~`rate_hz` in all, and the 9 MB payload once a
    second. The hostile queries go from their own thread (`_spray_queries`): a query waits for
    its reply, and under a loaded CI machine those waits had held the puts to 76 a second."""
    put_keys = [keys.detections("arm0"), keys.joint_targets("arm0"), keys.camera_image("arm0")]
    period = 1.0 / rate_hz
    i = 0
    next_huge = time.monotonic()
    next_at = time.monotonic()
    while not stop.is_set():
        payload = SMALL_HOSTILE[i % len(SMALL_HOSTILE)]
        key = put_keys[i % len(put_keys)]
        attachment = (payload[:64] or b"{") if key == keys.camera_image("arm0") and i % 2 else None
        bus.put(key, payload, attachment=attachment)
        sent["puts"] += 1
        if time.monotonic() >= next_huge:
            bus.put(put_keys[(i // 7) % len(put_keys)], HUGE_JSON)
            sent["huge"] += 1
            next_huge += 1.0
        i += 1
        next_at += period
        time.sleep(max(0.0, next_at - time.monotonic()))


def _spray_queries(bus, stop: threading.Event, sent: dict[str, int], rate_hz: float = 15.0) -> None:
    """A hostile query on each queryable in turn at ~`rate_hz`, each waiting for its reply."""
    i = 0
    while not stop.is_set():
        payload = SMALL_HOSTILE[i % len(SMALL_HOSTILE)]
        for _ in bus.get(QUERYABLES[i % len(QUERYABLES)], payload=payload, timeout=1):
            pass
        sent["queries"] += 1
        i += 1
        stop.wait(1.0 / rate_hz)


def test_the_loop_keeps_its_rate_under_a_spray_of_hostile_payloads(
    stack, bus, api, states, targets
):
    obj = reach_new_object(bus, states, (0.06, 0.04), timeout=30, what="before the spray")
    camera_hz = _rate(bus, "sim_robot", "images", 2.0)
    assert camera_hz > 10
    dropped_before = _dropped_in_metrics(api)
    pids_before = dict(stack.pids)

    stop, sent = threading.Event(), {"puts": 0, "queries": 0, "huge": 0}
    sprayers = [
        threading.Thread(target=spray, args=(bus, stop, sent), daemon=True)
        for spray in (_spray, _spray_queries)
    ]
    for sprayer in sprayers:
        sprayer.start()
    try:
        time.sleep(0.5)  # the spray under way
        t0 = time.time()
        time.sleep(5.0)
        t1 = time.time()
    finally:
        stop.set()
        for sprayer in sprayers:
            sprayer.join(5)
    target_hz = targets.count_between(t0, t1) / (t1 - t0)
    spray_hz = sent["puts"] / 5.5
    print(
        f"\nspray: {sent} (~{spray_hz:.0f} puts/s); camera {camera_hz:.1f} Hz; joint targets under the spray {target_hz:.1f} Hz"
    )
    assert spray_hz >= 200 and sent["queries"] >= 5
    assert target_hz >= 0.8 * camera_hz
    # The arm stayed on the object it tracks, and nothing died or restarted.
    assert ee_error(states.latest, obj.position) < 0.005
    assert dict(stack.pids) == pids_before and all(stack.alive(n) for n in pids_before)
    dropped_after = wait_until(
        lambda: (
            (d := _dropped_in_metrics(api))
            and all(d.get(s, 0) > dropped_before.get(s, 0) for s in keys.SERVICES)
            and d
        ),
        timeout=10,
        interval=0.3,
        what="/metrics drop counters rising for every service",
    )
    print(
        "dropped (from /metrics):",
        {s: dropped_after[s] - dropped_before.get(s, 0) for s in keys.SERVICES},
    )
    remove(bus, obj)


# ---------------------------------------------------------------- 2: the router down


def test_with_the_router_down_the_loop_goes_on_peer_to_peer_and_the_watchdog_holds(
    stack, bus, api, states, targets
):
    # What happens (measured): the services are Zenoh peers that the router introduced to each
    # other, and they keep their direct links when it dies. So while it is down the loop keeps
    # running peer to peer — images, detections, IK queries and joint targets all flow, and a
    # scene query from this peer session reaches sim_robot too — and the arm is never left on a
    # stale target. The other half, that targets lost in a gap would not leave the arm moving,
    # is made true here by stopping the targets during the outage (orchestrator frozen): the
    # watchdog holds the arm within watchdog_s + margin.
    tracked = reach_new_object(bus, states, (0.06, 0.04), timeout=30, what="before the router kill")
    services_before = {n: pid for n, pid in stack.pids.items() if n != "router"}
    stack.kill("router", signal.SIGKILL)
    wait_until(lambda: not stack.alive("router"), timeout=10, what="the router to die")
    t_down = time.time()
    try:
        remove(bus, tracked)
        t_place = time.monotonic()
        obj = reach_new_object(
            bus, states, (-0.05, 0.05), timeout=10, what="a new object with the router down"
        )
        TIMES.setdefault("router down: place → reach", []).append(time.monotonic() - t_place)
        n_targets = targets.count_between(t_down, time.time())
        assert n_targets > 0
        status, _ = readyz(api)  # the gateway is a peer too: it still sees everything
        print(f"\nrouter down: {n_targets} joint targets peer to peer, /readyz {status}")

        with _frozen(stack, "orchestrator") as t_stop:
            _assert_holding_still(states, t_stop, "router down, no more targets")
    finally:
        t_restart = time.monotonic()
        stack.restart("router")
    wait_until(
        lambda: alive_services(bus) >= set(keys.SERVICES),
        timeout=30,
        interval=0.3,
        what="every liveliness token",
    )
    wait_until(
        lambda: readyz(api)[0] == 200,
        timeout=40,
        interval=0.2,
        what="/readyz 200 after the router restart",
    )
    remove(bus, obj)
    obj = reach_new_object(bus, states, (0.05, -0.04), timeout=30, what="after the router restart")
    TIMES.setdefault("router restart → reach", []).append(time.monotonic() - t_restart)
    remove(bus, obj)
    assert {n: pid for n, pid in stack.pids.items() if n != "router"} == services_before


# ---------------------------------------------------------------- 3: frozen processes


def test_a_frozen_pinn_stops_the_targets_and_the_gateway_answers_503(
    stack, bus, api, states, targets
):
    obj = reach_new_object(bus, states, (0.06, 0.04), timeout=30, what="before freezing pinn")
    orch_before = stats(bus, "orchestrator").counters
    with _frozen(stack, "pinn") as t_stop:
        # The loop's IK queries time out: no joint target, and the watchdog holds the arm.
        _assert_holding_still(states, t_stop, "pinn frozen")
        settle = (
            t_stop + 0.25 + 0.1
        )  # the loop's ik_timeout_s: a query sent just before may still be answered
        assert targets.count_between(settle, time.time()) == 0
        orch = stats(bus, "orchestrator").counters
        failed_ik = sum(
            orch.get(k, 0) - orch_before.get(k, 0) for k in ("loop_ik_unavailable", "loop_ik_error")
        )
        assert failed_ik > 0, orch
        # The gateway stays responsive: /healthz at once, /readyz and /infer within their timeouts.
        t = time.monotonic()
        assert http_status(api, "/healthz") == 200 and time.monotonic() - t < 1.0
        t = time.monotonic()
        status, missing = readyz(api)
        readyz_s = time.monotonic() - t
        assert status == 503 and any("model" in m or "pinn" in m for m in missing), missing
        assert readyz_s < GATEWAY_QUERY_TIMEOUT_S + 1.5
        t = time.monotonic()
        infer = api.post("/infer", json={"target": [0.5, 0.3]})
        infer_s = time.monotonic() - t
        assert infer.status_code in (503, 504), infer.text
        assert "pinn" in infer.json()["detail"] and infer_s < INFER_TIMEOUT_S + 2.0
        print(
            f"\npinn frozen: /readyz {status} in {readyz_s:.2f} s {missing}; /infer {infer.status_code} in {infer_s:.2f} s: {infer.json()}"
        )
    _reach_after_sigcont(stack, bus, api, states, "pinn", obj)
    assert api.post("/infer", json={"target": [0.5, 0.3]}).status_code == 200


def test_a_frozen_sim_is_reported_and_the_loop_resumes(stack, bus, api, states, targets):
    obj = reach_new_object(bus, states, (0.06, 0.04), timeout=30, what="before freezing sim_robot")
    with _frozen(stack, "sim_robot") as t_stop:
        time.sleep(0.5)
        assert not states.since(t_stop + 0.1), "joint states from a frozen sim"
        # Its liveliness token stays while the session's lease runs (Zenoh's default 10 s), then
        # the others drop it and /readyz names sim_robot.
        t = time.monotonic()
        status, missing = wait_until(
            lambda: (r := readyz(api))[0] == 503 and any("sim_robot" in m for m in r[1]) and r,
            timeout=20,
            interval=0.5,
            what="/readyz naming the frozen sim_robot",
        )
        reported_s = time.time() - t_stop
        print(f"\nsim frozen: /readyz {status} after {reported_s:.1f} s: {missing}")
        TIMES.setdefault("sim SIGSTOP → /readyz names it", []).append(reported_s)
        assert time.monotonic() - t < 20
    _reach_after_sigcont(stack, bus, api, states, "sim_robot", obj)


# ---------------------------------------------------------------- 4: restarts in a row


def test_five_restarts_in_a_row_leave_a_working_loop_and_no_leaked_process(stack, bus, api, states):
    orch_before = stats(bus, "orchestrator").counters
    pids_start = dict(stack.pids)
    old_pids = []
    relatives = [(0.06, 0.04), (-0.05, 0.05), (0.05, -0.04), (-0.06, -0.03), (0.04, 0.06)]
    for i, relative in enumerate(relatives):
        old = stack.pids["perception"]
        old_pids.append(old)
        stack.kill("perception", signal.SIGKILL)
        wait_until(lambda: not stack.alive("perception"), timeout=10, what="perception to die")
        t = time.monotonic()
        stack.restart("perception")
        obj = reach_new_object(
            bus, states, relative, timeout=30, what=f"after restart {i + 1} of perception"
        )
        TIMES.setdefault("perception restart → reach (5 in a row)", []).append(time.monotonic() - t)
        remove(bus, obj)
    # No leak: every killed pid is gone, and the stack's process groups hold only its own processes.
    assert not [p for p in old_pids if proc_alive(p)]
    assert not processes_in_groups(set(old_pids))
    now = dict(stack.pids)
    assert {n: p for n, p in now.items() if n != "perception"} == {
        n: p for n, p in pids_start.items() if n != "perception"
    }
    in_groups = processes_in_groups(set(now.values()))
    assert set(in_groups) == set(now.values()), (
        f"processes beyond the stack's own: {in_groups} vs {now}"
    )
    # The orchestrator's stats are sane: the loop went on, nothing erred.
    orch = stats(bus, "orchestrator")
    c = orch.counters
    assert c.get("joint_targets", 0) > orch_before.get("joint_targets", 0)
    assert c.get("loop_errors", 0) == orch_before.get("loop_errors", 0)
    assert c["detections"] >= c["joint_targets"] == c["loop_published"]
    e2e = orch.latency_ms.get("end_to_end") or []
    assert e2e and all(math.isfinite(v) and 0 <= v < 1000 for v in e2e)
    # Every service's liveliness token is back. One liveliness query can come back empty while
    # the peer session re-learns its links after the restarts (seen once in CI with the loop
    # running), so the tokens are awaited rather than taken from a single query.
    wait_until(
        lambda: alive_services(bus) >= set(keys.SERVICES),
        timeout=15,
        interval=0.3,
        what="every liveliness token after the restarts",
    )
    assert readyz(api)[0] == 200
