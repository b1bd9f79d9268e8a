"""pinn's answer to an IK request: one planar target through the compiled path, as in a batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.common.messages import IKRequest, IKResponse, TrainConfig, WorkspaceDataset
from services.pinn import ik_requests
from services.pinn.planar import HybridSolver, train

torch.set_num_threads(1)


class OneModel:
    """The registry's side of `ServedModels` (not what these tests are about): one model, deployed
    for arm0."""

    def __init__(self, solver) -> None:
        self._solver = solver

    def deployed(self, robot: str) -> str | None:
        return "m1" if robot == "arm0" else None

    def solver(self, model_id: str):
        if model_id != "m1":
            raise KeyError(model_id)
        return self._solver


@pytest.fixture(scope="module")
def served() -> OneModel:
    config = TrainConfig(
        dataset=WorkspaceDataset(n_train=300, n_eval=200), hidden=16, layers=2, epochs=200, seed=1
    )
    return OneModel(HybridSolver(train(config, make_plots=False, polish_iterations=40).model))


@pytest.mark.parametrize("current", [None, [0.4, -1.1], [-2.0, 2.5]])
def test_one_target_is_answered_as_the_same_target_in_a_batch(served, current) -> None:
    arm = served.solver("m1").arm
    other = [0.3, 0.2]
    for target in ([0.5, 0.3], [0.2, -0.6], [arm.r_max, 0.0], [2.0, 1.0], [0.0, 0.0]):
        one = ik_requests.answer(
            IKRequest(robot="arm0", targets=[target], joint_positions=current), served, "r0"
        )
        two = ik_requests.answer(
            IKRequest(robot="arm0", targets=[target, other], joint_positions=current), served, "r0"
        )
        # what goes on the bus reads back as the same answer
        one = IKResponse.model_validate_json(one.model_dump_json())
        assert one.ok and one.model_id == "m1" and one.replica == "r0"
        assert one.reachable == two.reachable[:1]
        assert one.world_targets == [target]
        np.testing.assert_allclose(
            arm.fk(np.asarray(one.joint_positions[0])),
            arm.fk(np.asarray(two.joint_positions[0])),
            atol=2e-7,
        )
        assert abs(one.position_error_m[0] - two.position_error_m[0]) <= 2e-7
        if one.reachable[0]:
            assert one.position_error_m[0] <= 1e-6
        if current is not None:  # the same elbow as the batch chose, nearest the current pose
            assert np.sign(one.joint_positions[0][1]) == np.sign(two.joint_positions[0][1])


def test_a_target_for_another_robot_or_model_is_refused_on_the_one_target_path(served) -> None:
    answer = ik_requests.answer(IKRequest(robot="arm1", targets=[[0.5, 0.3]]), served, "r0")
    assert not answer.ok and "no model deployed" in answer.error
    answer = ik_requests.answer(
        IKRequest(robot="arm0", targets=[[0.5, 0.3]], model_id="m9"), served, "r0"
    )
    assert not answer.ok and "unknown model_id" in answer.error
    with pytest.raises(ik_requests.BadRequest) as refused:
        ik_requests.answer(
            IKRequest(robot="arm0", targets=[[0.5, 0.3]], joint_positions=[0.1, 0.2, 0.3]),
            served,
            "r0",
        )
    assert refused.value.field == "joint_positions"


def test_a_tool_point_is_refused_without_poses_with_an_aim_or_beyond_2_m() -> None:
    """... and `look_down` without a tool point."""
    from pydantic import ValidationError

    pose = {"position": [0.4, 0.1, 0.0]}
    ok = IKRequest.model_validate({"poses": [pose], "tool_point_m": [0.0, 0.0, 0.3]})
    assert ok.tool_point_m == [0.0, 0.0, 0.3]
    for body, says in (
        ({"targets": [[0.4, 0.1]], "tool_point_m": [0.0, 0.0, 0.3]}, "for spatial poses"),
        (
            {
                "poses": [{**pose, "orientation": [0, 0, 0, 1]}],
                "aim": True,
                "tool_point_m": [0.0, 0.0, 0.3],
            },
            "not an aim",
        ),
        ({"poses": [pose], "tool_point_m": [0.0, 0.0, 2.5]}, "at most 2 m"),
        ({"poses": [pose], "tool_point_m": [0.0, 0.3]}, "tool_point_m"),
        ({"poses": [pose], "tool_point_m": [0.0, float("nan"), 0.3]}, "tool_point_m"),
        ({"poses": [pose], "look_down": True}, "give tool_point_m"),
    ):
        with pytest.raises(ValidationError, match=f"(?s)tool_point_m.*{says}|{says}"):
            IKRequest.model_validate(body)


def test_a_look_down_request_checks_the_view_of_the_camera_the_robot_described() -> None:
    """`look_down` takes the camera mount from the robot's description (`Cells.described`): the
    answer's camera looks down at the table; a robot that described no camera is refused naming
    `look_down`."""
    from services.common.messages import RobotDescription
    from services.kinematics import arms, tool_camera
    from services.kinematics.random_arm import random_chain_urdf
    from services.pinn.cells import Cells
    from services.pinn.spatial import SpatialPinn, SpatialSolver
    from services.pinn.spatial.pose_ik import camera_looks_down

    model = arms.register_urdf(
        random_chain_urdf(np.random.default_rng(104), 4, name="random_chain_4dof"), None
    )
    torch.manual_seed(0)
    solver = SpatialSolver(
        SpatialPinn(model.chain, hidden=16, layers=1, heads=2, position_only=True),
        library_size=300,
    )
    mount = np.asarray(model.camera_in_tip)
    described = RobotDescription.model_construct(camera_in_tip=mount.tolist())
    cells = Cells(describe=lambda robot: described if robot == "arm0" else None)
    # A table point whose plain answer turns the camera from the table (searched for: the
    # request must have something to mend). No joint_positions: no way from them is checked.
    rng = np.random.default_rng(0)
    looks = camera_looks_down(solver, mount)
    point = tool_camera.look_point(mount, 0.3).tolist()
    for _ in range(100):
        radius, heading = rng.uniform(0.3, 0.5), rng.uniform(-np.pi, np.pi)
        body = {
            "poses": [{"position": [radius * np.cos(heading), radius * np.sin(heading), 0.0]}],
            "tool_point_m": point,
        }
        plain = ik_requests.answer(IKRequest.model_validate(body), OneModel(solver), "r0")
        if plain.reachable[0] and not looks(np.asarray(plain.joint_positions))[0]:
            break
    else:
        pytest.fail("no table point's answer turned the camera away")
    request = IKRequest.model_validate({**body, "look_down": True})
    kept = ik_requests.answer(request, OneModel(solver), "r0", cells)
    assert kept.reachable == [True] and looks(np.asarray(kept.joint_positions))[0]
    with pytest.raises(ik_requests.BadRequest) as refused:
        ik_requests.answer(request, OneModel(solver), "r0")
    assert refused.value.field == "look_down" and "camera" in str(refused.value)
