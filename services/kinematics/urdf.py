"""Serial chains read from URDF: forward kinematics, geometric Jacobian and joint limits.

The same functions run on numpy arrays and on torch tensors (batched, differentiable), as in
`planar2r`. Only the chain from the root link to the chosen tip link is kept; fixed joints on it
are folded into the following joint's origin. Poses are 4×4 homogeneous matrices (metres).

`SerialChain.fk` / `jacobian` are the reference (4×4 matrix products per joint). `ZChain` is the
same chain rewritten so that every joint turns about (or slides along) its own frame's z axis,
with the constant transforms folded into one per joint and applied column by column with zero
factors skipped: elementwise array ops only. On 8192 configurations with 1 torch thread its
forward + backward pass (the PINN's physics loss) took 16–26 ms against 60–80 ms for the
reference, and in numpy FK / Jacobian of 10,000 took 4 / 8 ms against 18 / 36 ms; it is the base
of the numpy batch IK.

Agreement with PyBullet (tests/kinematics/test_urdf.py, tests/kinematics/test_spatial_ik.py):
the Jacobian matches `calculateJacobian` to 1e-12. `getLinkState`'s `worldLinkFramePosition`
(index 4) matches only to ~1e-7: PyBullet's client (`b3GetLinkState`) composes it from the
centre-of-mass frame and the inverse local inertial frame with Bullet3Common's `b3Transform`,
whose scalar is float unless built with B3_USE_DOUBLE_PRECISION. Its double
precision parts — `linkWorldPosition`/`linkWorldOrientation` (indices 0, 1, the inertial frame)
composed with the inverse of `localInertialFramePosition`/`Orientation` (2, 3) in float64 —
match our tip pose to ~1e-15.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.kinematics._xp import namespace, stack

# Arms that ship with PyBullet's data package, by the name the API uses.
BUNDLED = {
    "kuka_iiwa": ("kuka_iiwa/model.urdf", "lbr_iiwa_link_7"),
    "franka_panda": ("franka_panda/panda.urdf", "panda_hand"),
}


def bundled_urdf_path(name: str) -> Path:
    import pybullet_data  # a data package: no simulation is started

    return Path(pybullet_data.getDataPath()) / BUNDLED[name][0]


def _floats(text: str | None, n: int = 3) -> np.ndarray:
    if not text:
        return np.zeros(n)
    values = np.array([float(v) for v in text.split()])
    if values.shape != (n,):
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return values


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def transform(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*rpy)
    t[:3, 3] = xyz
    return t


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # revolute, continuous, prismatic
    origin: np.ndarray  # 4×4, parent link frame → joint frame at q = 0 (fixed joints folded in)
    axis: np.ndarray  # unit 3-vector in the joint frame
    lower: float
    upper: float
    velocity: float
    effort: float


@dataclass(frozen=True)
class SerialChain:
    name: str
    root: str
    tip: str
    joints: tuple[Joint, ...]
    tip_offset: np.ndarray  # 4×4, last joint frame → tip link frame (fixed joints after the last)

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    def mid_pose(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    # ------------------------------------------------------------ kinematics

    def joint_frames(self, q):
        """World poses of every joint frame after its motion, (..., dof, 4, 4), and the tip's (..., 4, 4)."""
        xp = namespace(q)
        batch = q.shape[:-1]
        t = _eye(xp, q, batch)
        frames = []
        for i, joint in enumerate(self.joints):
            t = t @ _const(xp, q, joint.origin)
            t = t @ _joint_motion(xp, q, joint, q[..., i])
            frames.append(t)
        tip = t @ _const(xp, q, self.tip_offset)
        return stack(xp, frames, axis=-3), tip

    def fk(self, q):
        """Tip link pose (..., 4, 4) from joints (..., dof)."""
        return self.joint_frames(q)[1]

    def jacobian(self, q):
        """Geometric Jacobian of the tip, (..., 6, dof): rows vx, vy, vz, wx, wy, wz in the world frame."""
        xp = namespace(q)
        frames, tip = self.joint_frames(q)
        p_tip = tip[..., :3, 3]
        cols = []
        for i, joint in enumerate(self.joints):
            r = frames[..., i, :3, :3]
            z = (r @ _const(xp, q, joint.axis)[..., None])[..., 0]
            if joint.kind == "prismatic":
                cols.append(_cat(xp, [z, z * 0.0]))
            else:
                p = frames[..., i, :3, 3]
                cols.append(_cat(xp, [_cross(xp, z, p_tip - p), z]))
        return stack(xp, cols, axis=-1)

    def zform(self) -> ZChain:
        """The same chain in z-form (fast elementwise FK and Jacobian; see `ZChain`)."""
        return ZChain.of(self)

    def within_limits(self, q, tol: float = 1e-12):
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)


def _const(xp, like, array: np.ndarray):
    if xp is np:
        return array
    return xp.as_tensor(array, dtype=like.dtype, device=like.device)


def _eye(xp, like, batch):
    if xp is np:
        return np.broadcast_to(np.eye(4), (*batch, 4, 4)).copy()
    return xp.eye(4, dtype=like.dtype, device=like.device).expand(*batch, 4, 4)


def _cat(xp, parts):
    return np.concatenate(parts, -1) if xp is np else xp.cat(parts, dim=-1)


def _cross(xp, a, b):
    return np.cross(a, b) if xp is np else xp.linalg.cross(a, b)


def _joint_motion(xp, like, joint: Joint, qi):
    """4×4 motion of one joint by qi (...,): rotation about, or translation along, its axis."""
    ax, ay, az = (float(v) for v in joint.axis)
    zero, one = qi * 0.0, qi * 0.0 + 1.0
    if joint.kind == "prismatic":
        rows = [
            [one, zero, zero, ax * qi],
            [zero, one, zero, ay * qi],
            [zero, zero, one, az * qi],
        ]
    else:  # Rodrigues' formula
        c, s = xp.cos(qi), xp.sin(qi)
        v = 1.0 - c
        rows = [
            [c + ax * ax * v, ax * ay * v - az * s, ax * az * v + ay * s, zero],
            [ay * ax * v + az * s, c + ay * ay * v, ay * az * v - ax * s, zero],
            [az * ax * v - ay * s, az * ay * v + ax * s, c + az * az * v, zero],
        ]
    rows.append([zero, zero, zero, one])
    return stack(xp, [stack(xp, row) for row in rows], axis=-2)


def load_chain(urdf: str | Path, tip: str, name: str | None = None) -> SerialChain:
    """The chain from the URDF's root link to `tip`. Raises ValueError on a malformed file."""
    robot = ET.parse(str(urdf)).getroot()
    if tip not in {link.get("name") for link in robot.findall("link")}:
        raise ValueError(
            f"link {tip!r} is not in {urdf}"
        )  # checked here too: the message names the file
    return chain_from_element(robot, tip, name or Path(urdf).stem)


def origin_transform(element: ET.Element) -> np.ndarray:
    """The 4×4 transform of an element's `<origin xyz rpy>` (a joint's, a visual's); identity
    where it has none, zeros for an attribute left out."""
    origin = element.find("origin")
    return transform(
        _floats(origin.get("xyz") if origin is not None else None),
        _floats(origin.get("rpy") if origin is not None else None),
    )


def joint_link(joint: ET.Element, end: str) -> str:
    """The link a joint's `<parent>` or `<child>` names; ValueError naming the joint if none."""
    element = joint.find(end)
    link = element.get("link") if element is not None else None
    if not link:
        raise ValueError(f"joint {joint.get('name')!r} has no <{end} link=...>")
    return link


def chain_from_element(robot: ET.Element, tip: str, name: str) -> SerialChain:
    """The chain from the root link of a parsed `<robot>` to `tip`. Raises ValueError on a malformed tree."""
    by_child: dict[str, ET.Element] = {}
    children: set[str] = set()
    links = {link.get("name") for link in robot.findall("link")}
    for joint in robot.findall("joint"):
        child = joint_link(joint, "child")
        by_child[child] = joint
        children.add(child)
    if tip not in links:
        raise ValueError(f"link {tip!r} is not in robot {robot.get('name')!r}")
    path = []
    link = tip
    while link in by_child:
        joint = by_child[link]
        path.append(joint)
        link = joint_link(joint, "parent")
    root = link
    path.reverse()

    joints: list[Joint] = []
    pending = np.eye(4)  # fixed transforms accumulated since the last moving joint
    for element in path:
        t = origin_transform(element)
        kind = element.get("type")
        if kind == "fixed":
            pending = pending @ t
            continue
        if kind not in ("revolute", "continuous", "prismatic"):
            raise ValueError(f"joint {element.get('name')!r} has unsupported type {kind!r}")
        axis_el = element.find("axis")
        axis = _floats(axis_el.get("xyz")) if axis_el is not None else np.array([1.0, 0.0, 0.0])
        axis = axis / np.linalg.norm(axis)
        limit = element.find("limit")
        lower = (
            float(limit.get("lower", -math.pi))
            if limit is not None and kind != "continuous"
            else -math.pi
        )
        upper = (
            float(limit.get("upper", math.pi))
            if limit is not None and kind != "continuous"
            else math.pi
        )
        joints.append(
            Joint(
                name=element.get("name", ""),
                kind=kind,
                origin=pending @ t,
                axis=axis,
                lower=lower,
                upper=upper,
                velocity=float(limit.get("velocity", "inf")) if limit is not None else math.inf,
                effort=float(limit.get("effort", "inf")) if limit is not None else math.inf,
            )
        )
        pending = np.eye(4)
    if not joints:
        raise ValueError(f"no moving joint between {root!r} and {tip!r}")
    return SerialChain(name=name, root=root, tip=tip, joints=tuple(joints), tip_offset=pending)


def _axis_basis(axis: np.ndarray) -> np.ndarray:
    """A rotation B whose third column is `axis`: the joint then moves about its frame's z."""
    a = axis / np.linalg.norm(axis)
    if np.allclose(a, [0.0, 0.0, 1.0], atol=1e-15):
        return np.eye(3)
    if np.allclose(a, [0.0, 0.0, -1.0], atol=1e-15):
        return np.diag([1.0, -1.0, -1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(a, x), a])


def _snap(m: np.ndarray) -> np.ndarray:
    """rpy of ±π/2 leaves cos = 6e-17 and 1 − 1e-16 in the matrices: make them the exact 0 and
    ±1 they stand for, so the folded code skips them (a change far below 1e-15 in any pose)."""
    m = m.copy()
    m[np.abs(m) < 1e-15] = 0.0
    for v in (1.0, -1.0):
        m[np.abs(m - v) < 4e-16] = v
    return m


@dataclass(frozen=True)
class ZChain:
    """The chain with every joint moving along or about its frame's z axis.

    Frame i is turned by a constant rotation B_i (third column = the joint axis); B_{i−1}ᵀ is
    folded into the next origin and into the tip offset, so joint positions, joint axes in the
    world and the tip pose are those of the URDF chain (only the joint frames' x, y differ)."""

    origins: tuple[np.ndarray, ...]  # 4×4 each: frame i−1 (z-form) → frame i at q = 0
    prismatic: tuple[bool, ...]
    tip: np.ndarray  # 4×4: last frame (z-form) → tip link

    @classmethod
    def of(cls, chain: SerialChain) -> ZChain:
        origins = []
        prev = np.eye(4)
        for joint in chain.joints:
            b = np.eye(4)
            b[:3, :3] = _axis_basis(joint.axis)
            origins.append(
                _snap(prev.T @ joint.origin @ b)
            )  # prev is a rotation: inverse = transpose
            prev = b
        return cls(
            tuple(origins),
            tuple(j.kind == "prismatic" for j in chain.joints),
            _snap(prev.T @ chain.tip_offset),
        )

    @property
    def dof(self) -> int:
        return len(self.origins)

    def frames(self, q):
        """Tip position (..., 3), tip rotation columns [x, y, z] (each (..., 3)), and per joint
        its position and world axis (lists of (..., 3)), for q (..., dof), numpy or torch."""
        xp = namespace(q)
        zero = q[..., 0:1] * 0.0
        one = zero + 1.0
        cols = [
            _cat(xp, [one, zero, zero]),
            _cat(xp, [zero, one, zero]),
            _cat(xp, [zero, zero, one]),
        ]
        pos = _cat(xp, [zero, zero, zero])
        joint_pos, joint_axis = [], []
        for i, (origin, prismatic) in enumerate(zip(self.origins, self.prismatic)):
            pos, cols = _apply_constant(pos, cols, origin)
            axis = cols[2]
            qi = q[..., i : i + 1]
            if prismatic:
                pos = pos + axis * qi
            else:
                c, s = xp.cos(qi), xp.sin(qi)
                x, y = cols[0], cols[1]
                cols = [x * c + y * s, y * c - x * s, axis]
            joint_pos.append(pos)
            joint_axis.append(axis)
        pos, cols = _apply_constant(pos, cols, self.tip)
        return pos, cols, joint_pos, joint_axis

    def fk_parts(self, q):
        """Tip position (..., 3) and rotation (..., 3, 3)."""
        pos, cols, _, _ = self.frames(q)
        return pos, stack(namespace(q), cols, axis=-1)

    def fk(self, q):
        """Tip pose (..., 4, 4), as `SerialChain.fk`."""
        xp = namespace(q)
        pos, rot = self.fk_parts(q)
        top = _cat(xp, [rot, pos[..., None]])
        bottom = _cat(xp, [pos * 0.0, pos[..., :1] * 0.0 + 1.0])[..., None, :]
        return _cat2(xp, top, bottom)

    def jacobian(self, q):
        """Geometric Jacobian (..., 6, dof), as `SerialChain.jacobian`."""
        xp = namespace(q)
        pos, _, joint_pos, joint_axis = self.frames(q)
        cols = []
        for i in range(self.dof):
            z = joint_axis[i]
            if self.prismatic[i]:
                cols.append(_cat(xp, [z, z * 0.0]))
            else:
                cols.append(_cat(xp, [_cross(xp, z, pos - joint_pos[i]), z]))
        return stack(xp, cols, axis=-1)


def _apply_constant(pos, cols, t: np.ndarray):
    """(R, p) · t for a constant 4×4 t, column by column, zero factors skipped."""
    new_cols = []
    for j in range(3):
        new_cols.append(_lincomb(cols, t[:3, j]))
    shift = _lincomb(cols, t[:3, 3])
    return (pos if shift is None else pos + shift), [
        c if c is not None else cols[0] * 0.0 for c in new_cols
    ]


def _lincomb(cols, coef):
    out = None
    for k in range(3):
        c = float(coef[k])
        if c == 0.0:
            continue
        term = cols[k] if c == 1.0 else (-cols[k] if c == -1.0 else cols[k] * c)
        out = term if out is None else out + term
    return out


def _cat2(xp, top, bottom):
    return np.concatenate([top, bottom], -2) if xp is np else xp.cat([top, bottom], dim=-2)


def bundled_chain(name: str) -> SerialChain:
    """`kuka_iiwa` or `franka_panda`, from PyBullet's data package."""
    if name not in BUNDLED:
        raise KeyError(f"unknown arm {name!r}; known: {sorted(BUNDLED)}")
    _path, tip = BUNDLED[name]
    return load_chain(bundled_urdf_path(name), tip, name)
