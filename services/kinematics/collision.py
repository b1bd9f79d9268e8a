"""Collision checking for a URDF arm: itself, the table and declared obstacles (pure: numpy and
numba; no transport, no simulation).

    model = CollisionModel.for_arm(arms.get("franka_panda"))      # ~1 s: fit, then sample
    checker = CollisionChecker(model, Scene((Obstacle.box("crate", [0.5, 0, 0.1], [0.2, 0.2, 0.2]),)))
    checker.check(q)            # None, or Contact("obstacle", "panda_link7", "crate")
    checker.free_batch(Q)       # (N,) bool
    checker.path_free(q0, q1)   # the straight joint-space segment, checked at `path_steps`

The arm is one rigid body per moving link, each a few capsules that contain its collision
geometry, each capsule with the hull piece it bounds (`collision_geometry`; fixed and passive
children folded in). A capsule that touches something is only a candidate: its hull piece (a few
vertices' convex hull, grown by a millimetre or so) decides, by GJK against the other piece or
the obstacle (`collision_gjk.pieces_touch`), or by its lowest vertex against the table.
Obstacles (`collision_scene`) are exact boxes, spheres and cylinders (a cylinder is not turned
into a capsule); the table is the plane z = `Scene.table_z` of the base frame (sim_robot loads
the base at the origin, on the table top at z = 0), treated as a half space: anything below it
is in it.

The collision matrix is MoveIt's setup assistant's, by sampling: `samples` configurations drawn
uniformly within the limits (seeded: the same arm gives the same matrix), judged on the hull
pieces; a link pair is disabled when it is adjacent (parent–child), when it touches in at least
`ALWAYS_FRACTION` of the samples (the approximation overlaps there by construction) or when it
never comes within `NEVER_CLEARANCE_M` of touching (it cannot touch; the clearance keeps a pair
that only rarely touches from being disabled for missing the samples). A link that touches the
table in at least `ALWAYS_FRACTION` of them (the base, which stands on it) is not checked against
the table; every other link is. Obstacles are checked against every link.

Padding (`CollisionModel`, metres) grows every capsule and hull piece, for the matrix too, so the
matrix stays that of the shapes checked. Margin (`CollisionChecker`, metres) is the clearance
demanded from the table and the obstacles only, so that it never makes links that always sit
close collide.

Speed (this shared 2-core CPU, one thread, self + table + the five obstacles of
`collision_bench`; `python -m services.kinematics.collision_bench`, best of a few runs): the
iiwa (8 capsules, 4 capsule pairs) about 1.2 µs per configuration in a batch (0.65 µs with the
capsules alone), the Panda (18 capsules, 74 pairs) about 2.4 µs (1.4 µs); a single `free(q)`
call adds Python's call overhead (~2 µs). Building a model (fitting the capsules and hull
pieces, then 10,000 samples) takes about 0.8–1.7 s, plus numba's first compilation on a fresh
cache.

Fit: against PyBullet on random configurations (tests/kinematics/test_collision.py,
`CONFIGS` of them) no contact was missed, and about 3 % of the PyBullet-free configurations
(iiwa and Panda, self + table, with or without five obstacles) were called in contact, nearly
all by the wrist pair (iiwa link 5–7, Panda link 5–7) within a few millimetres of contact: the
pieces' radius (the 1 mm margin plus up to ~2 mm of simplification).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from services.kinematics import collision_kernel as kernel
from services.kinematics.collision_geometry import Body, arm_bodies
from services.kinematics.collision_scene import OBS_WIDTH, Contact, Scene
from services.kinematics.kernel_layout import chain_arrays
from services.kinematics.urdf import SerialChain, _axis_basis

ALWAYS_FRACTION = 0.95
"""A pair touching in at least this fraction of the samples is disabled as always touching (MoveIt's default)."""
NEVER_CLEARANCE_M = 0.01
"""A pair is disabled as never touching only when it never even comes this close in the samples."""
DEFAULT_SAMPLES = 10_000
PATH_STEP_FRACTION = 0.5
"""By default no point of the arm moves more than this fraction of the smallest capsule radius
between two checks of a path."""


# ---------------------------------------------------------------- the arm's model


@dataclass(frozen=True)
class CollisionModel:
    """An arm's capsules and its collision matrix (see the module docstring)."""

    chain: SerialChain
    bodies: tuple[Body, ...]
    enabled_pairs: tuple[tuple[str, str], ...]
    """Link pairs checked against each other, in body order: deterministic, inspectable."""
    disabled_pairs: dict[tuple[str, str], str]
    """Every other pair, with why: "adjacent", "always" or "never"."""
    table_links: tuple[str, ...]
    """Links checked against the table (the others always touch it)."""
    padding: float = 0.0
    samples: int = DEFAULT_SAMPLES
    touch_counts: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)
    """Per link pair (and link, "table"), in how many samples it touched."""

    @property
    def links(self) -> tuple[str, ...]:
        """The bodies by name: the root link, then each joint's child link."""
        return tuple(b.name for b in self.bodies)

    @classmethod
    def from_urdf(
        cls,
        urdf: str,
        chain: SerialChain,
        base_dir: Path | None = None,
        *,
        padding: float = 0.0,
        samples: int = DEFAULT_SAMPLES,
        seed: int = 0,
    ) -> CollisionModel:
        """Fit the capsules of `chain` (read from `urdf`) and sample its collision matrix."""
        if not (math.isfinite(padding) and padding >= 0):
            raise ValueError(f"padding: expected metres ≥ 0, got {padding!r}")
        fitted = arm_bodies(urdf, chain, base_dir)
        bodies = tuple(
            Body(b.name, b.links, tuple(_pad(c, padding) for c in b.capsules)) for b in fitted
        )
        packed = _Packed.of(chain, bodies)
        rng = np.random.default_rng(seed)
        Q = rng.uniform(chain.lower, chain.upper, size=(samples, chain.dof))
        counts, nears, table = kernel.body_contacts(
            Q,
            packed.origins,
            packed.prismatic,
            packed.caps,
            packed.cap_body,
            packed.hull,
            len(bodies),
            0.0,
            NEVER_CLEARANCE_M,
        )
        names = [b.name for b in bodies]
        enabled, disabled, touches = [], {}, {}
        for a in range(len(bodies)):
            touches[(names[a], "table")] = int(table[a])
            for b in range(a + 1, len(bodies)):
                pair = (names[a], names[b])
                touches[pair] = int(counts[a, b])
                if b == a + 1:
                    disabled[pair] = "adjacent"
                elif counts[a, b] >= ALWAYS_FRACTION * samples:
                    disabled[pair] = "always"
                elif nears[a, b] == 0:
                    disabled[pair] = "never"
                else:
                    enabled.append(pair)
        table_links = tuple(n for i, n in enumerate(names) if table[i] < ALWAYS_FRACTION * samples)
        return cls(chain, bodies, tuple(enabled), disabled, table_links, padding, samples, touches)

    @classmethod
    def for_arm(cls, model, **kwargs) -> CollisionModel:
        """For an `arms.ArmModel`: a bundled arm from PyBullet's file, a URDF arm from its text."""
        if model.urdf:
            return cls.from_urdf(model.urdf, model.chain, model.base_dir, **kwargs)
        from services.kinematics.urdf import bundled_urdf_path

        path = bundled_urdf_path(model.key)
        return cls.from_urdf(path.read_text(), model.chain, path.parent, **kwargs)

    @cached_property
    def packed(self) -> _Packed:
        return _Packed.of(self.chain, self.bodies)

    @cached_property
    def lever_arms(self) -> np.ndarray:
        """Per joint, how far (m) any capsule point beyond it can be from its axis (1 for a
        prismatic joint: a point moves as far as the joint): bounds a point's motion by
        Σ lever_i · |Δq_i|, whatever the configuration."""
        p = self.packed
        n = self.chain.dof
        steps = np.linalg.norm(p.origins[:, :3, 3], axis=1)  # frame k-1 → frame k
        extent = np.zeros(n + 1)
        for k in range(p.caps.shape[0]):
            reach = max(np.linalg.norm(p.caps[k, 0:3]), np.linalg.norm(p.caps[k, 3:6]))
            body = p.cap_body[k]
            extent[body] = max(extent[body], reach + p.caps[k, 6])
        levers = np.ones(n)
        for i in range(n):
            if p.prismatic[i]:
                continue
            # Body k (k > i) rides on frame k-1; its origin is within Σ steps[i+1 .. k-1] of joint i's.
            levers[i] = max(
                extent[k] + float(np.sum(steps[i + 1 : k])) for k in range(i + 1, n + 1)
            )
        return levers


def _pad(capsule, padding: float):
    return capsule.grown(padding) if padding else capsule


@dataclass(frozen=True)
class _Packed:
    """The model as the kernels take it (see `collision_kernel`)."""

    origins: np.ndarray
    prismatic: np.ndarray
    caps: np.ndarray
    cap_body: np.ndarray
    hull: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    """Per capsule its hull piece: vertices (V, 3) in its body's z-form frame, where each
    capsule's start (m + 1,), radius (m,), and whether the capsule is the shape itself (m,)."""

    @classmethod
    def of(cls, chain: SerialChain, bodies: Sequence[Body]) -> _Packed:
        origins, prismatic, _tip = chain_arrays(chain.zform())
        rows, owner, verts, starts, radii, exact = [], [], [], [0], [], []
        for index, body in enumerate(bodies):
            # z-form frame k = URDF frame k · B_k, so a point p of the link is B_kᵀ p there.
            basis = np.eye(3) if index == 0 else _axis_basis(chain.joints[index - 1].axis)
            for c in body.capsules:
                rows.append(np.concatenate([basis.T @ c.a, basis.T @ c.b, [c.radius]]))
                owner.append(index)
                points, radius = c.piece()
                verts.append(points @ basis)
                starts.append(starts[-1] + len(points))
                radii.append(radius)
                exact.append(c.hull is None)
        return cls(
            origins,
            prismatic,
            np.ascontiguousarray(np.array(rows, dtype=np.float64).reshape(-1, 7)),
            np.array(owner, dtype=np.int64),
            (
                np.ascontiguousarray(np.concatenate(verts or [np.empty((0, 3))]), dtype=np.float64),
                np.array(starts, dtype=np.int64),
                np.array(radii, dtype=np.float64),
                np.array(exact, dtype=np.bool_),
            ),
        )


# ---------------------------------------------------------------- the checker


class CollisionChecker:
    """Checks configurations of `model`'s arm in `scene`, with `margin` (m) of clearance from the
    table and obstacles."""

    def __init__(self, model: CollisionModel, scene: Scene | None = None, margin: float = 0.0):
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin: expected metres ≥ 0, got {margin!r}")
        self.model = model
        self.scene = scene or Scene()
        self.margin = float(margin)
        p = model.packed
        index = {name: i for i, name in enumerate(model.links)}
        pairs = [
            (i, k)
            for a, b in model.enabled_pairs
            for i in np.flatnonzero(p.cap_body == index[a])
            for k in np.flatnonzero(p.cap_body == index[b])
        ]
        self._pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        on_table = [index[n] for n in model.table_links] if self.scene.table else []
        self._table_caps = np.flatnonzero(np.isin(p.cap_body, on_table)).astype(np.int64)
        self._obs = np.array([o.row() for o in self.scene.obstacles], dtype=np.float64).reshape(
            -1, OBS_WIDTH
        )
        self._args = (
            p.origins,
            p.prismatic,
            p.caps,
            p.cap_body,
            p.hull,
            self._pairs,
            self._table_caps,
            float(self.scene.table_z),
            self._obs,
            self.margin,
        )
        radii = p.caps[:, 6]
        self.capsule_pairs = self._pairs.shape[0]
        """How many capsule pairs a configuration's self-check tests."""
        self.path_step = PATH_STEP_FRACTION * float(radii.min()) if radii.size else 0.01
        """The largest motion (m) of any point of the arm between two checks of a path."""

    def with_scene(self, scene: Scene) -> CollisionChecker:
        return CollisionChecker(self.model, scene, self.margin)

    def _q(self, q) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape[-1:] != (self.model.chain.dof,):
            raise ValueError(
                f"q: expected {self.model.chain.dof} joint values, got shape {q.shape}"
            )
        return q

    def _contact(self, kind: int, i: int, j: int) -> Contact | None:
        names = self.model.links
        owner = self.model.packed.cap_body
        if kind == kernel.NONE:
            return None
        if kind == kernel.SELF:
            return Contact("self", names[owner[i]], names[owner[j]])
        if kind == kernel.TABLE:
            return Contact("table", names[owner[i]], "table")
        return Contact("obstacle", names[owner[i]], self.scene.obstacles[j].id)

    def check(self, q) -> Contact | None:
        """None where q (dof,) is free, else the first contact found."""
        return self._contact(*kernel.first_contact(self._q(q), *self._args))

    def free(self, q) -> bool:
        return kernel.first_contact(self._q(q), *self._args)[0] == kernel.NONE

    def free_batch(self, Q) -> np.ndarray:
        """(N,) bool for configurations Q (N, dof): True where free."""
        return kernel.free_batch(np.atleast_2d(self._q(Q)), *self._args)

    def path_steps(self, q0, q1) -> int:
        """Intervals the segment q0 → q1 is cut into so that no point of the arm moves more
        than `path_step` between checks (from the joints' lever arms)."""
        travel = float(np.sum(self.model.lever_arms * np.abs(self._q(q1) - self._q(q0))))
        return max(1, math.ceil(travel / self.path_step))

    def path_contact(self, q0, q1) -> tuple[float, Contact] | None:
        """None where the straight joint-space segment q0 → q1 is free at `path_steps`, else the
        fraction along it of the first configuration in contact and the contact."""
        steps = self.path_steps(q0, q1)
        s, kind, i, j = kernel.first_contact_on_path(self._q(q0), self._q(q1), steps, *self._args)
        contact = self._contact(kind, i, j)
        return None if contact is None else (s / steps, contact)

    def path_free(self, q0, q1) -> bool:
        return self.path_contact(q0, q1) is None
