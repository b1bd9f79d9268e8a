"""Both elbow solutions of the planar 2R, for `solutions` > 1 (no Zenoh here).

A reachable point has exactly two solutions, mirrored across the line from the base to the
point (`Planar2R.other_branch`); they are one where the arm is straight or folded (q2 = 0 or π),
so at most two are returned, fewer near those radii. The served answer is exact, and so is its
mirror (the same triangle, flipped), but each is measured by forward kinematics all the same.
An unreachable target gets no solution (its served answer is for the nearest reachable point)
and the reason `unreachable`, as the spatial arms answer it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.kinematics.planar2r import Planar2R, wrap_angle
from services.pinn.family import COSTS, DISTINCT_RAD


@dataclass
class PlanarSolutions:
    """Per target: its solutions best first, their position errors, and why none, if none."""

    q: list[list[list[float]]]
    position_error_m: list[list[float]]
    reasons: list[str]


def _cost(arm: Planar2R, q: np.ndarray, cost: str, reference: np.ndarray) -> np.ndarray:
    """(N, 2) lower is better for each of the two candidates (N, 2, 2).

    Both branches have the same manipulability (l1·l2·|sin q2|) and, with joints that wrap
    (the planar joints' range is the whole turn), the same margin to their limits: those costs
    tie and the stable sort keeps the served branch first."""
    if cost == "nearest":
        return np.linalg.norm(wrap_angle(q - reference[:, None, :]), axis=-1)
    if cost == "farthest_from_limits":
        lo = np.array([lim[0] for lim in arm.joint_limits])
        hi = np.array([lim[1] for lim in arm.joint_limits])
        margin = np.minimum(q - lo, hi - q) / (hi - lo)
        return -margin.min(axis=-1)
    if cost == "manipulability":
        return -arm.l1 * arm.l2 * np.abs(np.sin(q[..., 1]))
    raise ValueError(f"cost: expected one of {', '.join(COSTS)}, got {cost!r}")


def both_branches(
    arm: Planar2R,
    served: np.ndarray,
    goals: np.ndarray,
    reachable: np.ndarray,
    k: int,
    cost: str,
    reference: np.ndarray | None,
) -> PlanarSolutions:
    """Up to `min(k, 2)` distinct solutions per target from the served answers (N, 2) for the
    world goals (N, 2); `reference` (2,) or (N, 2) for `nearest` (None: the served answer)."""
    served = np.asarray(served, dtype=float)
    goals = np.asarray(goals, dtype=float)
    n = served.shape[0]
    candidates = np.stack([served, arm.other_branch(served)], axis=1)  # (N, 2, 2)
    ref = served if reference is None else np.broadcast_to(reference, (n, 2))
    order = np.argsort(
        _cost(arm, candidates, cost, np.asarray(ref, dtype=float)), axis=1, kind="stable"
    )
    errors = np.linalg.norm(arm.fk(candidates) - goals[:, None, :], axis=-1)  # (N, 2)
    same = np.all(np.abs(wrap_angle(candidates[:, 0] - candidates[:, 1])) <= DISTINCT_RAD, axis=1)
    q_out: list[list[list[float]]] = []
    err_out: list[list[float]] = []
    reasons: list[str] = []
    for i in range(n):
        if not reachable[i]:
            q_out.append([])
            err_out.append([])
            reasons.append("unreachable")
            continue
        # Where the two are one, the served answer stands for both (it is what joint_positions holds).
        picks = [0] if same[i] else [int(j) for j in order[i]]
        picks = picks[:k]
        q_out.append([candidates[i, j].tolist() for j in picks])
        err_out.append([float(errors[i, j]) for j in picks])
        reasons.append("")
    return PlanarSolutions(q=q_out, position_error_m=err_out, reasons=reasons)
