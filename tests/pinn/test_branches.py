"""Several solutions per pose (`services.pinn.spatial.branches`): distinct, exact, within the
limits, ranked by the cost asked, filtered by a collision check, and the reason when none."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from services.kinematics.pose_error import pose_error_norms
from services.pinn.spatial import SpatialSolver
from services.pinn.spatial.branches import (
    DISTINCT_RAD,
    costs,
    joint_distance,
    several,
)
from tests.pinn.test_spatial_serving import _tiny_spatial


@pytest.fixture(scope="module")
def solver():
    return SpatialSolver(_tiny_spatial().model, library_size=2000)


@pytest.fixture(scope="module")
def targets(solver):
    chain = solver.model.chain
    q = np.random.default_rng(5).uniform(chain.lower, chain.upper, (12, chain.dof))
    return chain.fk(q)


def test_every_solution_is_exact_within_limits_and_distinct(solver, targets):
    chain = solver.model.chain
    counts = []
    for target in targets:
        found = several(solver, target, 8)
        assert found.found and len(found.q) <= 8
        counts.append(len(found.q))
        assert chain.within_limits(found.q).all()
        ep, er = pose_error_norms(np.repeat(target[None], len(found.q), axis=0), chain.fk(found.q))
        assert ep.max() < 1e-5 and er.max() < 1e-5
        assert np.allclose(ep, found.position_error, atol=1e-9)
        for i in range(len(found.q)):
            for j in range(i):
                assert joint_distance(chain, found.q[i], found.q[j]).max() > DISTINCT_RAD
    # a 7-joint arm has a continuum of solutions: eight distinct ones are there to be found
    assert np.median(counts) == 8


@pytest.mark.parametrize("cost", ["nearest", "farthest_from_limits", "manipulability"])
def test_solutions_come_best_first_by_the_cost_asked(solver, targets, cost):
    current = solver.model.chain.mid_pose() + 0.1
    for target in targets[:4]:
        found = several(solver, target, 6, q_current=current, cost=cost)
        ranked = costs(solver.ik, found.q, cost, current)
        assert np.all(np.diff(ranked) >= -1e-12), ranked


def test_nearest_puts_the_current_configuration_first_when_it_reaches_the_pose(solver):
    chain = solver.model.chain
    q = np.random.default_rng(9).uniform(chain.lower, chain.upper, chain.dof)
    found = several(solver, chain.fk(q), 4, q_current=q)
    assert np.abs(found.q[0] - q).max() < 1e-4


def test_only_collision_free_solutions_are_returned(solver, targets):
    # a stand-in for the collision checker: "collides" where the second joint bends forward
    def free(q):
        return q[:, 1] < 0.0

    for target in targets[:6]:
        found = several(solver, target, 8, is_free=free)
        assert (found.q[:, 1] < 0.0).all()
        assert found.collided > 0 or found.found


def test_every_branch_colliding_is_reported_as_collision(solver, targets):
    found = several(solver, targets[0], 4, is_free=lambda q: np.zeros(len(q), dtype=bool))
    assert not found.found and found.reason == "collision" and found.collided > 0


def test_an_unreachable_pose_is_reported_unreachable(solver):
    far = np.eye(4)
    far[:3, 3] = [5.0, 0.0, 0.5]  # metres beyond the iiwa's reach
    found = several(solver, far, 4, restarts=16)
    assert not found.found and found.reason == "unreachable"


def test_continuous_joints_are_compared_the_short_way_round():
    chain = SimpleNamespace(
        joints=[SimpleNamespace(kind="continuous"), SimpleNamespace(kind="revolute")]
    )
    d = joint_distance(chain, np.array([3.1, 3.1]), np.array([-3.1, -3.1]))
    assert d[0] == pytest.approx(2 * np.pi - 6.2) and d[1] == pytest.approx(6.2)


def test_a_bad_count_or_cost_is_refused_naming_it(solver, targets):
    with pytest.raises(ValueError, match="solutions"):
        several(solver, targets[0], 17)
    with pytest.raises(ValueError, match="cost"):
        several(solver, targets[0], 2, cost="cheapest")
