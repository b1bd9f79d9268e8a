"""End to end with the CNN locator: the real stack with `PINNBOT_PERCEPTION_LOCATOR=cnn` (the
session's quickly trained locator, `conftest.cnn_locators`) reaches a red sphere placed in view,
and with a red cube beside a blue sphere it reaches the sphere: the target is a shape, not a colour.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.common import keys
from services.common.messages import SceneObject, SceneState
from services.kinematics.planar2r import Planar2R
from services.stack.stack import EmbeddedStack
from tests.bus_helpers import REACH_TOL_M, ask, ee_error, proc_alive, stats
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

ARM = Planar2R()


@pytest.fixture(scope="module")
def stack(tmp_path_factory, cnn_locators):
    root = tmp_path_factory.mktemp("e2e_cnn")
    env = {
        "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60",
        "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500",
        "PINNBOT_PERCEPTION_LOCATOR": "cnn",
        "PINNBOT_PERCEPTION_LOCATOR_DIR": str(cnn_locators),
    }
    s = EmbeddedStack(router_port=free_port(), http_port=free_port(), data_dir=root / "data", log_dir=root / "logs", env=env)
    with s:
        s.wait_ready(timeout=90)
        pids = dict(s.pids)
        yield s
    for name, pid in pids.items():
        assert not proc_alive(pid), f"{name} (pid {pid}) still running after stop"


def place(bus, relative, **kind) -> SceneObject:
    """An object at `relative` (camera frame) from the arm's current pose."""
    scene = SceneState.model_validate_json(ask(bus, keys.scene("arm0", "state")))
    world = ARM.camera_to_world(np.asarray(relative), np.asarray(scene.joint_positions))
    return SceneObject.model_validate_json(ask(bus, keys.scene("arm0", "place"), {"position": world.tolist(), **kind}))


def remove(bus, *objects: SceneObject) -> None:
    for obj in objects:
        ask(bus, keys.scene("arm0", "remove"), {"object_id": obj.object_id})


def test_the_arm_reaches_a_sphere_placed_in_view_with_the_cnn(bus, states):
    obj = place(bus, (0.06, 0.04))
    try:
        wait_until(lambda: ee_error(states.latest, obj.position) < REACH_TOL_M, timeout=15, what="the end effector within 2 mm")
        assert stats(bus, "perception").counters.get("detections_with_objects", 0) > 0
    finally:
        remove(bus, obj)


def test_with_a_red_cube_beside_a_blue_sphere_the_arm_reaches_the_sphere(bus, states):
    cube = place(bus, (0.05, 0.06), shape="cube", color=[1.0, 0.0, 0.0])
    sphere = place(bus, (-0.04, -0.05), shape="sphere", color=[0.0, 0.0, 1.0])
    try:
        wait_until(lambda: ee_error(states.latest, sphere.position) < REACH_TOL_M, timeout=15, what="the sphere within 2 mm")
        assert ee_error(states.latest, cube.position) > 0.05
    finally:
        remove(bus, cube, sphere)
