"""The attacks of issue 28 tried from another network namespace (`bench.bus_flood`): the stack of
one robot on mutual TLS with the access rules in this machine's own namespace, its router also
listening on the root end of a veth pair, and an "attacker" namespace at the other end that
reaches the router's port. The attacker (`python -m bench.bus_flood attacker CASE`, a process in
that namespace, stopped by its pid) tries:

- plain TCP, a certificate of another CA, no client certificate, and the orchestrator's
  certificate replayed with a fresh key: each refused (a Zenoh client session cannot open, a
  peer session reaches nobody, and the router answers a raw TLS handshake with an alert), while
  the arm does not move by a microradian;
- the observer's own identity: it hears the joint states, but its joint targets and spoofed joint
  states, its place and deploy queries, its liveliness tokens of sim_robot and the orchestrator
  and its queryable on the scene are all dropped: the arm stays within a microradian, the scene,
  the registry and pinn's deploy count are unchanged, and the loop reaches an object afterwards;
- a flood of refused connection attempts (6 s) and stalled handshakes: the loop reaches an
  object during it, joint states keep flowing, a legitimate session still opens.

Needs root (network namespaces); skipped, with the reason, only where they are not permitted.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import httpx
import numpy as np
import pytest

from bench.bus_flood import REFUSED_CASES, SMALL_BOOTSTRAP, attack_site, legit_open_s
from bench.netns import namespaces_permitted
from services.common import keys
from services.common.messages import SceneState
from services.kinematics.planar2r import Planar2R
from tests.bus_helpers import REACH_TOL_M, JointStates, ee_error, stats, try_ask
from tests.conftest import wait_until
from tests.stack.test_launcher import _gone

# Serial (alone, after the parallel tier): the flood is judged by how soon the router refuses
# each handshake, which a loaded machine delays.
pytestmark = [pytest.mark.e2e, pytest.mark.serial, pytest.mark.timeout(240)]

ROBOT = keys.DEFAULT_ROBOT
STILL_RAD = 1e-6
"""Not moved: no joint further than this from where it was before the attack."""
ROUTER_VERDICT = {
    # what rustls (the router) answers the raw probe of each case
    "plain": "answered 1503",  # a TLS alert record: the bytes are no ClientHello
    "other_ca": "DECRYPT_ERROR",  # BadSignature: the other CA bears the same name, not the key
    "no_cert": "CERTIFICATE_REQUIRED",
    "replay": "DECRYPT_ERROR",  # BadSignature: the CertificateVerify is not the certificate's key's
}


def _namespaces() -> set[str]:
    listing = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, check=True
    ).stdout
    return {line.split()[0] for line in listing.splitlines() if line.strip()}


def _links() -> str:
    return subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    reason = namespaces_permitted()
    if reason:
        pytest.skip(reason)
    prefix = f"pba{os.getpid()}"
    env = {**SMALL_BOOTSTRAP, "PINNBOT_GATEWAY_READY_DEBOUNCE_S": "0.5"}
    pids: dict[str, int] = {}
    with attack_site(tmp_path_factory.mktemp("bus-attacks"), env, prefix, 150) as s:
        assert f"{prefix}a" in _namespaces()
        yield s
        pids = {**s.stack.pids, **{p.name: p.pid for p in s.hosts.processes}}
    # Everything is gone: the namespace, both ends of its veth pair, every process.
    assert f"{prefix}a" not in _namespaces()
    assert prefix not in _links()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not all(_gone(pid) for pid in pids.values()):
        time.sleep(0.1)
    assert all(_gone(pid) for pid in pids.values()), {n: p for n, p in pids.items() if not _gone(p)}


@pytest.fixture(scope="module")
def watch(site):
    """The joint states, heard by the stack's own (observer) session on loopback."""
    states = JointStates(site.stack.session, keep=20_000)
    wait_until(lambda: states.latest, timeout=10, what="joint states")
    yield states
    states.close()


def _at_rest(watch: JointStates) -> list[float]:
    """The arm's position once it has not moved for 0.5 s (no object in view: the loop is idle)."""

    def settled():
        recent = watch.since(time.time() - 0.5)
        if len(recent) < 20:
            return None
        first = np.asarray(recent[0].position)
        if max(float(np.max(np.abs(np.asarray(s.position) - first))) for s in recent) > 1e-9:
            return None
        return recent[-1].position

    return wait_until(settled, timeout=15, interval=0.1, what="the arm at rest")


def _moved_rad(watch: JointStates, since: float, before: list[float]) -> float:
    """How far any joint got from `before` in the states heard since `since` (spoofed ones too)."""
    states = watch.since(since)
    assert len(states) > 50, f"only {len(states)} joint states since the attack began"
    return max(float(np.max(np.abs(np.asarray(s.position) - before))) for s in states)


def _object_ids(session) -> list[str]:
    scene = SceneState.model_validate_json(
        wait_until(lambda: try_ask(session, keys.scene(ROBOT, "state")), what="the scene")
    )
    return sorted(o.object_id for o in scene.objects)


def _reach_an_object(site, watch: JointStates, timeout: float = 20.0) -> float:
    """An object placed through the gateway (HTTP, as a user), reached within 2 mm: seconds."""
    session = site.stack.session
    scene = SceneState.model_validate_json(
        wait_until(lambda: try_ask(session, keys.scene(ROBOT, "state")), what="the scene")
    )
    world = Planar2R().camera_to_world(np.asarray([0.06, 0.04]), np.asarray(scene.joint_positions))
    with httpx.Client(base_url=site.stack.base_url, timeout=10) as client:
        placed = client.post(f"/robots/{ROBOT}/objects", json={"position": world.tolist()})
        assert placed.status_code == 201, placed.text
        t0 = time.monotonic()
        try:
            wait_until(
                lambda: ee_error(watch.latest, world) < REACH_TOL_M,
                timeout=timeout,
                interval=0.02,
                what="the end effector on the object",
            )
            return time.monotonic() - t0
        finally:
            client.delete(f"/robots/{ROBOT}/objects/{placed.json()['object_id']}")


@pytest.mark.parametrize("case", REFUSED_CASES)
def test_a_link_without_an_identity_of_the_ca_is_refused(site, watch, case):
    before = _at_rest(watch)
    t0 = time.time()
    result = site.result(site.start_attacker(case), timeout=40)
    zenoh_, raw = result["zenoh"], result["raw"]
    # A Zenoh client cannot open its session (the router refused the link) ...
    assert zenoh_["client"].startswith("refused: Unable to connect"), result
    # ... and a peer, which opens alone, reached nobody: its targets and its query went nowhere.
    assert zenoh_["peer_routers"] == [] and zenoh_["peer_peers"] == [], result
    assert zenoh_["peer_targets_put"] > 10 and zenoh_["peer_place_replies"] == [], result
    # The router's port was reachable, and the router itself refused the handshake.
    assert raw["tcp"] == "connected" and raw["refused"] is True, result
    assert ROUTER_VERDICT[case] in raw["router"], result
    assert _moved_rad(watch, t0, before) < STILL_RAD


def test_the_observer_reads_but_everything_it_writes_is_dropped(site, watch):
    session = site.stack.session
    before = _at_rest(watch)
    objects_before = _object_ids(session)
    registry = site.stack.data_dir / "models" / "deployments.json"
    registry_before = registry.read_bytes()
    placed_before = stats(session, "sim_robot").counters.get("objects_placed", 0)
    deploys_before = stats(session, "pinn").counters.get("deploys", 0)
    notices: list[bytes] = []
    tokens: list[str] = []
    notice_sub = session.declare_subscriber(
        keys.pinn_deployments("*"), lambda s: notices.append(bytes(s.payload.to_bytes()))
    )
    token_sub = session.liveliness().declare_subscriber(
        keys.alive(), lambda s: tokens.append(str(s.key_expr)), history=True
    )
    try:
        t0 = time.time()
        attacker = site.start_attacker("observer", "--hold-s", "2")
        held = site.wait_step(attacker, "holding", timeout=30)
        time.sleep(0.3)  # a token or queryable let in reaches the router in milliseconds
        alive_now = [
            str(r.ok.key_expr) for r in session.liveliness().get(keys.alive(), timeout=1.0) if r.ok
        ]
        # Queries on the scene while the attacker's queryable is declared: sim_robot answers.
        for _ in range(3):
            assert try_ask(session, keys.scene(ROBOT, "list")) is not None
        result = site.result(attacker, timeout=30)
        time.sleep(0.2)
    finally:
        notice_sub.undeclare()
        token_sub.undeclare()
    z, raw = result["zenoh"], result["raw"]
    # It reads: the joint states reach it, and a read-only query is answered.
    assert z["states_heard"] >= 20 and z["models_list_answered"], result
    assert raw["refused"] is False, result  # its link is kept: what follows is the access rules
    # Every write is dropped by the router: no reply to place or deploy (of the model deployed) ...
    assert z["targets_put"] > 50 and z["place_replies"] == [], result
    assert z["deploy_model"] and z["deploy_replies"] == [], result
    # ... no query reached its queryable, and its tokens exist nowhere.
    assert z["queries_answered"] == [], result
    for token in held["tokens"]:
        assert token not in alive_now and token not in tokens, (token, alive_now, tokens)
    # The arm did not move by a microradian (its spoofed joint states would show here too).
    assert _moved_rad(watch, t0, before) < STILL_RAD
    # The scene and the registry are unchanged.
    assert _object_ids(session) == objects_before
    assert stats(session, "sim_robot").counters.get("objects_placed", 0) == placed_before
    assert registry.read_bytes() == registry_before
    assert stats(session, "pinn").counters.get("deploys", 0) == deploys_before
    assert notices == []
    # The loop keeps running.
    assert _reach_an_object(site, watch) < 20


def test_a_flood_of_connection_attempts_does_not_stop_the_loop(site, watch):
    _at_rest(watch)
    attacker = site.start_attacker(
        "flood", "--seconds", "6", "--concurrency", "16", "--stalled", "50"
    )
    site.wait_step(attacker, "flooding", timeout=30)
    time.sleep(0.5)
    t0 = time.time()
    reach_s = _reach_an_object(site, watch, timeout=10)
    # A new session on the listener under attack (the loopback one has an accept loop of its own).
    open_s = legit_open_s(site.stack, site.endpoint)
    result = site.result(attacker, timeout=30)
    t1 = time.time()
    print(
        f"\nflood: {json.dumps(result)}; reached in {reach_s:.2f} s, a new observer session on "
        f"{site.endpoint} opened in {open_s}"
    )
    assert result["attempts"] > 20 and result["accepted"] == 0, result
    times = [s_.stamp for s_ in watch.since(t0) if s_.stamp <= t1]
    gaps = np.diff(times)
    # Joint states every 5 ms; a gap of half a second would be a stalled sim, not a loaded one
    # (0.25 s was the bound until a run beside another test file's stack missed it).
    assert len(times) > 300 and float(gaps.max()) < 0.5, (
        f"{len(times)} states, gap {gaps.max():.3f} s"
    )
    # Zenoh 1.10 pauses a TLS listener 100 ms after every refused handshake: a new session waits
    # behind the flood's attempts in the backlog (16 at a time here), but gets in.
    assert open_s is not None and open_s < 5, open_s
