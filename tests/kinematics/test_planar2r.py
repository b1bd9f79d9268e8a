"""The planar 2R arm: FK/IK, Jacobian, workspace, camera (eq. 9–10), iterative steps; numpy = torch."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from services.kinematics.planar2r import Planar2R, dls_step, pinv_step, solve_iterative, wrap_angle

ARMS = [Planar2R(), Planar2R(0.3, 0.7), Planar2R(0.4, 0.4), Planar2R(2.0, 1.5)]


def reachable_targets(arm: Planar2R, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(arm.r_min**2, arm.r_max**2, n))
    phi = rng.uniform(-math.pi, math.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], -1)


@pytest.mark.parametrize("arm", ARMS, ids=lambda a: f"{a.l1}-{a.l2}")
@pytest.mark.parametrize("elbow", [1, -1])
def test_fk_of_ik_is_the_target_on_both_branches(arm: Planar2R, elbow: int) -> None:
    p = reachable_targets(arm, 2000)
    q = arm.ik_analytic(p, elbow)
    np.testing.assert_allclose(arm.fk(q), p, atol=1e-12 * arm.r_max)
    assert np.all(np.sign(q[:, 1]) == elbow) or np.all(np.abs(q[:, 1]) < 1e-12)


@pytest.mark.parametrize("arm", ARMS[:2], ids=lambda a: f"{a.l1}-{a.l2}")
def test_other_branch_reaches_the_same_point_with_the_elbow_mirrored(arm: Planar2R) -> None:
    p = reachable_targets(arm, 500, seed=1)
    up = arm.ik_analytic(p, 1)
    down = arm.other_branch(up)
    np.testing.assert_allclose(arm.fk(down), p, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(down - arm.ik_analytic(p, -1)), 0.0, atol=1e-9)


def test_jacobian_matches_finite_differences() -> None:
    arm = Planar2R(0.5, 0.4)
    rng = np.random.default_rng(2)
    q = rng.uniform(-math.pi, math.pi, (50, 2))
    h = 1e-6
    fd = np.stack([(arm.fk(q + h * e) - arm.fk(q - h * e)) / (2 * h) for e in np.eye(2)], -1)
    np.testing.assert_allclose(arm.jacobian(q), fd, atol=1e-8)
    # det J = l1 l2 sin θ2: zero at the singular poses
    det = np.linalg.det(arm.jacobian(q))
    np.testing.assert_allclose(det, arm.l1 * arm.l2 * np.sin(q[:, 1]), atol=1e-12)


def test_camera_transform_round_trip_and_frame() -> None:
    arm = Planar2R()
    rng = np.random.default_rng(3)
    q = rng.uniform(-math.pi, math.pi, (200, 2))
    rel = rng.uniform(-0.2, 0.2, (200, 2))
    world = arm.camera_to_world(rel, q)
    np.testing.assert_allclose(arm.world_to_camera(world, q), rel, atol=1e-13)
    # the camera is at the end effector; its x axis points along link 2
    np.testing.assert_allclose(arm.camera_to_world(np.zeros((200, 2)), q), arm.fk(q), atol=1e-15)
    heading = q[:, 0] + q[:, 1]
    ahead = arm.camera_to_world(np.tile([0.1, 0.0], (200, 1)), q) - arm.fk(q)
    np.testing.assert_allclose(
        ahead, 0.1 * np.stack([np.cos(heading), np.sin(heading)], -1), atol=1e-14
    )
    left = arm.camera_to_world(np.tile([0.0, 0.1], (200, 1)), q) - arm.fk(q)
    np.testing.assert_allclose(
        left, 0.1 * np.stack([-np.sin(heading), np.cos(heading)], -1), atol=1e-14
    )


def test_torch_and_numpy_agree() -> None:
    arm = Planar2R(0.5, 0.4)
    rng = np.random.default_rng(4)
    q = rng.uniform(-math.pi, math.pi, (300, 2))
    p = rng.uniform(-1.2, 1.2, (300, 2))
    rel = rng.uniform(-0.2, 0.2, (300, 2))
    qt, pt, rt = (torch.tensor(a, dtype=torch.float64) for a in (q, p, rel))
    pairs = [
        (arm.fk(q), arm.fk(qt)),
        (arm.jacobian(q), arm.jacobian(qt)),
        (arm.fk(arm.ik_analytic(p, 1)), arm.fk(arm.ik_analytic(pt, 1))),
        (arm.fk(arm.ik_analytic(p, -1)), arm.fk(arm.ik_analytic(pt, -1))),
        (arm.nearest_reachable(p), arm.nearest_reachable(pt)),
        (arm.reachable(p), arm.reachable(pt)),
        (arm.camera_to_world(rel, q), arm.camera_to_world(rt, qt)),
        (arm.world_to_camera(p, q), arm.world_to_camera(pt, qt)),
        (arm.other_branch(q), arm.other_branch(qt)),
        (wrap_angle(3 * q), wrap_angle(3 * qt)),
    ]
    for a, b in pairs:
        assert isinstance(b, torch.Tensor)
        np.testing.assert_allclose(a, b.numpy(), atol=1e-12)
    # the angles themselves, away from the singular radii (where arccos amplifies a rounding of
    # 1e-16 in cos θ2 to 1e-8 in θ2, differently in each library)
    inside = (
        arm.reachable(p)
        & (np.abs(arm.radius(p) - arm.r_max) > 1e-3)
        & (np.abs(arm.radius(p) - arm.r_min) > 1e-3)
    )
    for elbow in (1, -1):
        np.testing.assert_allclose(
            arm.ik_analytic(p[inside], elbow),
            arm.ik_analytic(pt[inside], elbow).numpy(),
            atol=1e-12,
        )


def test_reachability_and_nearest_reachable_point() -> None:
    arm = Planar2R(0.5, 0.4)
    pts = np.array(
        [
            [0.9, 0.0],
            [0.1, 0.0],
            [0.5, 0.0],
            [2.0, 0.0],
            [0.0, -3.0],
            [0.05, 0.0],
            [0.0, 0.0],
            [0.0, 0.09],
        ]
    )
    assert arm.reachable(pts).tolist() == [True, True, True, False, False, False, False, False]
    near = arm.nearest_reachable(pts)
    np.testing.assert_allclose(
        near,
        [[0.9, 0], [0.1, 0], [0.5, 0], [0.9, 0], [0, -0.9], [0.1, 0], [0.1, 0], [0, 0.1]],
        atol=1e-15,
    )
    # beyond reach: the answer is the joints of the nearest point, the arm stretched towards it
    q = arm.ik_analytic(np.array([[0.0, -3.0]]), 1)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(arm.fk(q), [[0.0, -0.9]], atol=1e-12)


def test_dls_step_stays_finite_at_singular_poses_where_pinv_does_not() -> None:
    arm = Planar2R()
    # fully stretched (θ2 = 0) and folded (θ2 = π), asked to move along the degenerate direction
    for q, target in (
        ([0.2, 0.0], [0.95 * math.cos(0.2), 0.95 * math.sin(0.2)]),
        ([0.0, math.pi], [0.05, 0.0]),
    ):
        q = np.array([q])
        step = dls_step(arm, q, np.array([target]))
        assert np.all(np.isfinite(step)) and np.linalg.norm(step) < 10.0
    near_singular = np.array([[0.2, 1e-9]])
    target = arm.fk(np.array([[0.2, 0.3]]))
    assert np.linalg.norm(pinv_step(arm, near_singular, target)) > 1e3
    assert np.linalg.norm(dls_step(arm, near_singular, target)) < 10.0


def test_iterative_solvers_converge_from_a_nearby_pose_and_count_iterations() -> None:
    arm = Planar2R()
    p = reachable_targets(arm, 200, seed=5) * 0.9 + 0.0  # keep away from r_max
    p = p[(arm.radius(p) > 0.2) & (arm.radius(p) < 0.85)]
    q_true = arm.ik_analytic(p, 1)
    q0 = q_true + 0.1
    for method in ("dls", "pinv"):
        res = solve_iterative(arm, q0, p, method=method, tol=1e-10)
        assert res.converged.all(), method
        assert 1 <= res.iterations.max() <= 10
        np.testing.assert_allclose(arm.fk(res.q), p, atol=1e-10)
