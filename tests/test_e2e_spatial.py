"""End to end with a spatial arm: the real stack with the KUKA iiwa and then the Franka Panda
(`PINNBOT_ARM=<arm>`) — sim_robot runs the 7-DOF arm with its end-effector camera, pinn
bootstraps a full-pose PINN for it, and the closed loop brings the camera over each object placed
in its view, tool pointing down. The gateway trains and serves `{"kind": "urdf"}` models over HTTP.
"""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest

from services.common import keys
from services.common.messages import JointState, Obstacle, SceneObject, SceneState
from services.kinematics import tool_camera
from services.kinematics.rotations import matrix_quaternion
from services.stack.stack import EmbeddedStack
from tests.bus_helpers import ask, stats
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

REACH_TOL_M = 0.002
CAMERA_HEIGHT_M = 0.35
TINY_PANDA_JOB = {
    "robot": {"kind": "urdf", "name": "franka_panda"},
    "spatial": {"hidden": 32, "layers": 2, "heads": 2, "steps": 60, "batch": 128},
}


@pytest.fixture(scope="module", params=["kuka_iiwa", "franka_panda"])
def arm(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def stack(tmp_path_factory, arm):
    root = tmp_path_factory.mktemp(f"e2e-{arm}")
    env = {
        "PINNBOT_ARM": arm,
        "PINNBOT_PINN_BOOTSTRAP_SPATIAL_S": "8",
        "PINNBOT_PINN_TRAIN_NICE": "0",
        "PINNBOT_ORCHESTRATOR_SPATIAL_CAMERA_HEIGHT_M": str(CAMERA_HEIGHT_M),
        "PINNBOT_GATEWAY_JOB_POLL_S": "0.5",
    }
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=env,
    ) as s:
        s.wait_ready(timeout=150)
        yield s


def eye_error(arm: str, state: JointState, target) -> float:
    """Horizontal distance (m) of the camera eye from a table point."""
    eye, _ = tool_camera.camera_pose(arm, np.asarray(state.position))
    return float(np.linalg.norm(eye[:2] - np.asarray(target)))


def place_in_view(bus, arm: str, seen=(0.05, -0.04)) -> SceneObject:
    """An object where the camera, as it is now, sees camera-frame (x, y) = `seen` on the table."""
    scene = SceneState.model_validate_json(ask(bus, keys.scene("arm0", "state")))
    eye, rotation = tool_camera.camera_pose(arm, np.asarray(scene.joint_positions))
    world = tool_camera.table_point(
        eye, rotation, np.asarray(seen), tool_camera.camera_depth(eye, rotation)
    )
    return SceneObject.model_validate_json(
        ask(bus, keys.scene("arm0", "place"), {"position": world[:2].tolist()})
    )


def remove(bus, obj: SceneObject) -> None:
    ask(bus, keys.scene("arm0", "remove"), {"object_id": obj.object_id})


def test_the_spatial_arm_brings_its_camera_over_each_object_tool_down(arm, bus, states):
    assert len(states.latest.position) == 7
    for seen in ((0.05, -0.04), (-0.06, 0.03)):
        obj = place_in_view(bus, arm, seen)
        try:
            t0 = time.time()
            wait_until(
                lambda: eye_error(arm, states.latest, obj.position) < REACH_TOL_M,  # noqa: B023 - wait_until calls it now
                timeout=15,
                what="the camera over the object",
            )
            reached_s = time.time() - t0
            time.sleep(0.3)  # and it stays there, looking straight down from the loop's height
            q = np.asarray(states.latest.position)
            eye, rotation = tool_camera.camera_pose(arm, q)
            assert eye_error(arm, states.latest, obj.position) < REACH_TOL_M
            assert abs(eye[2] - CAMERA_HEIGHT_M) < 0.005
            assert rotation[2, 2] > np.cos(np.radians(1.0))
            chain = tool_camera.arm_chain(arm)
            assert chain.within_limits(q, tol=1e-3)
            assert reached_s < 15
        finally:
            remove(bus, obj)
    orch = stats(bus, "orchestrator")
    assert orch.counters.get("joint_targets", 0) > 0 and orch.latency_ms.get("end_to_end")


def test_in_a_cell_with_an_obstacle_every_object_is_reached_without_a_touch(
    arm, bus, states, stack
):
    if arm != "kuka_iiwa":
        pytest.skip("once, on the iiwa stack")
    pillar = {"shape": "cylinder", "position": [-0.6, -0.6, 0.4], "radius": 0.05, "height": 0.8}
    added = Obstacle.model_validate_json(ask(bus, keys.scene("arm0", "obstacle_add"), pillar))
    try:
        for seen in ((0.05, -0.04), (-0.06, 0.03)):
            obj = place_in_view(bus, arm, seen)
            try:
                wait_until(
                    lambda: eye_error(arm, states.latest, obj.position) < REACH_TOL_M,  # noqa: B023 - wait_until calls it now
                    timeout=30,  # the first guarded answer waits for the arm's collision model
                    what="the camera over the object",
                )
            finally:
                remove(bus, obj)
        scene = SceneState.model_validate_json(ask(bus, keys.scene("arm0", "state")))
        assert scene.obstacles == [added] and scene.arm_contacts == 0
        assert stats(bus, "sim_robot").counters.get("arm_contacts", 0) == 0
        # pinn built the iiwa's collision model once the cell had an obstacle (the loop's guarded
        # requests use it; the blocked case is tests/orchestrator/test_loop.py and test_cells.py)
        assert "collision model of kuka_iiwa" in (stack.log_dir / "pinn.log").read_text()
    finally:
        ask(bus, keys.scene("arm0", "obstacle_remove"), {"obstacle_id": added.obstacle_id})


def _pose_of(chain, q) -> dict:
    tip = chain.fk(np.asarray(q))
    return {"position": tip[:3, 3].tolist(), "orientation": matrix_quaternion(tip[:3, :3])}


def test_the_gateway_trains_and_serves_urdf_arms(arm, stack):
    if arm != "kuka_iiwa":
        pytest.skip("the HTTP half runs once, on the iiwa stack")
    with httpx.Client(base_url=stack.base_url, timeout=30) as api:
        # The deployed (bootstrap) iiwa model answers a pose for arm0.
        iiwa = tool_camera.arm_chain(arm)
        q = iiwa.mid_pose() + 0.3
        answer = api.post(
            "/infer", json={"pose": _pose_of(iiwa, q), "joint_positions": iiwa.mid_pose().tolist()}
        )
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert (
            body["reachable"]
            and body["position_error_m"] < 1e-5
            and body["orientation_error_rad"] < 1e-5
        )
        reached = iiwa.fk(np.asarray(body["joint_positions"]))
        assert np.abs(reached[:3, 3] - _pose_of(iiwa, q)["position"]).max() < 1e-5

        # Several solutions: distinct exact ones, best first, the best as the joints.
        several = api.post(
            "/infer",
            json={"pose": _pose_of(iiwa, q), "solutions": 6, "cost": "farthest_from_limits"},
        )
        assert several.status_code == 200, several.text
        body = several.json()
        assert 2 <= len(body["solutions"]) <= 6 and body["reason"] == ""
        assert body["solutions"][0] == body["joint_positions"]
        reached = iiwa.fk(np.asarray(body["solutions"]))
        assert np.abs(reached[:, :3, 3] - _pose_of(iiwa, q)["position"]).max() < 1e-5
        assert max(body["solution_position_error_m"]) < 1e-5

        # The way there checked too: from the joints the arm holds, a free straight path.
        guarded = api.post(
            "/infer",
            json={
                "pose": _pose_of(iiwa, q),
                "joint_positions": iiwa.mid_pose().tolist(),
                "avoid_collisions": True,
                "check_path": True,
            },
        )
        assert guarded.status_code == 200, guarded.text
        assert guarded.json()["reachable"] and guarded.json()["position_error_m"] < 1e-5

        # A Panda model trained over HTTP (not deployed) serves poses by its model id.
        job = api.post("/train", json={**TINY_PANDA_JOB, "robot_id": "arm0"})
        assert job.status_code in (200, 201, 202), job.text
        job_id = job.json()["job_id"]
        final = wait_until(
            lambda: (
                (j := api.get(f"/train/{job_id}").json())["status"] in ("succeeded", "failed") and j
            ),
            timeout=120,
            what="the Panda job",
        )
        assert final["status"] == "succeeded", final.get("error")
        panda = tool_camera.arm_chain("franka_panda")
        rng = np.random.default_rng(5)
        qs = rng.uniform(panda.lower, panda.upper, (20, panda.dof))
        batch = api.post(
            "/infer",
            json={"poses": [_pose_of(panda, qi) for qi in qs], "model_id": final["model_id"]},
        )
        assert batch.status_code == 200, batch.text
        out = batch.json()
        assert out["count"] == 20 and out["model_id"] == final["model_id"]
        assert sum(out["reachable"]) >= 19 and len(out["orientation_error_rad"]) == 20
        models = {m["model_id"]: m for m in api.get("/models").json()["models"]}
        assert models[final["model_id"]]["robot"] == {
            "kind": "urdf",
            "name": "franka_panda",
            "position_only": False,
        }
        assert not models[final["model_id"]]["deployed"]

        # Bad bodies name the field.
        for bad, field in (
            (
                {"pose": {"position": [0.5, 0, 0.4], "orientation": [0, 0, 0, 0]}},
                "pose.orientation",
            ),
            ({"pose": {"position": [0.5, 0, 0.4]}}, "poses.0.orientation"),
            ({"target": [0.5, 0.3]}, "poses"),
            ({"pose": _pose_of(iiwa, q), "solutions": 0}, "solutions"),
            ({"pose": _pose_of(iiwa, q), "cost": "cheapest"}, "cost"),
            (
                {"pose": _pose_of(iiwa, q), "avoid_collisions": True, "check_path": True},
                "check_path",
            ),
            ({"robot": {"kind": "urdf", "name": "ur5"}}, "robot.name"),
        ):
            path = "/train" if "robot" in bad else "/infer"
            refused = api.post(path, json=bad)
            assert refused.status_code == 422, (bad, refused.text)
            assert refused.json()["field"] == field, (bad, refused.json())
