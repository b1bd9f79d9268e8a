"""End to end on mutual TLS (`make up TLS_DIR=...`): the embedded stack with the certificates of
`services.stack.pki`, the router on tls/ applying the access rules and every service a peer
applying them too. The loop reaches an object placed through the gateway, which shows the table
lets each service do its work; the read-only observer hears the joint states, while its joint
targets and its placing of an object change nothing."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.messages import JointTarget, SceneState
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R
from services.stack.stack import EmbeddedStack
from tests.bus_helpers import REACH_TOL_M, JointStates, ee_error, stats, try_ask
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

ARM = Planar2R()


@pytest.fixture(scope="module")
def stack(tmp_path_factory, pki_dir):
    root = tmp_path_factory.mktemp("tls-stack")
    env = {"PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60", "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500"}
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=env,
        tls_dir=pki_dir,
    ) as s:
        s.wait_ready(timeout=120)
        yield s


@pytest.fixture(scope="module")
def observer(stack, pki_dir):
    settings = ServiceSettings(
        zenoh_mode="client",
        zenoh_connect=[stack.router_endpoint],
        zenoh_tls_dir=pki_dir,
        zenoh_tls_identity="observer",
    )
    with open_session(settings) as session:
        yield session


def test_the_router_listens_on_tls(stack):
    assert stack.router_endpoint.startswith("tls/127.0.0.1:")
    with httpx.Client(base_url=stack.base_url, timeout=10) as client:
        wait_until(lambda: client.get("/readyz").status_code == 200, timeout=60, what="/readyz")


def test_the_loop_reaches_an_object_and_the_observer_moves_nothing(stack, observer):
    states = JointStates(observer)  # the observer hears the joint states
    try:
        wait_until(lambda: states.latest, what="joint states heard by the observer")
        scene = SceneState.model_validate_json(
            wait_until(lambda: try_ask(observer, keys.scene("arm0", "state")), what="a scene")
        )
        world = ARM.camera_to_world(np.asarray([0.06, 0.04]), np.asarray(scene.joint_positions))
        with httpx.Client(base_url=stack.base_url, timeout=10) as client:
            placed = client.post("/robots/arm0/objects", json={"position": world.tolist()})
            assert placed.status_code == 201, placed.text
        wait_until(
            lambda: ee_error(states.latest, world) < REACH_TOL_M,
            timeout=20,
            what="the end effector on the object, through the access rules",
        )
        placed_before = stats(observer, "sim_robot").counters.get("objects_placed", 0)
        # The observer tries to drive the arm far away and to place an object of its own.
        t0 = time.time()
        far = JointTarget(stamp=t0, trace_id="observer", robot="arm0", position=[2.5, -2.0])
        while time.time() < t0 + 1.0:
            observer.put(keys.joint_targets("arm0"), far.model_dump_json().encode())
            time.sleep(0.01)
        assert try_ask(observer, keys.scene("arm0", "place"), {"position": [0.5, 0.2]}) is None
        time.sleep(0.2)
        held = states.since(t0)
        assert held and max(ee_error(s, world) for s in held) < REACH_TOL_M
        assert stats(observer, "sim_robot").counters.get("objects_placed", 0) == placed_before
    finally:
        states.close()
