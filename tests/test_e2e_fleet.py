"""End to end: two robots of different geometries in one embedded stack (arm0 0.5 + 0.4 m, arm1
0.3 + 0.25 m): each describes itself, pinn deploys the registry's model of each one's geometry
(the registry is seeded with a tiny model per geometry and nothing deployed: training one per
geometry is `tests/pinn/test_fleet.py`'s), /readyz is 200 only then, GET /robots lists both, a
deploy of arm0's model to arm1 is refused (409, nothing changed), and each arm reaches an object
placed in its camera's view.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from pinnbot_client import Client, Conflict

from services.common import keys
from services.common.bus import open_session
from services.common.messages import JointState, SceneState
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R
from services.stack.robots import parse_robots
from services.stack.stack import EmbeddedStack
from tests.bus_helpers import REACH_TOL_M, ask
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(200)]

ROBOTS = {"arm0": Planar2R(0.5, 0.4), "arm1": Planar2R(0.3, 0.25)}
ENV = {"PINNBOT_PINN_FLEET_POLL_S": "0.5"}


def _seed_registry(root) -> None:
    """A tiny model for each robot's geometry, none deployed (the hybrid solver refines its answers)."""
    from services.common.messages import Planar2RSpec, TrainConfig, WorkspaceDataset
    from services.pinn.planar import train
    from services.pinn.registry import Registry

    registry = Registry(root)
    for arm in ROBOTS.values():
        config = TrainConfig(
            robot=Planar2RSpec(link_lengths=list(arm.link_lengths)),
            dataset=WorkspaceDataset(n_train=256, n_eval=64),
            epochs=30,
            hidden=16,
            layers=2,
        )
        result = train(config, make_plots=False, polish_iterations=10)
        registry.save(result, config, result.metrics, {})


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    _seed_registry(root / "data" / "models")
    robots = parse_robots(["arm0=planar2r arm1=planar2r:0.3,0.25"])
    s = EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=ENV,
        robots=robots,
    )
    with s:
        s.wait_ready(timeout=150)
        yield s


@pytest.fixture(scope="module")
def api(stack):
    with Client(stack.base_url, timeout=30) as client:
        client.wait_ready(timeout=30, interval=0.3)
        yield client


@pytest.fixture(scope="module")
def bus(stack):
    with open_session(
        ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])
    ) as session:
        yield session


def test_each_robot_is_described_and_served_by_a_model_of_its_geometry(api):
    robots = {r.robot_id: r for r in api.robots()}
    assert set(robots) == {"arm0", "arm1"}
    assert robots["arm1"].description["link_lengths"] == [0.3, 0.25]
    assert all(r.model_fits for r in robots.values()), robots
    models = api.models()
    specs = {m.model_id: m.robot["link_lengths"] for m in models.models}
    assert specs[models.deployed["arm0"]] == [0.5, 0.4]
    assert specs[models.deployed["arm1"]] == [0.3, 0.25]
    # arm0's model for arm1: refused, naming the difference, and nothing changes.
    with pytest.raises(Conflict) as refused:
        api.deploy(models.deployed["arm0"], robot_id="arm1")
    assert "link_lengths[0]" in refused.value.message, refused.value
    assert api.models() == models
    assert api.ready().ready


def _reach(bus, robot: str, relative) -> float:
    """Place an object at `relative` (camera frame) of `robot`'s arm; seconds until its end
    effector (sim ground truth) settles within REACH_TOL_M of it."""
    arm = ROBOTS[robot]
    latest: list[JointState] = []
    sub = bus.declare_subscriber(
        keys.joint_states(robot),
        lambda s: latest.append(JointState.model_validate_json(s.payload.to_bytes())),
    )
    try:
        scene = SceneState.model_validate_json(ask(bus, keys.scene(robot, "state")))
        world = arm.camera_to_world(np.asarray(relative), np.asarray(scene.joint_positions))
        obj = ask(bus, keys.scene(robot, "place"), {"position": world.tolist()})
        t0 = time.monotonic()
        wait_until(
            lambda: (
                latest
                and np.linalg.norm(np.asarray(latest[-1].end_effector[:2]) - world) < REACH_TOL_M
            ),
            timeout=20,
            what=f"{robot} within {REACH_TOL_M * 1e3:g} mm of its object",
        )
        ask(bus, keys.scene(robot, "remove"), {"object_id": json.loads(obj)["object_id"]})
        return time.monotonic() - t0
    finally:
        sub.undeclare()


def test_both_arms_reach_objects_at_once(bus, api):
    times: dict[str, float] = {}
    errors: list[BaseException] = []

    def run(robot: str, relative) -> None:
        try:
            times[robot] = _reach(bus, robot, relative)
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    threads = [
        threading.Thread(target=run, args=("arm0", (0.06, 0.04))),
        threading.Thread(target=run, args=("arm1", (0.05, -0.03))),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors, errors
    assert set(times) == {"arm0", "arm1"}
