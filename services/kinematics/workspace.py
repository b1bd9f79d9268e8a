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
with the camera aimed straight down, the turn free (`DLSOptions.aim`), as the loop then drives it;
where that view stands too near the table (a small arm whose camera is at its fingertips looks
straight down only from a few centimetres up), aimed obliquely, leaning away from the base
(`TILTS_RAD`, `tool_camera.viewing`), the ring then the ring of the points it views.
Where even that fails (four joints aim the camera at nothing), and for an arm whose wrist never
reaches the vertical, the arm is planned by looking at points: the point a distance along the
camera's optical axis (`LOOK_DISTANCES_M`) is put on each table point by position IK
(`tool_camera.look_point`), a point counting where a solution looks down at it from above the
table with the arm's own links out of the view, from whatever side the joints allow (the
perception's back-projection handles an oblique view; the loop then asks the same,
`IKRequest.tool_point_m`). Only an arm that cannot look at the table so anywhere is planned by
the position of its eye alone. An arm whose base does not turn
all round gets the ring of most headings, and objects only within the arc its pan turns the
ready view through (`ViewPlan.object_headings_rad`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.kinematics.spatial_ik import DLSOptions, SpatialIK
from services.kinematics.tool_camera import lean_centre, viewing
from services.kinematics.urdf import SerialChain

HEIGHTS_M = (0.35, 0.3, 0.25, 0.2, 0.15, 0.12, 0.09)
"""Candidate camera heights above the table (m), preferred in this order when rings tie."""
PREFER_HIGHER = 0.8
"""A higher view is taken when its ring is at least this fraction of the widest ring's width."""
RING_STEPS = 24
HEADINGS = 8
LIMIT_ROOM = 0.1
VIEW_HALF_ANGLE_RAD = math.radians(40.0)
"""The camera's view cone a ready pose keeps the arm out of (sim_robot's default field of view is
60°: a margin for a wider one, and for the corners of the image)."""
ARM_RADIUS_M = 0.06
"""How far a link's surface may lie from the line through its joint frames."""
SKELETON_SAMPLES = 12
"""A position-only ready pose keeps this share of every joint's range from its limits."""
RESTARTS = 24
"""Random restarts per grid point after the mid-limit seed: enough to call a point unreachable."""
TILTS_RAD = (0.0, math.radians(15.0), math.radians(30.0), math.radians(45.0))
"""The views an aiming arm is planned with, in this order: straight down first, then leaning
away from the base (`tool_camera.viewing`). 45° keeps the top of a 60° image below the horizon."""
GOOD_VIEW_DEPTH_M = 0.2
"""An aiming plan whose camera stands this far from the table along its optical axis is taken
at the first tilt that has it; failing that, the tilt whose view stands farthest is (a camera
a few centimetres above the table sees too little of it to find an object on)."""
LOOK_DISTANCES_M = (0.35, 0.3, 0.25, 0.2, 0.15)
"""How far along its optical axis an arm that can aim its camera nowhere (four joints; a wrist
that never turns the tool down) looks at an object, preferred in this order when rings tie."""
LOOK_DOWN_MIN = 0.5
"""Such a view counts where its optical axis points at least 30° below the horizontal (the
downward part of its direction); flatter, a 60° image would see past the table's far side."""
LOOK_EYE_ABOVE_M = 0.03
LOOK_ROUNDS = 3
YAW_PROBE_RADII = 8
YAW_PROBE_RESTARTS = 8
YAW_PROBE_MARGIN = 1.25
"""The coarse grid `_view_yaw` compares the two headings of the image on, and by how much more
of it the image turned round (π) must be reached to be taken."""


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
    view_yaw_rad: float = 0.0
    """Heading of the image's up (the camera x axis) at the ready pose, world frame: 0 or π."""
    view_tilt_rad: float = 0.0
    """How far from straight down the camera looks at an object, leaning away from the base
    (`tool_camera.viewing`); `view_height_m` is then the eye's height above the object."""
    look_distance_m: float = 0.0
    """> 0: an arm that aims its camera nowhere looks at an object from this far along its
    optical axis (`tool_camera.look_point`, position IK), from whatever side its joints allow;
    `view_height_m` is then the eye's height at the ready pose."""
    object_headings_rad: tuple[float, float] | None = None
    """The arc of headings about the base (from, to: counter-clockwise from `from`, rad in
    [−π, π)) at which the ring is reached, for an arm whose pan (a first joint turning about the
    vertical) has less than a full turn and whose ring the grid did not find at every heading
    (`_base_arc`); None: all round, as far as the plan knows (`within_headings`)."""

    @property
    def view_depth_m(self) -> float:
        """How far the camera stands from the object along its optical axis (m)."""
        return self.view_height_m / math.cos(self.view_tilt_rad)


def _eye_chain(chain: SerialChain, camera_in_tip: np.ndarray) -> SerialChain:
    """The chain whose tip is the camera frame (the mount folded into the tip offset)."""
    return replace(chain, tip_offset=chain.tip_offset @ camera_in_tip)


def _targets(
    points: np.ndarray, yaw: float = 0.0, tilt: float = 0.0, centre=(0.0, 0.0)
) -> np.ndarray:
    """Camera poses viewing each table point (x, y) from height z (N, 3), image up at heading
    `yaw`: straight down from (x, y, z) at tilt 0, else leaning away from `centre`
    (`tool_camera.viewing`)."""
    return np.stack([viewing((p[0], p[1], 0.0), p[2], tilt, yaw, centre) for p in points])


def plan_views(chain: SerialChain, camera_in_tip: np.ndarray, seed: int = 0) -> ViewPlan:
    """The arm's `ViewPlan`; ValueError when the camera eye cannot be put anywhere above the table."""
    rng = np.random.default_rng(seed)
    eye_chain = _eye_chain(chain, np.asarray(camera_in_tip, dtype=float))
    # An arm that cannot look straight down anywhere (a wrist that does not reach the vertical)
    # is planned by its eye's position alone, after its first way fails.
    if chain.dof < 6:
        plan = _aiming_plan(eye_chain, rng)
    else:
        plan = _plan(eye_chain, "pose", rng, _view_yaw(eye_chain, rng))
    plan = plan or _look_plan(eye_chain, rng) or _plan(eye_chain, "position", rng)
    if plan is None:
        raise ValueError(
            f"chain {chain.name!r}: the camera cannot be held above the table anywhere within its reach"
        )
    return plan


def _aiming_plan(eye_chain: SerialChain, rng: np.random.Generator) -> ViewPlan | None:
    """The aiming plan at the first of `TILTS_RAD` whose view stands `GOOD_VIEW_DEPTH_M` from
    the table, else at the tilt whose view stands farthest (None: no tilt has a ring)."""
    best = None
    for tilt in TILTS_RAD:
        plan = _plan(eye_chain, "aim", rng, tilt=tilt)
        if plan is None:
            continue
        if plan.view_depth_m >= GOOD_VIEW_DEPTH_M:
            return plan
        if best is None or plan.view_depth_m > best.view_depth_m:
            best = plan
    return best


def _ik(eye_chain: SerialChain, mode: str) -> SpatialIK:
    options = DLSOptions(
        tol_position=1e-4, tol_orientation=1e-3, position_only=mode == "position", aim=mode == "aim"
    )
    return SpatialIK(eye_chain, options)


def _reach(ik: SpatialIK, rng: np.random.Generator) -> float:
    """The farthest horizontal distance of the eye from the base over random joints (m)."""
    samples = ik.fk_batch(ik.random_configurations(4096, rng))[:, :3, 3]
    return float(np.max(np.hypot(samples[:, 0], samples[:, 1])))


def _heights(reach: float) -> list[float]:
    return [h for h in HEIGHTS_M if h < 0.8 * reach] or [0.4 * reach]


def _view_yaw(eye_chain: SerialChain, rng: np.random.Generator) -> float:
    """The heading of the camera's image up (0 or π, world frame) the arm looks down with at more
    points of a coarse grid: which way round a wrist can turn the camera depends on how the tip
    frame is mounted (the iiwa's link 7 x axis points back at the base when it reaches out with
    joint 7 mid-range), and the loop keeps the heading it starts with."""
    ik = _ik(eye_chain, "pose")
    reach = _reach(ik, rng)
    heights = _heights(reach)
    height = heights[len(heights) // 2]
    grid = np.array(
        [
            [r * math.cos(a), r * math.sin(a), height]
            for r in np.linspace(0.1, 0.9, YAW_PROBE_RADII) * reach
            for a in np.linspace(-math.pi, math.pi, HEADINGS, endpoint=False)
        ]
    )
    counts = [
        int(ik.solve_batch(_targets(grid, yaw), restarts=YAW_PROBE_RESTARTS, rng=rng).ok.sum())
        for yaw in (0.0, math.pi)
    ]
    # Image up along world +x unless the other way round is clearly better: on a near tie the
    # choice would follow the probe's noise, and with it which way the arm folds at its start.
    return math.pi if counts[1] > YAW_PROBE_MARGIN * counts[0] else 0.0


def _plan(
    eye_chain: SerialChain,
    mode: str,
    rng: np.random.Generator,
    yaw: float = 0.0,
    tilt: float = 0.0,
) -> ViewPlan | None:
    """The plan with the camera looking straight down (`mode` "pose", image up at heading `yaw`),
    aimed with its turn free ("aim"; straight down, or at `tilt`, the ring then that of the
    points viewed), or by the eye's position alone ("position"); None where it finds no ring."""
    ik = _ik(eye_chain, mode)
    reach = _reach(ik, rng)
    if not reach > 0.02:
        return None
    radii = np.linspace(0.05, 1.0, RING_STEPS) * reach
    angles = np.linspace(-math.pi, math.pi, HEADINGS, endpoint=False)
    heights = _heights(reach)
    grid = np.array(
        [[r * math.cos(a), r * math.sin(a), h] for h in heights for r in radii for a in angles]
    )
    centre = lean_centre(eye_chain)
    solved = ik.solve_batch(_targets(grid, yaw, tilt, centre), restarts=RESTARTS, rng=rng).ok
    solved = solved.reshape(len(heights), RING_STEPS, HEADINGS)
    ring = _choose_ring(solved, radii, angles)
    if ring is None:
        return None
    best, (near, far), (x, y), all_round = ring
    height = heights[best]
    view = np.array([x, y, height])
    ready = _ready_pose(ik, view, rng, yaw, tilt, centre)
    if ready is None:
        return None
    return ViewPlan(
        tuple(float(v) for v in ready),
        float(height),
        (near, far),
        reach,
        mode == "position",
        mode == "aim",
        yaw if mode == "pose" else 0.0,
        tilt,
        object_headings_rad=None if all_round else _base_arc(eye_chain, ready, (x, y)),
    )


def within_headings(headings: tuple[float, float] | None, x: float, y: float) -> bool:
    """Whether table point (x, y) lies in the arc of headings `headings` about the base
    (`ViewPlan.object_headings_rad`; None: all round)."""
    if headings is None:
        return True
    start, end = headings
    width = (end - start) % (2 * math.pi)
    return (math.atan2(y, x) - start) % (2 * math.pi) <= width + 1e-9


def _wrapped(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _base_arc(chain: SerialChain, ready: np.ndarray, point) -> tuple[float, float] | None:
    """The headings about the base that the ready pose's view of table point `point` turns
    through on the first joint's range, for an arm whose first joint is a revolute about the
    vertical with less than a full turn (a desk arm's pan); None for any other arm. The arm
    turns rigidly about that axis, so the ring's every point is reached over that arc; beyond it
    only another branch could (reaching back over its own base), which the grid did not find."""
    joint = chain.joints[0]
    if joint.kind != "revolute" or not joint.upper - joint.lower < 2 * math.pi - 1e-6:
        return None
    frame = chain.joint_frames(np.asarray(ready, dtype=float))[0][0]
    axis = frame[:3, :3] @ np.asarray(joint.axis, dtype=float)
    if np.hypot(axis[0], axis[1]) > 1e-3 * np.linalg.norm(axis):
        return None
    turns = math.copysign(1.0, float(axis[2]))  # an axis along −z turns the heading the other way
    heading = math.atan2(point[1], point[0])
    ends = sorted(
        heading + turns * (limit - float(ready[0])) for limit in (joint.lower, joint.upper)
    )
    return (_wrapped(ends[0]), _wrapped(ends[1]))


def _choose_ring(
    solved: np.ndarray, radii: np.ndarray, angles: np.ndarray
) -> tuple[int, tuple[float, float], tuple[float, float], bool] | None:
    """Of `solved` (views, radii, headings: reached), (the view's index, the ring's [near, far],
    the table point (x, y) the ready pose looks at, whether it is reached at every heading);
    None where no view has a ring."""
    # The widest ring reachable at every heading; failing that, at most headings (an arm whose
    # base joint does not turn it all round): objects there are reached from the headings it has.
    for needed in range(solved.shape[2], 0, -1):
        rings = [_widest_run(solved[i].sum(axis=1) >= needed) for i in range(len(solved))]
        widths = [last - first for first, last in rings]
        # The highest view whose ring is nearly the widest: a higher camera sees more of the table.
        best = next(i for i, w in enumerate(widths) if w >= PREFER_HIGHER * max(widths))
        first, last = rings[best]  # `last` is one past the run's last reachable radius
        if last - first >= 4:  # room for a ring one grid step in from each edge
            break
    else:
        return None
    middle = (first + last) // 2
    reachable_headings = angles[solved[best, middle]] if solved[best, middle].any() else angles
    heading = float(
        reachable_headings[np.argmin(np.abs(reachable_headings))]
    )  # along +x where it can
    point = (float(radii[middle] * math.cos(heading)), float(radii[middle] * math.sin(heading)))
    all_round = needed == solved.shape[2]
    return best, (float(radii[first + 1]), float(radii[last - 2])), point, all_round


def _look_ik(eye_chain: SerialChain, distance: float) -> SpatialIK:
    """Position IK of the point `distance` along the camera's optical axis (`look_point`)."""
    offset = np.eye(4)
    offset[2, 3] = -distance  # the eye chain's tip is the camera, which looks down its −z
    look_chain = replace(eye_chain, tip_offset=eye_chain.tip_offset @ offset)
    return SpatialIK(look_chain, DLSOptions(tol_position=1e-4, position_only=True))


def looks_down(eye: np.ndarray, optical_z: np.ndarray) -> np.ndarray:
    """True where a camera at `eye` (..., 3; base frame, the table at z = 0) whose optical axis
    has the vertical part `optical_z` (...,) looks down at the table (`LOOK_DOWN_MIN`) from above
    it (`LOOK_EYE_ABOVE_M`): how a look plan counts a view, and the loop a look's answer."""
    eye = np.asarray(eye, dtype=float)
    return (-np.asarray(optical_z) >= LOOK_DOWN_MIN) & (eye[..., 2] >= LOOK_EYE_ABOVE_M)


def _looking_down(eye_ik: SpatialIK, q: np.ndarray) -> np.ndarray:
    """(N,) `looks_down` of the camera at joints q (N, dof); it looks down its −z."""
    cameras = eye_ik.fk_batch(np.atleast_2d(q))
    return looks_down(cameras[:, :3, 3], -cameras[:, 2, 2])


def _clear_look(eye_ik: SpatialIK, ok: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N,) True where solution q (N, dof) was found (`ok`), looks down at the table
    (`_looking_down`) and keeps the arm out of the camera's view (`_in_view`)."""
    usable = ok & _looking_down(eye_ik, q)
    for i in np.flatnonzero(usable):
        usable[i] = not _in_view(eye_ik, q[i])
    return usable


def _look_plan(eye_chain: SerialChain, rng: np.random.Generator) -> ViewPlan | None:
    """The plan of an arm that can aim its camera nowhere: the point `distance` along its optical
    axis put on each table point by position IK (`LOOK_DISTANCES_M`), a point counted where a
    solution looks down at it with the arm out of the view (`_clear_look`; `LOOK_ROUNDS` tries
    of the restarts); None where no distance has a ring. Such an arm looks at points near its
    base over its own links where it can: a random four-joint chain's ring sat 6-15 cm from its
    base with its first link across the image, hiding the objects placed there."""
    eye_ik = _ik(eye_chain, "position")
    reach = _reach(eye_ik, rng)
    if not reach > 0.02:
        return None
    radii = np.linspace(0.05, 1.0, RING_STEPS) * reach
    angles = np.linspace(-math.pi, math.pi, HEADINGS, endpoint=False)
    targets = np.repeat(np.eye(4)[None], RING_STEPS * HEADINGS, axis=0)
    targets[:, 0, 3] = np.outer(radii, np.cos(angles)).ravel()
    targets[:, 1, 3] = np.outer(radii, np.sin(angles)).ravel()
    targets[:, 2, 3] = 0.0
    solved = np.zeros((len(LOOK_DISTANCES_M), RING_STEPS * HEADINGS), dtype=bool)
    for i, distance in enumerate(LOOK_DISTANCES_M):
        ik = _look_ik(eye_chain, distance)
        for _ in range(LOOK_ROUNDS):  # a point's first solution may look sideways: try again
            todo = np.flatnonzero(~solved[i])
            if len(todo) == 0:
                break
            found = ik.solve_batch(targets[todo], restarts=RESTARTS, rng=rng)
            solved[i, todo] = _clear_look(eye_ik, found.ok, found.q)
    ring = _choose_ring(solved.reshape(-1, RING_STEPS, HEADINGS), radii, angles)
    if ring is None:
        return None
    best, (near, far), point, all_round = ring
    distance = LOOK_DISTANCES_M[best]
    ready = _looking_ready_pose(eye_ik, _look_ik(eye_chain, distance), point, rng)
    if ready is None:
        return None
    height = float(eye_ik.fk(ready)[2, 3])
    return ViewPlan(
        tuple(float(v) for v in ready),
        height,
        (near, far),
        reach,
        position_only=True,
        look_distance_m=distance,
        object_headings_rad=None if all_round else _base_arc(eye_chain, ready, point),
    )


def _looking_ready_pose(
    eye_ik: SpatialIK, look_ik: SpatialIK, point, rng: np.random.Generator, tries: int = 48
) -> np.ndarray | None:
    """Of the solutions that look down at table point (x, y) with the arm out of the camera's
    view (`_clear_look`), the one whose camera looks most nearly straight down, with room from
    every joint's limits (`LIMIT_ROOM`) first."""
    target = np.repeat(np.eye(4)[None], tries, axis=0)
    target[:, 0, 3], target[:, 1, 3], target[:, 2, 3] = point[0], point[1], 0.0
    seeds = look_ik.random_configurations(tries, rng)
    found = look_ik.solve_batch(target, seeds, restarts=4, rng=rng)
    usable = _clear_look(eye_ik, found.ok, found.q)
    if not usable.any():
        return None
    span = eye_ik.upper - eye_ik.lower
    best, best_score = None, -math.inf
    for q in found.q[usable]:
        margin = float(np.min(np.minimum(q - eye_ik.lower, eye_ik.upper - q) / span))
        score = float(eye_ik.fk(q)[2, 2]) + (1.0 if margin >= LIMIT_ROOM else margin)
        if score > best_score:
            best, best_score = q, score
    return best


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


def _in_view(ik: SpatialIK, q: np.ndarray) -> bool:
    """True when the camera may see the arm: a point of the arm's skeleton (the segments from
    the base through every joint frame but the last, which the mount clears) within
    `ARM_RADIUS_M` of the view cone (`VIEW_HALF_ANGLE_RAD` about the optical axis) in front of
    the camera. An elbow folded down under the camera hides the table from it."""
    frames, _ = ik.chain.joint_frames(q)
    joints = np.vstack([np.zeros(3), frames[:-1, :3, 3]])
    t = np.linspace(0.0, 1.0, SKELETON_SAMPLES)[:, None, None]
    points = (joints[:-1] + t * (joints[1:] - joints[:-1])).reshape(-1, 3)
    camera = ik.fk(q)
    local = (points - camera[:3, 3]) @ camera[:3, :3]  # camera frame: it looks down its −z
    depth = -local[:, 2]
    lateral = np.hypot(local[:, 0], local[:, 1])
    seen = (depth > 0) & (lateral < depth * math.tan(VIEW_HALF_ANGLE_RAD) + ARM_RADIUS_M)
    return bool(seen.any())


def _ready_pose(
    ik: SpatialIK,
    view: np.ndarray,
    rng: np.random.Generator,
    yaw: float,
    tilt: float = 0.0,
    centre=(0.0, 0.0),
    tries: int = 48,
) -> np.ndarray | None:
    """Of the solutions for the camera viewing `view` (a table point and the height, `_targets`),
    the one farthest from the joint
    limits (relative to each joint's range) among those whose Jacobian is well conditioned and
    whose arm stays out of the camera's view (`_in_view`). An
    arm planned by the eye's position alone: the one whose camera looks most nearly down, then
    the farthest from the limits."""
    target = np.repeat(_targets(view[None], yaw, tilt, centre), tries, axis=0)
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
        if ik.rows != 3 and _in_view(ik, q):
            score -= 2.0  # the arm before the camera would hide the table from it
        if ik.rows == 3:
            # Camera z along world +z (looking straight down) first, but never at a limit: the
            # loop's small moves from there need room on every joint (a base joint at its limit
            # sent the arm round the other way for the next object, out of the camera's view).
            score += (10.0 if margin >= LIMIT_ROOM else 0.0) * float(ik.fk(q)[2, 2])
        if score > best_score:
            best, best_score = q, score
    return best
