"""The hybrid serving path: exact to 1e-6 m, nearest branch, unreachable and singular targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from services.common.messages import LineDataset, TrainConfig, WorkspaceDataset
from services.kinematics.planar2r import Planar2R, wrap_angle
from services.pinn.planar import HybridSolver, sample_workspace, train
from services.pinn.planar.solver import BLOCK_ROWS

# One intra-op thread, as the service runs it: on this shared 2-core box more threads only spin.
torch.set_num_threads(1)

GEOMETRIES = [(0.5, 0.4), (0.3, 0.7)]


def workspace_model(l1: float, l2: float):
    config = TrainConfig(
        robot={"link_lengths": [l1, l2]},
        dataset=WorkspaceDataset(n_train=300, n_eval=200),
        hidden=16,
        layers=2,
        epochs=200,
        seed=1,
    )
    return train(config, make_plots=False, polish_iterations=40).model


@pytest.fixture(scope="module")
def solvers() -> dict[tuple[float, float], HybridSolver]:
    return {g: HybridSolver(workspace_model(*g)) for g in GEOMETRIES}


@pytest.fixture(scope="module")
def line_solver() -> HybridSolver:
    cfg = TrainConfig(dataset=LineDataset(n_collocation=64), hidden=16, layers=2, epochs=100)
    return HybridSolver(train(cfg, make_plots=False, polish_iterations=30).model)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_served_answers_are_exact_for_random_reachable_targets(solvers, geometry) -> None:
    solver = solvers[geometry]
    arm = solver.arm
    rng = np.random.default_rng(10)
    targets = sample_workspace(arm, 5000, rng, boundary_share=0.1)
    current = rng.uniform(-math.pi, math.pi, (5000, 2))
    res = solver.solve(targets, current)
    assert res.reachable.all()
    err = np.linalg.norm(arm.fk(res.joint_positions) - targets, axis=-1)
    assert err.max() <= 1e-6
    np.testing.assert_allclose(res.position_error_m, err, atol=1e-12)
    # the refinement does the work, not the closed-form fallback
    assert res.fallback.mean() < 0.02
    assert np.median(res.raw_position_error_m) > 10 * np.median(res.position_error_m)


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_the_branch_nearest_the_current_pose_is_served(solvers, geometry) -> None:
    solver = solvers[geometry]
    arm = solver.arm
    rng = np.random.default_rng(11)
    targets = sample_workspace(arm, 2000, rng, boundary_share=0.0)
    current = rng.uniform(-math.pi, math.pi, (2000, 2))
    q = solver.solve(targets, current).joint_positions

    def dist(a: np.ndarray) -> np.ndarray:
        return np.sum(wrap_angle(a - current) ** 2, axis=-1)

    best = np.minimum(dist(arm.ik_analytic(targets, 1)), dist(arm.ik_analytic(targets, -1)))
    assert np.all(dist(q) <= best + 1e-5)  # the served answer is exact to ~1e-7 rad, not to 1e-16


def test_single_target_path_answers_like_the_batch_path(solvers) -> None:
    solver = solvers[GEOMETRIES[0]]
    rng = np.random.default_rng(12)
    targets = np.concatenate(
        [sample_workspace(solver.arm, 200, rng), [[0.9, 0.0], [0.0, 0.1], [2.0, 1.0], [0.0, 0.0]]]
    )
    current = rng.uniform(-math.pi, math.pi, (len(targets), 2))
    batch = solver.solve(targets, current)
    for i in range(len(targets)):
        one = solver.solve(targets[i], current[i])
        assert one.joint_positions.shape == (1, 2)
        assert one.reachable[0] == batch.reachable[i]
        np.testing.assert_allclose(
            solver.arm.fk(one.joint_positions[0]),
            solver.arm.fk(batch.joint_positions[i]),
            atol=2e-7,
        )
        assert np.abs(wrap_angle(one.joint_positions[0] - batch.joint_positions[i])).max() < 1e-3
        assert one.position_error_m[0] <= 1e-6
    one = solver.solve(targets[0])
    assert one.position_error_m[0] <= 1e-6  # no current pose: the network's branch


def test_unreachable_targets_answer_the_nearest_reachable_point(solvers) -> None:
    solver = solvers[GEOMETRIES[0]]  # l1 = 0.5, l2 = 0.4: reachable 0.1 .. 0.9 m
    arm = solver.arm
    targets = np.array(
        [[2.0, 0.0], [0.0, -5.0], [0.05, 0.0], [0.0, 0.0], [-0.03, 0.04], [1e6, 1e6]]
    )
    for current in (None, np.array([0.3, -1.0])):
        res = solver.solve(targets, current)
        assert not res.reachable.any()
        assert np.isfinite(res.joint_positions).all()
        near = arm.nearest_reachable(targets)
        np.testing.assert_allclose(arm.fk(res.joint_positions), near, atol=1e-6)
        assert (res.position_error_m <= 1e-6).all()
        np.testing.assert_array_equal(res.world_targets, targets)
        for i in range(len(targets)):
            one = solver.solve(targets[i], current)
            assert not one.reachable[0] and one.position_error_m[0] <= 1e-6


def test_targets_at_singular_configurations_are_served_exactly(solvers) -> None:
    solver = solvers[GEOMETRIES[0]]
    arm = solver.arm
    angles = np.linspace(-math.pi, math.pi, 7, endpoint=False)
    radii = [
        arm.r_max,
        arm.r_max - 1e-12,
        arm.r_max - 1e-6,
        arm.r_min,
        arm.r_min + 1e-9,
        arm.r_min + 1e-5,
    ]
    targets = np.array([[r * math.cos(a), r * math.sin(a)] for r in radii for a in angles])
    res = solver.solve(targets, np.array([0.1, 0.2]))
    assert res.reachable.all() and np.isfinite(res.joint_positions).all()
    assert (np.linalg.norm(arm.fk(res.joint_positions) - targets, axis=-1) <= 1e-6).all()


def test_relative_targets_go_through_the_camera_transform(solvers) -> None:
    solver = solvers[GEOMETRIES[0]]
    arm = solver.arm
    rng = np.random.default_rng(13)
    current = np.array([0.4, 1.1])
    relative = rng.uniform(-0.1, 0.1, (50, 2))
    world = arm.camera_to_world(relative, np.broadcast_to(current, relative.shape))
    a = solver.solve_relative(relative, current)
    b = solver.solve(world, current)
    np.testing.assert_allclose(a.joint_positions, b.joint_positions, atol=1e-12)
    np.testing.assert_allclose(a.world_targets, world, atol=1e-15)
    one = solver.solve_relative(relative[0], current)
    np.testing.assert_allclose(one.world_targets[0], world[0], atol=1e-15)


def test_a_batch_solved_in_blocks_answers_bit_for_bit_the_whole_solve(solvers) -> None:
    """`BLOCK_ROWS` (a speed-up of big batches) changes no bit of any answer: reachable, singular
    and unreachable targets (clamped goals), closed-form fallbacks (one refinement step leaves
    many), with no current pose, one for all and one per row, over a batch whose last block is
    short."""
    model = solvers[GEOMETRIES[0]].model
    arm = model.arm
    rng = np.random.default_rng(14)
    n = 2 * BLOCK_ROWS + 777
    targets = sample_workspace(arm, n, rng, boundary_share=0.2)
    far = rng.choice(n, 300, replace=False)
    targets[far] *= rng.choice([0.01, 3.0], (300, 1))  # inside r_min, beyond r_max
    targets[:4] = [[arm.r_max, 0.0], [0.0, arm.r_min], [0.0, 0.0], [1e6, 1e6]]
    for steps in (8, 1):
        blocked, whole = HybridSolver(model, steps), HybridSolver(model, steps)
        whole.block_rows = n
        for current in (None, np.array([0.3, -1.0]), rng.uniform(-math.pi, math.pi, (n, 2))):
            a, b = blocked.solve(targets, current), whole.solve(targets, current)
            assert a.joint_positions.shape == (n, 2)
            for field in ("joint_positions", "reachable", "position_error_m",
                          "raw_position_error_m", "world_targets", "fallback"):  # fmt: skip
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field), field)
        assert not a.reachable.all() and a.reachable.any()
    assert a.fallback.any()


def test_a_single_branch_line_model_still_serves_the_nearest_branch(line_solver) -> None:
    arm = line_solver.arm
    target = np.array([[0.3, 0.35]])
    down = arm.ik_analytic(target, -1)[0]
    res = line_solver.solve(target, down + 0.05)
    assert res.joint_positions[0, 1] < 0
    np.testing.assert_allclose(res.joint_positions[0], down, atol=1e-6)
    assert line_solver.solve(target).joint_positions[0, 1] > 0  # its own (elbow-up) branch


@pytest.mark.parametrize(
    "targets,current,field",
    [
        (np.array([[np.nan, 0.0]]), None, "targets"),
        (np.array([[0.1, 0.2, 0.3]]), None, "targets"),
        (np.zeros((0, 2)), None, "targets"),
        (np.array([[0.5, 0.2]]), np.array([np.inf, 0.0]), "current"),
        (np.array([[0.5, 0.2], [0.3, 0.3]]), np.zeros((3, 2)), "current"),
    ],
)
def test_bad_input_is_a_value_error_naming_the_argument(solvers, targets, current, field) -> None:
    with pytest.raises(ValueError, match=field):
        solvers[GEOMETRIES[0]].solve(targets, current)


def test_model_id_is_settable(solvers) -> None:
    solver = HybridSolver(solvers[GEOMETRIES[0]].model, refine_steps=4)
    solver.model_id = "m-x"
    assert solver.model_id == "m-x" and solver.arm == Planar2R(0.5, 0.4)
