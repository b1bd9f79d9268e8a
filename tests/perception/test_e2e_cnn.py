"""End to end with the CNN locator: the real stack with `PINNBOT_PERCEPTION_LOCATOR=cnn` (the
session's quickly trained locator, `conftest.cnn_locators`, copied into the stack's
`<data_dir>/locators/`) reaches a red sphere placed in view, and with a red cube beside a blue
sphere it reaches the sphere: the target is a shape, not a colour. Last, a locator trained through
the gateway (`POST /train` with `locator`, on the real uvicorn server) is taken up by the running
perception.
"""

from __future__ import annotations

import shutil
import time

import httpx
import numpy as np
import pytest

from services.common import keys
from services.common.messages import LocatorState, SceneObject, SceneState
from services.kinematics.planar2r import Planar2R
from services.perception import store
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
    }
    # Where pinn's locator jobs store theirs too (the last test trains one).
    shutil.copytree(cnn_locators, root / "data" / "locators")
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


def place(bus, relative, **kind) -> SceneObject:
    """An object at `relative` (camera frame) from the arm's current pose."""
    scene = SceneState.model_validate_json(ask(bus, keys.scene("arm0", "state")))
    world = ARM.camera_to_world(np.asarray(relative), np.asarray(scene.joint_positions))
    return SceneObject.model_validate_json(
        ask(bus, keys.scene("arm0", "place"), {"position": world.tolist(), **kind})
    )


def remove(bus, *objects: SceneObject) -> None:
    for obj in objects:
        ask(bus, keys.scene("arm0", "remove"), {"object_id": obj.object_id})


def test_the_arm_reaches_a_sphere_placed_in_view_with_the_cnn(bus, states):
    obj = place(bus, (0.06, 0.04))
    try:
        wait_until(
            lambda: ee_error(states.latest, obj.position) < REACH_TOL_M,
            timeout=15,
            what="the end effector within 2 mm",
        )
        assert stats(bus, "perception").counters.get("detections_with_objects", 0) > 0
    finally:
        remove(bus, obj)


def test_with_a_red_cube_beside_a_blue_sphere_the_arm_reaches_the_sphere(bus, states):
    cube = place(bus, (0.05, 0.06), shape="cube", color=[1.0, 0.0, 0.0])
    sphere = place(bus, (-0.04, -0.05), shape="sphere", color=[0.0, 0.0, 1.0])
    try:
        wait_until(
            lambda: ee_error(states.latest, sphere.position) < REACH_TOL_M,
            timeout=15,
            what="the sphere within 2 mm",
        )
        assert ee_error(states.latest, cube.position) > 0.05
    finally:
        remove(bus, cube, sphere)


TINY_LOCATOR_JOB = {
    "locator": {
        "kind": "cnn",
        "scenario": "objects",
        "n_images": 160,
        "seconds": 5,
        "n_calibration": 20,
        "n_check": 20,
    }
}


def test_a_locator_trained_through_post_train_is_served_by_the_running_perception(stack, bus):
    def served() -> LocatorState:
        return LocatorState.model_validate_json(ask(bus, keys.perception_locator("arm0")))

    before = served()
    assert before.kind == "cnn" and before.locator_id == store.current(stack.data_dir / "locators")
    with httpx.Client(base_url=stack.base_url, timeout=30) as api:
        created = api.post("/train", json=TINY_LOCATOR_JOB)
        assert created.status_code == 202, created.text
        job = created.json()
        assert job["config"] == {
            "locator": {**job["config"]["locator"], **TINY_LOCATOR_JOB["locator"]},
            "deploy": True,
        }
        seen = []
        deadline = time.monotonic() + 120
        while (
            job["status"] not in ("succeeded", "failed", "cancelled")
            and time.monotonic() < deadline
        ):
            time.sleep(0.25)
            job = api.get(f"/train/{job['job_id']}").json()
            seen.append(job["progress"])
    assert job["status"] == "succeeded", job
    assert job["progress"] == 1.0 and seen == sorted(seen) and len(set(seen)) >= 5
    assert job["model_id"] != before.locator_id and "threshold" in job["metrics"]
    assert store.current(stack.data_dir / "locators") == job["model_id"]
    after = wait_until(
        lambda: (s := served()).locator_id == job["model_id"] and s,
        timeout=10,
        what="the new locator served",
    )
    assert after.reloads == before.reloads + 1 and after.threshold == job["metrics"]["threshold"]
    # Served: the next detections come from it (perception keeps answering every image).
    count = stats(bus, "perception").counters.get("detections", 0)
    wait_until(
        lambda: stats(bus, "perception").counters.get("detections", 0) > count + 10,
        timeout=10,
        what="detections",
    )
