"""End to end with a user's arm from its URDF: the real stack with robot `ur`, a six-axis arm no
code names (tests/data/arms/six_axis_arm.urdf, tip tool0, its meshes missing on purpose). Nothing
is trained by hand: pinn's fleet bootstrap trains a model from the robot's description alone; the
gateway describes the robot, the loop brings the camera over each object placed in its view, tool
pointing down, /infer answers the arm's poses, and POST /train with only the robot id trains for
the described chain.
"""

from __future__ import annotations

import hashlib
import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from pinnbot_client import Client, Robot, SceneObject, ValidationError

from services.common.messages import RobotDescription
from services.common.robots import know_arm
from services.kinematics import arms, tool_camera, workspace
from services.kinematics.rotations import matrix_quaternion
from services.stack.robots import parse_robot
from services.stack.stack import EmbeddedStack
from tests.conftest import free_port, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

ROBOT = "ur"
URDF = Path(__file__).resolve().parent / "data" / "arms" / "six_axis_arm.urdf"
URDF_TEXT = URDF.read_text(encoding="utf-8")
URDF_JOINTS = [
    j.get("name") for j in ET.fromstring(URDF_TEXT).iter("joint") if j.get("type") != "fixed"
]
REACH_TOL_M = 0.002
HTTP_TIMEOUT_S = 30
TINY = {"hidden": 32, "layers": 2, "heads": 2, "steps": 60, "batch": 128}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e-urdf")
    env = {
        "PINNBOT_PINN_BOOTSTRAP_SPATIAL_S": "10",
        "PINNBOT_PINN_TRAIN_NICE": "0",
        "PINNBOT_GATEWAY_JOB_POLL_S": "0.5",
    }
    robots = [parse_robot(f"{ROBOT}={URDF}:tool0")]
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=env,
        robots=robots,
    ) as s:
        s.wait_ready(timeout=90)
        yield s


@pytest.fixture(scope="module")
def api(stack) -> Iterator[Client]:
    """The client of the stack's gateway (robot `ur` by default), once /readyz answers 200."""
    with Client(stack.base_url, timeout=HTTP_TIMEOUT_S, robot_id=ROBOT) as client:
        client.wait_ready(timeout=60, interval=0.2)
        yield client


@pytest.fixture(scope="module")
def at_ready(api) -> dict:
    """The models and jobs as the stack became ready (before any test trains)."""
    return {"models": api.models(), "jobs": api.jobs()}


@pytest.fixture(scope="module")
def described(api) -> Robot:
    """GET /robots/ur, its description's arm registered in this process as the gateway does."""
    robot = api.robot(ROBOT)
    know_arm(RobotDescription.model_validate(robot.description))
    return robot


def _description(described: Robot) -> RobotDescription:
    return RobotDescription.model_validate(described.description)


def _joints(api) -> np.ndarray:
    return np.asarray(api.robot_state()["joint_positions"], dtype=float)


def test_the_stack_is_ready_with_a_model_bootstrapped_from_the_description(
    api, at_ready, described
):
    models, jobs = at_ready["models"], at_ready["jobs"]
    deployed = models.deployed.get(ROBOT)
    assert deployed, models
    # Nothing trained by hand: the one job is pinn's bootstrap for ur, and its model is deployed.
    assert [j.job_id.startswith(f"bootstrap-{ROBOT}-") for j in jobs] == [True], jobs
    final = jobs[0].wait(timeout=15, poll_s=0.25, raise_on_failure=False)
    assert final.status == "succeeded" and final.model_id == deployed, final
    info = models[deployed]
    assert info.robot["kind"] == "urdf"
    assert info.robot["urdf"] == URDF_TEXT and info.robot["tip_link"] == "tool0"
    assert described.model_id == deployed
    assert described.model_fits is True and described.problem is None


def test_the_gateway_describes_the_users_arm(api, described):
    d = _description(described)
    assert described.robot_id == ROBOT and d.robot == ROBOT
    assert arms.URDF_KEY.match(d.arm), d.arm
    assert d.urdf == URDF_TEXT
    assert d.urdf_sha256 == hashlib.sha256(URDF_TEXT.encode()).hexdigest()
    assert d.tip_link == "tool0"
    assert d.chain is not None and d.chain["tip"] == "tool0" and len(d.chain["joints"]) == 6
    assert [j["name"] for j in d.chain["joints"]] == URDF_JOINTS == d.joint_names
    assert len(d.joint_limits) == 6 and len(d.object_reach_m) == 2 and d.view_height_m > 0
    # The key is the one of the URDF, tip and camera mount it came with (what a process checks).
    assert arms.urdf_key(d.urdf, d.tip_link, np.asarray(d.camera_in_tip)) == d.arm
    listed = {r.robot_id: r for r in api.robots()}
    assert set(listed) == {ROBOT}
    assert listed[ROBOT].arm == d.arm and listed[ROBOT].model_id == described.model_id


def _eye_error(arm: str, q: np.ndarray, target) -> float:
    eye, _ = tool_camera.camera_pose(arm, q)
    return float(np.linalg.norm(eye[:2] - np.asarray(target)))


def _place_in_view(api, arm: str, seen) -> SceneObject:
    """An object where the camera, as it is now, sees camera-frame (x, y) = `seen` on the table."""
    eye, rotation = tool_camera.camera_pose(arm, _joints(api))
    world = tool_camera.table_point(
        eye, rotation, np.asarray(seen), tool_camera.camera_depth(eye, rotation)
    )
    return api.place_object(world[:2])


def test_the_loop_brings_the_camera_over_each_object_tool_down(api, described):
    d = _description(described)
    arm, near, far = d.arm, *d.object_reach_m
    chain = tool_camera.arm_chain(arm)
    for seen in ((0.04, -0.03), (-0.05, 0.03)):
        ee = np.asarray(api.robot_state()["end_effector"][:2])
        obj = _place_in_view(api, arm, seen)
        try:
            target = obj.position[:2]
            assert np.linalg.norm(np.asarray(target) - ee) < 0.1  # a few cm from the end effector
            assert near <= math.hypot(*target) <= far
            t0 = time.monotonic()
            wait_until(
                lambda target=target: _eye_error(arm, _joints(api), target) < REACH_TOL_M,
                timeout=15,
                interval=0.05,
                what="the camera over the object",
            )
            reached_s = time.monotonic() - t0
            time.sleep(0.3)  # and it stays there, looking straight down from the described height
            q = _joints(api)
            eye, rotation = tool_camera.camera_pose(arm, q)
            assert _eye_error(arm, q, target) < REACH_TOL_M
            assert rotation[2, 2] > math.cos(math.radians(2.0))
            assert abs(eye[2] - d.view_height_m) < 0.005
            assert chain.within_limits(q, tol=1e-3)
            assert reached_s < 15
        finally:
            api.remove_object(obj.object_id)

    # Beyond the described reach: refused, the message naming the reach.
    heading = math.atan2(*reversed(api.robot_state()["end_effector"][:2]))
    r = far + 0.1
    with pytest.raises(ValidationError) as refused:
        api.place_object([r * math.cos(heading), r * math.sin(heading)])
    message = str(refused.value.body)
    assert "reach" in message and f"{far:.3g}" in message, message


def _pose_of(chain, q) -> np.ndarray:
    """(x, y, z, qx, qy, qz, qw) of the tool at joints `q`."""
    tip = chain.fk(np.asarray(q))
    return np.array([*tip[:3, 3], *matrix_quaternion(tip[:3, :3])])


def test_infer_answers_the_arms_pose_exactly(api, described):
    chain = tool_camera.arm_chain(_description(described).arm)
    now = _joints(api)
    q = now + np.array([0.2, -0.15, 0.25, 0.1, -0.2, 0.3])
    pose = _pose_of(chain, q)
    answer = api.infer(pose, joint_positions=now)
    assert answer.model_id == described.model_id
    assert answer.reachable[0] and answer.position_error_m[0] < 1e-5
    assert answer.orientation_error_rad[0] < 1e-5
    reached = chain.fk(answer.joint_positions[0])
    assert np.abs(reached[:3, 3] - pose[:3]).max() < 1e-5
    assert chain.within_limits(answer.joint_positions[0])


def test_infer_avoids_collisions_for_an_arm_known_from_its_description(stack, api, described):
    """Collision-free IK for the user's arm: pinn has no file of it, and takes its collision
    geometry from the description's URDF (it was refused as an arm "not described" before)."""
    chain = tool_camera.arm_chain(_description(described).arm)
    now = _joints(api)
    pose = _pose_of(chain, now + np.array([0.1, -0.1, 0.15, 0.05, -0.1, 0.2]))
    body = {
        "robot_id": ROBOT,
        "poses": [{"position": pose[:3].tolist(), "orientation": pose[3:].tolist()}],
        "joint_positions": now.tolist(),
        "avoid_collisions": True,
        "check_path": True,
    }
    with httpx.Client(base_url=stack.base_url, timeout=HTTP_TIMEOUT_S) as http:
        response = http.post("/infer", json=body)
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["reachable"] == [True] and answer["position_error_m"][0] < 1e-5
    reached = chain.fk(np.asarray(answer["joint_positions"][0]))
    assert np.abs(reached[:3, 3] - pose[:3]).max() < 1e-5


def test_infer_puts_a_point_of_the_tool_on_a_position(stack, api, described):
    """`tool_point_m`: the position of a point fixed in the tip's frame (10 cm along its z, a
    fingertip), its orientation free; asked without a pose it is a 422 naming the field."""
    chain = tool_camera.arm_chain(_description(described).arm)
    now = _joints(api)
    point = np.array([0.0, 0.0, 0.1])
    tip = chain.fk(now + np.array([-0.15, 0.1, -0.2, 0.15, 0.1, -0.25]))
    target = tip[:3, :3] @ point + tip[:3, 3]
    body = {
        "robot_id": ROBOT,
        "pose": {"position": target.tolist()},
        "joint_positions": now.tolist(),
        "tool_point_m": point.tolist(),
    }
    with httpx.Client(base_url=stack.base_url, timeout=HTTP_TIMEOUT_S) as http:
        response = http.post("/infer", json=body)
        wrong = http.post(
            "/infer", json={"robot_id": ROBOT, "target": [0.3, 0.2], "tool_point_m": [0, 0, 0.1]}
        )
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["reachable"] and answer["position_error_m"] < 1e-5
    reached = chain.fk(np.asarray(answer["joint_positions"]))
    assert np.abs(reached[:3, :3] @ point + reached[:3, 3] - target).max() < 1e-5
    assert chain.within_limits(answer["joint_positions"])
    assert wrong.status_code == 422 and wrong.json()["field"] == "tool_point_m", wrong.text


def test_infer_keeps_a_look_on_the_table_with_look_down(stack, api, described):
    """`look_down` with the camera's look point (`tool_camera.look_point`) set on a table point
    in view: the answer puts that point there with the camera (the description's mount) looking
    down at the table from above; asked without a tool point it is a 422 naming the field."""
    description = _description(described)
    chain = tool_camera.arm_chain(description.arm)
    mount = np.asarray(description.camera_in_tip)
    now = _joints(api)
    eye, rotation = tool_camera.camera_pose(description.arm, now)
    table = tool_camera.table_point(
        eye, rotation, np.array([0.03, -0.02]), tool_camera.camera_depth(eye, rotation)
    )
    point = tool_camera.look_point(mount, 0.25)
    body = {
        "robot_id": ROBOT,
        "pose": {"position": table.tolist()},
        "joint_positions": now.tolist(),
        "tool_point_m": point.tolist(),
        "look_down": True,
    }
    with httpx.Client(base_url=stack.base_url, timeout=HTTP_TIMEOUT_S) as http:
        response = http.post("/infer", json=body)
        wrong = http.post("/infer", json={**body, "tool_point_m": None})
    assert response.status_code == 200, response.text
    answer = response.json()
    assert answer["reachable"], answer
    q = np.asarray(answer["joint_positions"])
    reached = chain.fk(q)
    assert np.abs(reached[:3, :3] @ point + reached[:3, 3] - table).max() < 1e-5
    new_eye, new_rotation = tool_camera.camera_pose(description.arm, q)
    assert workspace.looks_down(new_eye, -new_rotation[2, 2])
    assert wrong.status_code == 422 and wrong.json()["field"] == "look_down", wrong.text


def test_train_with_only_the_robot_id_trains_for_the_described_chain(api, described):
    job = api.train(robot_id=ROBOT, spatial=TINY)
    final = job.wait(timeout=60, poll_s=0.25, raise_on_failure=False)
    assert final.status == "succeeded", final.error
    models = api.models()
    info = models[final.model_id]
    assert info.robot["kind"] == "urdf" and info.robot["urdf"] == URDF_TEXT
    assert info.robot["tip_link"] == "tool0"
    assert not info.deployed and models.deployed[ROBOT] == described.model_id

    # Bad robots name the field.
    for robot, field in (
        ({"kind": "urdf", "urdf": "<robot name='x'><link name='a'/></robot>"}, "robot.urdf"),
        ({"kind": "urdf", "name": "ur5"}, "robot.name"),
    ):
        with pytest.raises(ValidationError) as refused:
            api.train(robot_id=ROBOT, robot=robot, spatial=TINY)
        assert refused.value.field == field, (robot, refused.value.body)


def test_the_rpa_pipeline_runs_for_the_arm_given_as_its_urdf(stack, tmp_path):
    """`robot --variable URDF:... --variable TIP:tool0 rpa/pipeline.robot`: the paper's automation
    with the arm as an input: trains for it, checks the model on the arm's own held-out poses,
    deploys, places objects within its reach and verifies each is reached, and reports."""
    import json
    import subprocess
    import sys

    from services.stack.stack import PROJECT_ROOT

    summary_path = tmp_path / "summary.json"
    variables = {
        "BASE_URL": stack.base_url, "ROBOT_ID": ROBOT, "URDF": str(URDF), "TIP": "tool0",
        "SPATIAL_STEPS": "400", "SPATIAL_SECONDS": "8", "SPATIAL_HIDDEN": "64", "SPATIAL_LAYERS": "2",
        "SPATIAL_HEADS": "4", "HELD_OUT": "100", "PLACEMENTS": "3", "ARC_M": "0.08",
        "REACH_TIMEOUT": "20 s", "READY_TIMEOUT": "60 s", "TRAIN_TIMEOUT": "90 s",
        "DEMO_DIR": str(tmp_path), "SUMMARY_PATH": str(summary_path),
    }  # fmt: skip
    cmd = [
        sys.executable,
        "-m",
        "robot",
        "--rpa",
        "--outputdir",
        str(tmp_path / "rpa"),
        "--consolecolors",
        "off",
    ]
    for name, value in variables.items():
        cmd += ["--variable", f"{name}:{value}"]
    done = subprocess.run(
        [*cmd, str(PROJECT_ROOT / "rpa" / "pipeline.robot")],
        cwd=PROJECT_ROOT,
        check=False,
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    summary = json.loads(summary_path.read_text())
    assert summary["job_status"] == "succeeded" and summary["deployed_model"] == summary["model_id"]
    assert (
        summary["training"]["robot"]["kind"] == "urdf"
        and summary["training"]["robot"]["tip_link"] == "tool0"
    )
    assert summary["held_out"]["count"] == 100 and summary["held_out"]["solved"] >= 0.99
    assert summary["placements"] == summary["reached"] >= 3
    assert summary["max_final_error_m"] <= REACH_TOL_M
    assert summary["latency_ms"]["end_to_end"]["count"] > 0
