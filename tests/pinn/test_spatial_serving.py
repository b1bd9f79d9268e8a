"""Spatial arms in the pinn service: the registry stores and loads spatial PINNs, `solve_poses`
answers `Pose` messages, a training job for `{"kind": "urdf"}` runs in the worker and deploys,
and the IK queryable serves poses for a spatial robot next to the planar one.

Models are tiny (a few seconds of training at most): the DLS refinement makes the served answers
exact whatever the seed quality, which is what these tests check; the network's own accuracy is
measured by `python -m bench.ik_spatial`.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from services.common import keys
from services.common.bus import open_session
from services.common.messages import (
    JobSubmit,
    Obstacle,
    ObstacleSet,
    Pose,
    SpatialTraining,
    TrainConfig,
    UrdfSpec,
)
from services.common.runtime import ServiceRuntime
from services.kinematics.planar2r import Planar2R
from services.kinematics.rotations import matrix_quaternion
from services.pinn.config import PinnSettings
from services.pinn.node import PinnNode, registry_root
from tests.conftest import wait_until
from tests.pinn.test_node import ik, query, tiny_model_ids

TINY_SPATIAL = TrainConfig(
    robot=UrdfSpec(name="kuka_iiwa"),
    spatial=SpatialTraining(hidden=32, layers=2, heads=2, steps=40, batch=128),
)


@functools.lru_cache(maxsize=1)
def _tiny_spatial():
    from services.pinn.spatial import spatial_training_config, train_spatial

    return train_spatial(spatial_training_config(TINY_SPATIAL))


def reachable_poses(chain, n: int, seed: int = 0) -> tuple[np.ndarray, list[Pose]]:
    """Poses of random in-limit configurations: (the configurations, the Pose messages)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, (n, chain.dof))
    tips = chain.fk(q)
    return q, [
        Pose(position=t[:3, 3].tolist(), orientation=matrix_quaternion(t[:3, :3])) for t in tips
    ]


def test_the_registry_stores_and_loads_a_spatial_pinn(tmp_path):
    from services.pinn.registry import Registry
    from services.pinn.spatial import SpatialPinn

    registry = Registry(tmp_path)
    result = _tiny_spatial()
    model_id = registry.save_spatial(result, TINY_SPATIAL, {"loss.png": b"\x89PNG fake"})
    info = registry.info(model_id)
    assert info.robot == UrdfSpec(name="kuka_iiwa") and info.config["robot"]["kind"] == "urdf"
    assert info.metrics["steps"] == 40.0
    model = registry.load(model_id)
    assert isinstance(model, SpatialPinn) and model.model_id == model_id
    for name, tensor in result.model.state_dict().items():
        assert np.array_equal(model.state_dict()[name].numpy(), tensor.numpy())
    assert [m.model_id for m in registry.list()] == [model_id]
    assert registry.plot_path(model_id, "loss.png").read_bytes() == b"\x89PNG fake"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]

    # A tampered weights file is refused, naming the mismatch.
    weights = tmp_path / model_id / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-1] + b"\x00")
    with pytest.raises(ValueError, match="sha256"):
        registry.load(model_id)


def test_solve_poses_single_and_batch_reach_every_pose_within_limits():
    from services.pinn.spatial import SINGLE_POSE_LIMIT, SpatialSolver, solve_poses

    solver = SpatialSolver(_tiny_spatial().model, library_size=2000)
    chain = solver.model.chain
    _q, poses = reachable_poses(chain, 40)
    for subset in (poses[:3], poses):  # the single-pose path, then the batch path
        assert (len(subset) <= SINGLE_POSE_LIMIT) == (subset is not poses)
        answer = solve_poses(solver, subset, current=chain.mid_pose())
        assert answer.solved.all()
        assert answer.position_error_m.max() < 1e-5 and answer.orientation_error_rad.max() < 1e-5
        assert chain.within_limits(answer.joint_positions).all()
        reached = chain.fk(answer.joint_positions)
        targets = np.array([p.position for p in subset])
        assert np.abs(reached[:, :3, 3] - targets).max() < 1e-5


def test_solve_poses_stays_at_the_current_joints_when_they_already_reach_the_pose():
    from services.pinn.spatial import SpatialSolver, solve_poses

    solver = SpatialSolver(_tiny_spatial().model, library_size=0)
    q, poses = reachable_poses(solver.model.chain, 5, seed=4)
    for q_i, pose in zip(q, poses):
        # The redundant arm has many solutions; the answer must be the one it is already at.
        answer = solve_poses(solver, [pose], current=q_i)
        assert np.abs(answer.joint_positions[0] - q_i).max() < 1e-4


def test_a_small_tool_move_is_a_small_joint_move_on_the_current_branch():
    from services.kinematics import tool_camera
    from services.pinn.spatial import SpatialSolver, solve_poses

    solver = SpatialSolver(_tiny_spatial().model, library_size=0)
    chain = solver.model.chain
    start = solver.ik.solve(
        tool_camera.tip_pose_for_camera("kuka_iiwa", [0.55, 0.0, 0.35], 0.0), [chain.mid_pose()]
    ).q
    for dx, dy in ((0.03, 0.0), (0.0, -0.04), (-0.05, 0.05)):
        goal = tool_camera.tip_pose_for_camera("kuka_iiwa", [0.55 + dx, dy, 0.35], 0.0)
        pose = Pose(position=goal[:3, 3].tolist(), orientation=matrix_quaternion(goal[:3, :3]))
        answer = solve_poses(solver, [pose], current=start)
        assert answer.solved[0]
        # A few centimetres of tool motion: no joint swings to another branch of the redundancy.
        assert np.abs(answer.joint_positions[0] - start).max() < 0.25


@pytest.mark.parametrize(
    "poses, current, field",
    [
        ([Pose(position=[0.5, 0.0, 0.4])], None, "poses.0.orientation"),
        ([Pose(position=[0.5, 0.0, 0.4], orientation=[0, 0, 0, 1])], [0.0, 0.1], "joint_positions"),
    ],
)
def test_solve_poses_refuses_what_it_cannot_take_naming_the_field(poses, current, field):
    from services.pinn.spatial import PoseRequestError, SpatialSolver, solve_poses

    with pytest.raises(PoseRequestError) as info:
        solve_poses(SpatialSolver(_tiny_spatial().model, library_size=0), poses, current)
    assert info.value.field == field


def test_pose_messages_refuse_a_quaternion_that_is_not_a_rotation():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="orientation"):
        Pose(position=[0.5, 0, 0.4], orientation=[0, 0, 0, 0])
    assert Pose(position=[0, 0, 0], orientation=[0, 0, 0, 1.2]).orientation == [0, 0, 0, 1.0]


@pytest.mark.transport
def test_a_urdf_job_trains_deploys_and_the_node_serves_poses_next_to_the_planar_arm(
    tmp_path, router_endpoint, session
):
    from services.pinn.registry import Registry

    (planar,) = tiny_model_ids(registry_root(tmp_path), 1)
    Registry(registry_root(tmp_path)).deploy("arm0", planar)
    settings = PinnSettings(
        zenoh_connect=[router_endpoint], data_dir=tmp_path, bootstrap=False, train_nice=0
    )
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as pinn,
    ):
        wait_until(
            lambda: ik(session, {"targets": [[0.5, 0.3]]}).ok, timeout=10, what="the pinn node"
        )
        submit = JobSubmit(job_id="iiwa-1", robot_id="arm1", config=TINY_SPATIAL, deploy=True)
        _body, err = query(session, keys.pinn_jobs("submit"), submit.model_dump(mode="json"))
        assert err is None, err
        final = wait_until(
            lambda: (p := pinn.jobs.status("iiwa-1")).status in ("succeeded", "failed") and p,
            timeout=90,
            what="the job",
        )
        assert final.status == "succeeded", final.error
        assert pinn.deployed("arm1") == final.model_id and pinn.deployed("arm0") == planar
        assert "raw_position_error_median_m" in final.metrics and final.plots == ["loss.png"]

        chain = pinn.served.solver(final.model_id).model.chain
        _q, poses = reachable_poses(chain, 3, seed=7)
        request = {
            "robot": "arm1",
            "poses": [p.model_dump() for p in poses],
            "joint_positions": chain.mid_pose().tolist(),
        }
        answer = ik(session, request)
        assert answer.ok and answer.model_id == final.model_id and all(answer.reachable)
        assert max(answer.position_error_m) < 1e-5 and max(answer.orientation_error_rad) < 1e-5
        assert (
            np.abs(
                chain.fk(np.array(answer.joint_positions))[:, :3, 3] - [p.position for p in poses]
            ).max()
            < 1e-5
        )

        # Several solutions travel on the bus: distinct, exact, the best one as the joints.
        several = ik(session, {**request, "poses": request["poses"][:2], "solutions": 4})
        assert several.ok and len(several.solutions) == 2 and several.reason == ["", ""]
        for i, found in enumerate(several.solutions):
            assert 1 <= len(found) <= 4 and found[0] == several.joint_positions[i]
            assert max(several.solution_position_error_m[i]) < 1e-5
            reached = chain.fk(np.array(found))[:, :3, 3]
            assert np.abs(reached - poses[i].position).max() < 1e-5

        # The planar arm answers both its elbows, the one nearer its joints first.
        elbows = ik(
            session,
            {
                "robot": "arm0",
                "targets": [[0.5, 0.3], [2.0, 0.0]],
                "joint_positions": [0.1, 0.5],
                "solutions": 2,
            },
        )
        assert elbows.ok and elbows.reason == ["", "unreachable"] and elbows.solutions[1] == []
        (near, far) = elbows.solutions[0]
        assert near == elbows.joint_positions[0] and near[1] > 0 > far[1]
        reached = Planar2R().fk(np.array([near, far]))
        assert np.abs(reached - [0.5, 0.3]).max() < 1e-6
        assert max(elbows.solution_position_error_m[0]) < 1e-6

        # Collision-free IK follows the obstacles the robot's cell publishes.
        inside = {**request, "poses": request["poses"][:1], "avoid_collisions": True}
        # The first check builds the iiwa's collision model (seconds; over 5 under the suite's load)
        assert ik(session, inside, timeout=30).reason == [""]
        ball = Obstacle(shape="sphere", position=poses[0].position, radius=0.08, obstacle_id="b")
        session.put(
            keys.obstacles("arm1"), ObstacleSet(robot="arm1", obstacles=[ball]).model_dump_json()
        )
        blocked = wait_until(
            lambda: (a := ik(session, inside)).reason == ["collision"] and a,
            timeout=30,
            what="the obstacle to block the pose",
        )
        assert blocked.ok and blocked.reachable == [False]
        session.put(keys.obstacles("arm1"), ObstacleSet(robot="arm1").model_dump_json())
        wait_until(
            lambda: ik(session, inside).reachable == [True], timeout=10, what="the pose free"
        )

        # Each robot's model answers only its own kind of target, and the refusal names the field.
        dropped = runtime.drops.snapshot().get("ik", 0)
        wrong = [
            ({"robot": "arm1", "targets": [[0.5, 0.3]]}, "poses"),
            ({"robot": "arm0", "poses": [poses[0].model_dump()]}, "targets"),
            ({"robot": "arm1", "poses": [{"position": [0.5, 0.0, 0.4]}]}, "poses.0.orientation"),
            (
                {"robot": "arm1", "poses": [poses[0].model_dump()], "joint_positions": [0.1, 0.2]},
                "joint_positions",
            ),
            ({"robot": "arm1", "poses": [{"position": [0.5, "x", 0.4]}]}, "poses.0.position.1"),
            ({"robot": "arm1", "poses": [poses[0].model_dump()], "solutions": 17}, "solutions"),
            ({"robot": "arm1", "poses": [poses[0].model_dump()], "cost": "cheapest"}, "cost"),
            (
                {"robot": "arm0", "targets": [[0.5, 0.3]], "avoid_collisions": True},
                "avoid_collisions",
            ),
        ]
        for request, field in wrong:
            refused = ik(session, request)
            assert not refused.ok and refused.error.startswith(field), (request, refused.error)
        assert runtime.drops.snapshot().get("ik", 0) == dropped + len(wrong)

        # The model list shows both kinds.
        listing = json.loads(query(session, keys.pinn_models("list"))[0])
        kinds = {m["model_id"]: m["robot"]["kind"] for m in listing["models"]}
        assert kinds == {planar: "planar2r", final.model_id: "urdf"}
        assert listing["deployed"] == {"arm0": planar, "arm1": final.model_id}


@pytest.mark.transport
def test_a_deployed_model_for_another_arm_is_replaced_by_a_bootstrap_for_this_one(
    tmp_path, router_endpoint
):
    from services.pinn.registry import Registry

    (planar,) = tiny_model_ids(registry_root(tmp_path), 1)
    Registry(registry_root(tmp_path)).deploy("arm0", planar)
    settings = PinnSettings(
        zenoh_connect=[router_endpoint],
        data_dir=tmp_path,
        arm="kuka_iiwa",
        bootstrap=True,
        bootstrap_spatial_s=2,
        train_nice=0,
    )
    with (
        open_session(settings) as s,
        ServiceRuntime(s, "pinn") as runtime,
        PinnNode(s, runtime, settings) as pinn,
    ):
        assert pinn.bootstrap_job is not None
        final = wait_until(
            lambda: (
                (p := pinn.jobs.status(pinn.bootstrap_job)).status in ("succeeded", "failed") and p
            ),
            timeout=60,
            what="the bootstrap",
        )
        assert final.status == "succeeded", final.error
        deployed = pinn.deployed("arm0")
        assert deployed == final.model_id != planar
        assert pinn.registry.info(deployed).robot == UrdfSpec(name="kuka_iiwa")
