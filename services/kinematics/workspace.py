"""Where a spatial arm can hold its camera over the table, computed from its chain (pure numpy).

Nothing of an arm from a user's URDF is tuned by hand: its start pose, how high the loop holds the
camera above an object, and the ring of the table where objects may be placed all come from the
arm's own IK (`SpatialIK`), asked for the camera looking straight down (`tool_camera.looking_down`)
over a grid of points:

- the view height is the highest candidate (`HEIGHTS_M`, within the arm's reach) over which a ring
  of radii nearly as wide as the widest is reachable at every heading sampled;
- the object reach is that ring, one grid step in from each edge (an object there is reached
  from any heading, with a margin for the camera's turn as it moves);
- the ready pose looks down from the middle of the ring (along world +x where it can), and of the IK's
  solutions there it is the one farthest from the joint limits whose Jacobian is well conditioned
  (away from singularities).

An arm with fewer than six joints cannot also hold the camera's turn about its axis: it is planned
with the camera aimed straight down, the turn free (`DLSOptions.aim`), as the loop then drives it.
Where even that fails, and for an arm whose wrist never reaches the vertical, the arm is planned
the same way with the position of the eye only (the camera then looks where its joints let it;
the perception's back-projection handles an oblique view). An arm whose base does not turn all
round gets the ring of most headings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.kinematics.spatial_ik import DLSOptions, SpatialIK
from services.kinematics.tool_camera import looking_down
from services.kinematics.urdf import SerialChain

HEIGHTS_M = (0.35, 0.3, 0.25, 0.2, 0.15, 0.12, 0.09)
"""Candidate camera heights above the table (m), preferred in this order when rings tie."""
PREFER_HIGHER = 0.8
"""A higher view is taken when its ring is at least this fraction of the widest ring's width."""
RING_STEPS = 24
HEADINGS = 8
LIMIT_ROOM = 0.1
"""A position-only ready pose keeps this share of every joint's range from its limits."""
RESTARTS = 24
"""Random restarts per grid point after the mid-limit seed: enough to call a point unreachable."""


@dataclass(frozen=True)
class ViewPlan:
    ready_pose: tuple[float, ...]
    """Joints (rad; m for prismatic) at the start: the camera over the ring's middle, looking down."""
    view_height_m: float
    object_reach_m: tuple[float, float]
    """[nearest, farthest] distance from the base (m) at which objects can be placed and reached."""
    reach_m: float
    """The farthest horizontal distance of the camera eye from the base seen over random joints."""
    position_only: bool
    """Planned by the eye's position alone: the camera looks where the joints let it."""
    aim: bool = False
    """Planned with the camera aimed straight down, its turn about its axis free (< 6 joints)."""


def _eye_chain(chain: SerialChain, camera_in_tip: np.ndarray) -> SerialChain:
    """The chain whose tip is the camera frame (the mount folded into the tip offset)."""
    return replace(chain, tip_offset=chain.tip_offset @ camera_in_tip)


def _targets(points: np.ndarray) -> np.ndarray:
    """Camera poses looking straight down from each eye point (N, 3), image up along +x."""
    return np.stack([looking_down(p, 0.0) for p in points])


def plan_views(chain: SerialChain, camera_in_tip: np.ndarray, seed: int = 0) -> ViewPlan:
    """The arm's `ViewPlan`; ValueError when the camera eye cannot be put anywhere above the table."""
    rng = np.random.default_rng(seed)
    eye_chain = _eye_chain(chain, np.asarray(camera_in_tip, dtype=float))
    # An arm that cannot look straight down anywhere (a wrist that does not reach the vertical)
    # is planned by its eye's position alone, after its first way fails.
    plan = _plan(eye_chain, "aim" if chain.dof < 6 else "pose", rng) or _plan(eye_chain, "position", rng)
    if plan is None:
        raise ValueError(
            f"chain {chain.name!r}: the camera cannot be held above the table anywhere within its reach"
        )
    return plan


def _plan(eye_chain: SerialChain, mode: str, rng: np.random.Generator) -> ViewPlan | None:
    """The plan with the camera looking straight down (`mode` "pose"), aimed down with its turn
    free ("aim"), or by the eye's position alone ("position"); None where it finds no ring."""
    options = DLSOptions(
        tol_position=1e-4, tol_orientation=1e-3, position_only=mode == "position", aim=mode == "aim"
    )
    ik = SpatialIK(eye_chain, options)
    samples = ik.fk_batch(ik.random_configurations(4096, rng))[:, :3, 3]
    reach = float(np.max(np.hypot(samples[:, 0], samples[:, 1])))
    if not reach > 0.02:
        return None
    radii = np.linspace(0.05, 1.0, RING_STEPS) * reach
    angles = np.linspace(-math.pi, math.pi, HEADINGS, endpoint=False)
    heights = [h for h in HEIGHTS_M if h < 0.8 * reach] or [0.4 * reach]
    grid = np.array(
        [[r * math.cos(a), r * math.sin(a), h] for h in heights for r in radii for a in angles]
    )
    solved = ik.solve_batch(_targets(grid), restarts=RESTARTS, rng=rng).ok
    solved = solved.reshape(len(heights), RING_STEPS, HEADINGS)
    # The widest ring reachable at every heading; failing that, at most headings (an arm whose
    # base joint does not turn it all round): objects there are reached from the headings it has.
    for needed in range(HEADINGS, 0, -1):
        rings = [_widest_run(solved[i].sum(axis=1) >= needed) for i in range(len(heights))]
        widths = [last - first for first, last in rings]
        # The highest view whose ring is nearly the widest: a higher camera sees more of the table.
        best = next(i for i, w in enumerate(widths) if w >= PREFER_HIGHER * max(widths))
        first, last = rings[best]  # `last` is one past the run's last reachable radius
        if last - first >= 4:  # room for a ring one grid step in from each edge
            break
    else:
        return None
    near, far = float(radii[first + 1]), float(radii[last - 2])
    height = heights[best]
    middle = (first + last) // 2
    reachable_headings = angles[solved[best, middle]] if solved[best, middle].any() else angles
    heading = float(
        reachable_headings[np.argmin(np.abs(reachable_headings))]
    )  # along +x where it can
    eye = np.array([radii[middle] * math.cos(heading), radii[middle] * math.sin(heading), height])
    ready = _ready_pose(ik, eye, rng)
    if ready is None:
        return None
    return ViewPlan(
        tuple(float(v) for v in ready), float(height), (near, far), reach, mode == "position", mode == "aim"
    )


def _widest_run(ok: np.ndarray) -> tuple[int, int]:
    """(first, last + 1) of the longest run of True in `ok` ((0, 0) when there is none)."""
    best, start = (0, 0), None
    for i, value in enumerate(list(ok) + [False]):
        if value and start is None:
            start = i
        elif not value and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return best


def _ready_pose(
    ik: SpatialIK, eye: np.ndarray, rng: np.random.Generator, tries: int = 48
) -> np.ndarray | None:
    """Of the solutions for the camera at `eye` looking down, the one farthest from the joint
    limits (relative to each joint's range) among those whose Jacobian is well conditioned. An
    arm planned by the eye's position alone: the one whose camera looks most nearly down, then
    the farthest from the limits."""
    target = np.repeat(_targets(eye[None]), tries, axis=0)
    seeds = ik.random_configurations(tries, rng)
    found = ik.solve_batch(target, seeds, restarts=4, rng=rng)
    if not found.ok.any():
        return None
    span = ik.upper - ik.lower
    best, best_score = None, -math.inf
    for q in found.q[found.ok]:
        margin = float(np.min(np.minimum(q - ik.lower, ik.upper - q) / span))
        # (the aim's five rows: the position's and the angular ones across the vertical axis)
        sigma = np.linalg.svd(ik.chain.jacobian(q)[: ik.rows], compute_uv=False)
        conditioned = sigma[-1] / sigma[0] if sigma[0] > 0 else 0.0
        score = margin + (0.0 if conditioned > 0.05 else -1.0)
        if ik.rows == 3:
            # Camera z along world +z (looking straight down) first, but never at a limit: the
            # loop's small moves from there need room on every joint (a base joint at its limit
            # sent the arm round the other way for the next object, out of the camera's view).
            score += (10.0 if margin >= LIMIT_ROOM else 0.0) * float(ik.fk(q)[2, 2])
        if score > best_score:
            best, best_score = q, score
    return best
