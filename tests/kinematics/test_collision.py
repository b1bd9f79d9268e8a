"""Pure tier, with PyBullet (DIRECT) as the reference: the capsule collision checker
(`services.kinematics.collision`) on the real URDFs — PyBullet's iiwa and Panda and the test arms.

The reference places the same obstacles as PyBullet bodies and a table box whose top is z = 0,
and asks `getClosestPoints` (distance 0) for every link pair the checker checks, the table and
every obstacle. The checker must never call free what PyBullet finds in contact; its false alarms
(contact called where PyBullet finds none) are measured and bounded: 2.3 % (Panda) and 2.9 %
(iiwa) of the PyBullet-free random configurations when measured (with the capsules alone, before
their hull pieces decided: 17 % and 45 %), nearly all the wrist pair within a few millimetres of
contact in PyBullet (the hull pieces' 1 mm margin and simplification).
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from services.kinematics import arms, collision_distance, collision_gjk, collision_kernel
from services.kinematics.collision import CollisionChecker, CollisionModel
from services.kinematics.collision_bench import FIVE_OBSTACLES
from services.kinematics.collision_geometry import HULL_POINTS, contains, fit_capsules
from services.kinematics.collision_scene import Contact, Obstacle, Scene
from services.kinematics.tool_extent import mesh_vertices
from services.kinematics.urdf import bundled_urdf_path
from services.kinematics.urdf_files import load_urdf_arm
from services.sim_robot.urdf_meshes import loadable_urdf

ARMS_DIR = Path(__file__).resolve().parents[1] / "data" / "arms"
CONFIGS = 300


@pytest.fixture(scope="module")
def iiwa() -> CollisionModel:
    return CollisionModel.for_arm(arms.get("kuka_iiwa"))


@pytest.fixture(scope="module")
def panda() -> CollisionModel:
    return CollisionModel.for_arm(arms.get("franka_panda"))


def _test_arm(name: str) -> tuple[CollisionModel, str, Path]:
    arm = load_urdf_arm(ARMS_DIR / f"{name}.urdf", "tool0")
    assert arm.base_dir is not None
    return CollisionModel.from_urdf(arm.urdf, arm.chain, arm.base_dir), arm.urdf, arm.base_dir


class Reference:
    """The arm in PyBullet with the scene's obstacles and a table box under z = 0."""

    def __init__(self, model: CollisionModel, urdf_path: Path, scene: Scene):
        self.model = model
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        self.body = pb.loadURDF(str(urdf_path), useFixedBase=True, physicsClientId=c)
        link_index, joint_index = {}, {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=c)):
            info = pb.getJointInfo(self.body, j, physicsClientId=c)
            link_index[info[12].decode()] = j
            joint_index[info[1].decode()] = j
        root = model.bodies[0].name
        # PyBullet's links of each of the checker's bodies (-1: the base link).
        self.links = {
            b.name: [-1 if n == root else link_index[n] for n in b.links if n == root or n in link_index]
            for b in model.bodies
        }  # fmt: skip
        self.joints = [joint_index[j.name] for j in model.chain.joints]
        table = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[3, 3, 0.5], physicsClientId=c)
        self.table = pb.createMultiBody(0, table, basePosition=[0, 0, -0.5], physicsClientId=c)
        self.obstacles = {}
        for o in scene.obstacles:
            if o.shape == "box":
                assert o.size is not None
                half = [v / 2 for v in o.size]
                shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
            elif o.shape == "sphere":
                shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=o.radius, physicsClientId=c)
            else:
                shape = pb.createCollisionShape(
                    pb.GEOM_CYLINDER, radius=o.radius, height=o.height, physicsClientId=c
                )
            self.obstacles[o.id] = pb.createMultiBody(
                0, shape, basePosition=o.position, baseOrientation=o.orientation, physicsClientId=c
            )

    def close(self) -> None:
        pb.disconnect(self.client)

    def set(self, q) -> None:
        for index, value in zip(self.joints, q):
            pb.resetJointState(self.body, index, float(value), physicsClientId=self.client)

    def _distance(self, other: int, link: str, other_links=(-1,), within: float = 0.0) -> float:
        best = math.inf
        for a in self.links[link]:
            for b in other_links:
                points = pb.getClosestPoints(
                    self.body,
                    other,
                    within,
                    linkIndexA=a,
                    linkIndexB=b,
                    physicsClientId=self.client,
                )
                best = min([best] + [p[8] for p in points])
        return best

    def pair_distance(self, a: str, b: str, within: float = 0.0) -> float:
        return self._distance(self.body, a, self.links[b], within)

    def contacts(self, q) -> list[tuple[str, str]]:
        """(link, other) for every contact PyBullet finds among what the checker checks."""
        self.set(q)
        found = [(a, b) for a, b in self.model.enabled_pairs if self.pair_distance(a, b) < 0]
        found += [(n, "table") for n in self.model.table_links if self._distance(self.table, n) < 0]
        for oid, body in self.obstacles.items():
            found += [(n, oid) for n in self.model.links if self._distance(body, n) < 0]
        return found


def _compare(model: CollisionModel, urdf_path: Path, scene: Scene, n: int, seed: int):
    """(configurations, PyBullet contacts, checker free, missed) over n random configurations."""
    checker = CollisionChecker(model, scene)
    reference = Reference(model, urdf_path, scene)
    try:
        rng = np.random.default_rng(seed)
        Q = rng.uniform(model.chain.lower, model.chain.upper, size=(n, model.chain.dof))
        free = checker.free_batch(Q)
        touching = [reference.contacts(q) for q in Q]
    finally:
        reference.close()
    missed = [(q, c) for q, c, f in zip(Q, touching, free) if c and f]
    return Q, touching, free, missed


def _false_alarm_rate(touching, free) -> float:
    clear = [f for c, f in zip(touching, free) if not c]
    return 1.0 - float(np.mean(clear))


# ---------------------------------------------------------------- against PyBullet


# Measured (seed 5, 300 configurations, five obstacles): iiwa 2.9 %, Panda 2.3 %.
@pytest.mark.parametrize(("name", "bound"), [("kuka_iiwa", 0.08), ("franka_panda", 0.08)])
def test_never_calls_free_a_configuration_pybullet_finds_in_contact(name, bound, request):
    model = request.getfixturevalue("iiwa" if name == "kuka_iiwa" else "panda")
    _, touching, free, missed = _compare(
        model, bundled_urdf_path(name), Scene(FIVE_OBSTACLES), CONFIGS, seed=5
    )
    assert missed == []
    assert sum(bool(c) for c in touching) > CONFIGS // 5  # the test does meet contacts
    rate = _false_alarm_rate(touching, free)
    print(f"{name}: false alarms {rate:.1%} of PyBullet-free configurations")
    assert rate <= bound


@pytest.mark.parametrize("name", ["five_axis_gripper_arm", "six_axis_arm"])
def test_test_arms_never_called_free_where_pybullet_finds_contact(name):
    model, urdf, base_dir = _test_arm(name)
    text, _missing = loadable_urdf(urdf, base_dir)  # the stand-ins sim_robot draws
    scene = Scene(
        (
            Obstacle.box("box", [0.3, 0.1, 0.2], [0.15, 0.2, 0.1]),
            Obstacle.sphere("ball", [-0.2, 0.3, 0.4], 0.08),
            Obstacle.cylinder("post", [0.1, -0.35, 0.2], 0.05, 0.4),
        )
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "arm.urdf"
        path.write_text(text)
        _, touching, free, missed = _compare(model, path, scene, 150, seed=7)
    assert missed == []
    # Measured: 2.0 % (five-axis), 2.0 % (six-axis; its stand-ins are exact capsules).
    assert _false_alarm_rate(touching, free) <= 0.1


def test_pairs_disabled_as_never_touching_never_touch_in_pybullet(panda):
    never = [pair for pair, why in panda.disabled_pairs.items() if why == "never"]
    assert never
    reference = Reference(panda, bundled_urdf_path("franka_panda"), Scene())
    try:
        rng = np.random.default_rng(11)
        for q in rng.uniform(panda.chain.lower, panda.chain.upper, size=(200, panda.chain.dof)):
            reference.set(q)
            assert all(reference.pair_distance(a, b) >= 0 for a, b in never), q
    finally:
        reference.close()


# ---------------------------------------------------------------- the capsules


@pytest.mark.parametrize(
    "mesh",
    ["kuka_iiwa/meshes/link_2.stl", "franka_panda/meshes/collision/link5.obj",
     "franka_panda/meshes/collision/hand.obj"],
)  # fmt: skip
def test_fitted_capsules_contain_the_meshes_convex_hull(mesh):
    vertices = mesh_vertices(bundled_urdf_path("kuka_iiwa").parents[1] / mesh)
    assert vertices is not None
    capsules = fit_capsules(np.unique(vertices, axis=0))
    rng = np.random.default_rng(0)
    # Points of the convex hull: the vertices and random convex combinations of few of them.
    picks = rng.integers(0, len(vertices), size=(20_000, 3))
    weights = rng.dirichlet(np.ones(3), size=20_000)
    hull_points = np.concatenate([vertices, np.einsum("nk,nkd->nd", weights, vertices[picks])])
    inside = np.zeros(len(hull_points), dtype=bool)
    for capsule in capsules:
        inside |= contains(capsule, hull_points, 1e-9)
    assert inside.all()
    # So do their hull pieces, which decide where the capsules touch.
    in_piece = np.zeros(len(hull_points), dtype=bool)
    scratch = np.empty((9, 3))
    for capsule in capsules:
        points, radius = capsule.piece()
        assert len(points) <= HULL_POINTS and radius < 0.01
        chosen = np.arange(len(points))
        for n in np.flatnonzero(~in_piece):
            d = collision_gjk.point_hull_distance(
                hull_points[n], points, chosen, len(points), scratch
            )
            in_piece[n] = d <= radius + 1e-9
    assert in_piece.all()


def test_every_link_of_the_panda_is_folded_into_a_moving_body(panda):
    assert panda.links == tuple(f"panda_link{i}" for i in range(8))
    hand = panda.bodies[-1]
    assert {"panda_hand", "panda_leftfinger", "panda_rightfinger"} <= set(hand.links)
    assert len(hand.capsules) >= 2  # the hand and its fingers are not one blob


def test_a_missing_mesh_is_the_stand_in_capsule_sim_robot_draws():
    model, _, _ = _test_arm("six_axis_arm")
    upper = model.bodies[model.links.index("upper_arm_link")]
    (capsule,) = upper.capsules
    # From the link frame to the elbow joint (0, -0.1197, 0.425): radius 0.04 (+1 mm margin).
    assert capsule.radius == pytest.approx(0.041)
    end = np.array([0.0, -0.1197, 0.425])
    assert np.linalg.norm(capsule.b - (end - 0.04 * end / np.linalg.norm(end))) < 1e-9


# ---------------------------------------------------------------- the collision matrix


def test_the_matrix_disables_adjacent_links_and_keeps_pairs_that_can_touch(iiwa, panda):
    assert panda.disabled_pairs[("panda_link0", "panda_link1")] == "adjacent"
    assert iiwa.disabled_pairs[("lbr_iiwa_link_3", "lbr_iiwa_link_4")] == "adjacent"
    # The wrist and flange can be folded down onto the base.
    assert ("lbr_iiwa_link_0", "lbr_iiwa_link_7") in iiwa.enabled_pairs
    assert ("panda_link0", "panda_link7") in panda.enabled_pairs
    # The shoulder's links turn about the base's axis: they can never meet the base's shell.
    assert iiwa.disabled_pairs[("lbr_iiwa_link_0", "lbr_iiwa_link_2")] == "never"
    every = set(panda.enabled_pairs) | set(panda.disabled_pairs)
    assert len(every) == 8 * 7 // 2


def test_the_base_standing_on_the_table_is_not_checked_against_it(iiwa, panda):
    assert "lbr_iiwa_link_0" not in iiwa.table_links
    assert "panda_link0" not in panda.table_links
    assert "lbr_iiwa_link_7" in iiwa.table_links
    assert "panda_link7" in panda.table_links


def test_the_matrix_is_deterministic_for_a_seed():
    arm = arms.get("franka_panda")
    a = CollisionModel.for_arm(arm, samples=2000, seed=3)
    b = CollisionModel.for_arm(arm, samples=2000, seed=3)
    assert a.enabled_pairs == b.enabled_pairs
    assert a.touch_counts == b.touch_counts


# ---------------------------------------------------------------- named contacts


def test_a_configuration_folded_into_the_table_collides_with_table(iiwa):
    checker = CollisionChecker(iiwa)
    q = np.zeros(7)
    q[1] = 2.0  # the shoulder bent 115° from upright: the stretched arm reaches below z = 0
    contact = checker.check(q)
    assert contact is not None and contact.kind == "table" and contact.other == "table"
    assert checker.check(np.zeros(7)) is None
    assert CollisionChecker(iiwa, Scene(table=False)).check(q) is None


def test_a_box_around_the_tip_collides_and_is_named(panda):
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    tip = panda.chain.fk(q)[:3, 3]
    scene = Scene((Obstacle.box("crate", tip, [0.04, 0.04, 0.04]),))
    assert CollisionChecker(panda).check(q) is None
    assert CollisionChecker(panda, scene).check(q) == Contact("obstacle", "panda_link7", "crate")


def test_margin_demands_clearance_from_obstacles(panda):
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    tip = panda.chain.fk(q)[:3, 3]
    ball = Obstacle.sphere("ball", tip + np.array([0.0, 0.0, 0.3]), 0.02)
    near = CollisionChecker(panda, Scene((ball,)))
    assert near.free(q)
    assert not CollisionChecker(panda, Scene((ball,)), margin=0.3).free(q)


def test_self_collision_is_named_by_its_links(iiwa):
    # Random configurations meet self-contacts; each is named by an enabled pair of links.
    checker = CollisionChecker(iiwa, Scene(table=False))
    rng = np.random.default_rng(2)
    Q = rng.uniform(iiwa.chain.lower, iiwa.chain.upper, size=(2000, 7))
    contacts = [checker.check(q) for q in Q]
    selfs = {(c.link, c.other) for c in contacts if c is not None}
    assert selfs and selfs <= set(iiwa.enabled_pairs)


# ---------------------------------------------------------------- paths


def test_path_free_detects_an_obstacle_between_two_free_configurations(iiwa):
    q0 = np.array([-1.0, 0.8, 0.0, -1.0, 0.0, 0.8, 0.0])
    q1 = q0.copy()
    q1[0] = 1.0
    middle = iiwa.chain.fk(0.5 * (q0 + q1))[:3, 3]
    scene = Scene((Obstacle.sphere("ball", middle, 0.03),))
    checker = CollisionChecker(iiwa, scene)
    assert checker.free(q0) and checker.free(q1)
    assert CollisionChecker(iiwa).path_free(q0, q1)
    assert not checker.path_free(q0, q1)
    found = checker.path_contact(q0, q1)
    assert found is not None and 0 < found[0] < 1 and found[1].other == "ball"


def test_path_steps_keep_every_capsule_point_within_the_step(panda):
    checker = CollisionChecker(panda)
    rng = np.random.default_rng(4)
    p = panda.packed
    for _ in range(5):
        q0, q1 = rng.uniform(panda.chain.lower, panda.chain.upper, size=(2, 7))
        steps = checker.path_steps(q0, q1)
        # The ends of every capsule, at the checked configurations and 4 between each two.
        qs = q0 + (q1 - q0) * np.linspace(0, 1, 4 * steps + 1)[:, None]
        world = np.empty((len(qs), p.caps.shape[0], 6))
        frames = np.empty((8, 3, 4))
        for k, q in enumerate(qs):
            collision_kernel.place(q, p.origins, p.prismatic, p.caps, p.cap_body, world[k], frames)
        moved = np.linalg.norm(world[4:] - world[:-4], axis=-1) if steps else 0
        assert np.max(moved) <= checker.path_step * (1 + 1e-9)


# ---------------------------------------------------------------- distances and obstacles


def test_segment_distances_match_dense_sampling():
    rng = np.random.default_rng(8)
    t = np.linspace(0, 1, 4001)[:, None]
    for _ in range(100):
        a, b = rng.uniform(-0.4, 0.4, size=(2, 3))
        segment = a + t * (b - a)
        half = rng.uniform(0.02, 0.2, size=3)
        outside = np.maximum(np.abs(segment) - half, 0.0)
        box = float(np.min(np.linalg.norm(outside, axis=1)))
        got = math.sqrt(collision_distance.segment_box_d2(a, b - a, half, np.empty(8)))
        assert got == pytest.approx(box, abs=2e-4)
        radial = np.maximum(np.linalg.norm(segment[:, :2], axis=1) - half[0], 0.0)
        axial = np.maximum(np.abs(segment[:, 2]) - half[2], 0.0)
        cylinder = float(np.min(np.hypot(radial, axial)))
        # The search stops once the answer to "closer than `stop`?" is known: ask that.
        for stop in (0.01, 0.05, 0.1, 0.2):
            if abs(cylinder - stop) > 2e-4:
                got = collision_distance.segment_cylinder_distance(a, b - a, half[0], half[2], stop)
                assert (got < stop) == (cylinder < stop)
        c, d = rng.uniform(-0.4, 0.4, size=(2, 3))
        other = c + np.linspace(0, 1, 4001)[:, None] * (d - c)
        dense = min(float(np.min(np.linalg.norm(other - p, axis=1))) for p in segment[::20])
        got = math.sqrt(collision_distance.segment_segment_d2(*a, *b, *c, *d))
        assert got <= dense + 1e-12 and got == pytest.approx(dense, abs=2e-3)


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"shape": "cone", "position": [0, 0, 0], "radius": 0.1}, "shape"),
        ({"shape": "box", "position": [0, 0], "size": [0.1, 0.1, 0.1]}, "position"),
        ({"shape": "box", "position": [0, 0, 0], "size": [0.1, -0.1, 0.1]}, "size[1]"),
        ({"shape": "sphere", "position": [0, 0, 0]}, "radius"),
        ({"shape": "cylinder", "position": [0, 0, 0], "radius": 0.1}, "height"),
        ({"shape": "sphere", "position": [0, 0, 0], "radius": 0.1, "orientation": [0, 0, 0, 0]}, "orientation"),
    ],
)  # fmt: skip
def test_a_bad_obstacle_is_refused_naming_the_field(data, field):
    with pytest.raises(ValueError, match=rf"^{re.escape(field)}:"):
        Obstacle.from_dict("o", data)


def test_an_obstacle_turned_by_its_quaternion_is_where_pybullet_puts_it(iiwa):
    # A long thin bar turned 90° about x lies along y: it blocks y, not z.
    bar = Obstacle.box(
        "bar", [0.0, 0.0, 0.0], [0.02, 0.02, 1.0], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)]
    )
    rotation = bar.rotation()
    assert np.allclose(rotation @ [0, 0, 1], [0, -1, 0])
    quaternion = pb.getQuaternionFromEuler([math.pi / 2, 0, 0])
    assert np.allclose(np.array(pb.getMatrixFromQuaternion(quaternion)).reshape(3, 3), rotation)
