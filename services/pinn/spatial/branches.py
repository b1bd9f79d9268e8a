"""Several distinct solutions for one pose: every branch the PINN proposes, refined at once.

The spatial PINN proposes one configuration per head (twelve on the bundled arms), each head
settled on its own branch of the arm's solutions during training; the single-solution path keeps
the first that converges. Here all of them are refined in one compiled batch, with the current
joints; while fewer than `k` distinct solutions are found, the seed library's nearest
configurations next, then random restarts. Converged solutions that collide (`is_free`) are dropped;
the rest are made distinct (no two closer than `DISTINCT_RAD` on every revolute joint and
`DISTINCT_M` on every prismatic one, continuous joints compared the short way round) and ordered
by a named cost. No Zenoh here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.kinematics.pose_error import pose_error_norms
from services.pinn.family import COSTS, DISTINCT_M, DISTINCT_RAD

LIBRARY_SEEDS = 8
"""Seed-library configurations (nearest poses) refined beside the network's heads: they add
branches the heads may not cover, at the cost of one batched attempt each."""
RESTART_ROUND = 16
"""Random configurations per round while fewer than `k` distinct solutions are found."""

FreeCheck = Callable[[np.ndarray], np.ndarray]
"""(M, dof) configurations → (M,) bool: True where the arm collides with nothing (or, for a
`looks` check, where its camera looks at the table: `IKRequest.look_down`)."""


@dataclass
class Branches:
    """The distinct solutions of one pose, best first by the cost asked."""

    q: np.ndarray  # (m, dof), m ≤ k
    position_error: np.ndarray  # (m,)
    orientation_error: np.ndarray  # (m,)
    converged: int  # attempts that reached the pose (before the checks and distinctness)
    collided: int  # of those that pass the view check, how many collide
    attempts: int
    turned_away: int = 0  # of the converged, how many fail the view check (`looks`)

    @property
    def found(self) -> bool:
        return len(self.q) > 0

    @property
    def reason(self) -> str:
        """'' when solved, 'collision' when every converged branch that keeps the view collides,
        'out_of_view' when every converged branch turns the camera from the table, else
        'unreachable'."""
        if self.found:
            return ""
        if self.collided:
            return "collision"
        return "out_of_view" if self.turned_away else "unreachable"


def joint_distance(chain, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-joint |a − b| (..., dof), continuous joints the short way round."""
    d = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    wrap = np.array([j.kind == "continuous" for j in chain.joints])
    if wrap.any():
        d[..., wrap] = np.minimum(d[..., wrap], 2 * math.pi - d[..., wrap])
    return d


def _grain(chain) -> np.ndarray:
    return np.array([DISTINCT_M if j.kind == "prismatic" else DISTINCT_RAD for j in chain.joints])


def distinct(chain, q: np.ndarray, order: np.ndarray, k: int) -> list[int]:
    """Indices of up to `k` rows of q, taken in `order`, none within the grain of one taken."""
    grain = _grain(chain)
    kept: list[int] = []
    for i in order:
        if all(np.any(joint_distance(chain, q[i], q[j]) > grain) for j in kept):
            kept.append(int(i))
            if len(kept) == k:
                break
    return kept


def costs(ik, q: np.ndarray, cost: str, q_reference: np.ndarray) -> np.ndarray:
    """(m,) lower is better: distance to `q_reference` (`nearest`), the smallest margin to a
    limit as a fraction of the joint's range, negated (`farthest_from_limits`: continuous joints
    have none), or Yoshikawa's manipulability √det(J Jᵀ), negated (`manipulability`)."""
    chain = ik.chain
    if cost == "nearest":
        return np.linalg.norm(joint_distance(chain, q, q_reference), axis=1)
    if cost == "farthest_from_limits":
        bounded = np.array([j.kind != "continuous" for j in chain.joints])
        if not bounded.any():
            return np.zeros(len(q))
        lo, hi = ik.lower[bounded], ik.upper[bounded]
        margin = np.minimum(q[:, bounded] - lo, hi - q[:, bounded]) / (hi - lo)
        return -margin.min(axis=1)
    if cost == "manipulability":
        _, jac = ik._batch_fk_jac(q)
        gram = jac @ np.swapaxes(jac, 1, 2)
        return -np.sqrt(np.maximum(np.linalg.det(gram), 0.0))
    raise ValueError(f"cost: expected one of {', '.join(COSTS)}, got {cost!r}")


def several(
    solver,
    target: np.ndarray,
    k: int,
    *,
    q_current: np.ndarray | None = None,
    cost: str = "nearest",
    is_free: FreeCheck | None = None,
    reach_free: FreeCheck | None = None,
    looks: FreeCheck | None = None,
    restarts: int = 64,
    orientation_tol: float | None = None,
    rng: np.random.Generator | None = None,
) -> Branches:
    """Up to `k` distinct solutions of `target` (4, 4) with `solver` (a `SpatialSolver`), best
    first by `cost` (`nearest` to `q_current`, or to the mid-limit pose without it); only
    collision-free ones with `is_free`, and whose way there is free with `reach_free` (e.g. the
    straight joint-space segment from the current joints); only those whose camera looks at the
    table with `looks` (checked first: it costs a forward kinematics, a collision check more).
    `orientation_tol`: a position-only solver asked for an orientation keeps only solutions that
    meet it within this (rad)."""
    if not 1 <= k <= 16:
        raise ValueError(f"solutions: expected 1 to 16, got {k}")
    if cost not in COSTS:
        raise ValueError(f"cost: expected one of {', '.join(COSTS)}, got {cost!r}")
    ik = solver.ik
    target = np.asarray(target, dtype=float)
    # Rounds of attempts, each only while fewer than k distinct solutions are found: the
    # network's heads (and the current joints), then the library's nearest configurations.
    rounds = [np.asarray(solver.candidates(target, q_current), dtype=float)]
    if solver.library is not None:
        rounds.append(solver.library.nearest(target[None], LIBRARY_SEEDS)[0])
    generator = rng if rng is not None else np.random.default_rng(0)
    reference = ik.clamp(q_current) if q_current is not None else ik.chain.mid_pose()

    found_q: list[np.ndarray] = []
    found_ep: list[np.ndarray] = []
    found_er: list[np.ndarray] = []
    converged = collided = turned_away = attempts = 0
    batch = rounds.pop(0)
    tried_random = 0
    while True:
        q, ok, ep, er, _ = ik._batch_refine(np.repeat(target[None], len(batch), axis=0), batch)
        attempts += len(batch)
        if ik.rows == 3:  # the kernel reports none: measured, for the answer and the filter
            er = pose_error_norms(np.repeat(target[None], len(q), axis=0), ik.fk_batch(q))[1]
        if orientation_tol is not None:
            ok = ok & (er <= orientation_tol)
        q, ep, er = q[ok], ep[ok], er[ok]
        converged += len(q)
        if looks is not None and len(q):
            keeps_view = np.asarray(looks(q), dtype=bool)
            turned_away += int((~keeps_view).sum())
            q, ep, er = q[keeps_view], ep[keeps_view], er[keeps_view]
        for check in (is_free, reach_free):
            if check is not None and len(q):
                free = np.asarray(check(q), dtype=bool)
                collided += int((~free).sum())
                q, ep, er = q[free], ep[free], er[free]
        found_q.append(q)
        found_ep.append(ep)
        found_er.append(er)
        all_q = np.concatenate(found_q)
        if len(all_q) >= k and len(distinct(ik.chain, all_q, np.arange(len(all_q)), k)) >= k:
            break
        if rounds:
            batch = rounds.pop(0)
            continue
        if tried_random >= restarts:
            break
        width = min(RESTART_ROUND, restarts - tried_random)
        batch = generator.uniform(ik.lower, ik.upper, (width, ik.dof))
        tried_random += width

    all_ep, all_er = np.concatenate(found_ep), np.concatenate(found_er)
    if len(all_q):
        order = np.argsort(costs(ik, all_q, cost, reference), kind="stable")
        keep = distinct(ik.chain, all_q, order, k)
    else:
        keep = []
    return Branches(
        all_q[keep].reshape(len(keep), ik.dof),
        all_ep[keep],
        all_er[keep],
        converged,
        collided,
        attempts,
        turned_away,
    )
