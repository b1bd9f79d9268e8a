"""Both elbow solutions of the planar 2R (`services.pinn.planar.branches`), no model needed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.kinematics.planar2r import Planar2R
from services.pinn.planar.branches import both_branches

ARM = Planar2R(0.5, 0.4)


def _served(goals: np.ndarray, elbow: float) -> np.ndarray:
    return ARM.ik_analytic(goals, np.full(len(goals), elbow))


def test_each_reachable_target_gets_both_elbows_exact_and_the_nearer_first():
    goals = np.array([[0.5, 0.3], [-0.2, 0.6]])
    served = _served(goals, -1.0)
    found = both_branches(ARM, served, goals, np.array([True, True]), 2, "nearest", None)
    assert found.reasons == ["", ""]
    for i, (first, second) in enumerate(found.q):
        # No reference: the served answer is the nearest to itself, so it leads.
        assert first == pytest.approx(served[i].tolist())
        assert first[1] < 0 < second[1]
        reached = ARM.fk(np.array([first, second]))
        assert np.abs(reached - goals[i]).max() < 1e-9
        assert max(found.position_error_m[i]) < 1e-9


def test_nearest_to_the_reference_ranks_the_mirror_first_when_it_is_nearer():
    goals = np.array([[0.5, 0.3]])
    served = _served(goals, -1.0)
    mirror = ARM.other_branch(served)
    found = both_branches(ARM, served, goals, np.array([True]), 2, "nearest", mirror[0] + 0.01)
    assert found.q[0][0] == pytest.approx(mirror[0].tolist())


def test_k_of_one_keeps_only_the_best_and_a_straight_arm_has_one_solution():
    goals = np.array([[0.5, 0.3], [0.9, 0.0]])  # the second at full reach: q2 = 0
    served = np.vstack([_served(goals[:1], 1.0), [[0.0, 0.0]]])
    found = both_branches(ARM, served, goals, np.array([True, True]), 2, "nearest", None)
    assert len(found.q[0]) == 2 and found.q[1] == [[0.0, 0.0]]
    one = both_branches(ARM, served, goals, np.array([True, True]), 1, "nearest", None)
    assert [len(q) for q in one.q] == [1, 1]


def test_manipulability_ties_keep_the_served_branch_first_and_unreachable_gets_none():
    goals = np.array([[0.5, 0.3], [2.0, 0.0]])
    served = np.vstack([_served(goals[:1], 1.0), [[0.0, 0.0]]])
    found = both_branches(ARM, served, goals, np.array([True, False]), 2, "manipulability", None)
    assert found.q[0][0] == pytest.approx(served[0].tolist())
    assert found.q[1] == [] and found.reasons == ["", "unreachable"]


def test_farthest_from_limits_prefers_the_solution_with_more_room():
    goals = np.array([[-0.1, 0.05]])  # near the base: one branch swings q1 near ±π
    served = _served(goals, 1.0)
    found = both_branches(ARM, served, goals, np.array([True]), 2, "farthest_from_limits", None)
    margins = [min(abs(abs(q[0]) - math.pi), abs(abs(q[1]) - math.pi)) for q in found.q[0]]
    assert margins[0] >= margins[1]


def test_an_unknown_cost_is_refused_naming_it():
    goals = np.array([[0.5, 0.3]])
    with pytest.raises(ValueError, match="cost"):
        both_branches(ARM, _served(goals, 1.0), goals, np.array([True]), 2, "cheapest", None)
