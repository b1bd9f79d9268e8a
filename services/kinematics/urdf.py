"""Serial chains read from URDF: forward kinematics, geometric Jacobian and joint limits.

The same functions run on numpy arrays and on torch tensors (batched, differentiable), as in
`planar2r`. Only the chain from the root link to the chosen tip link is kept; fixed joints on it
are folded into the following joint's origin. Poses are 4×4 homogeneous matrices (metres).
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
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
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
    tree = ET.parse(str(urdf))
    robot = tree.getroot()
    by_child: dict[str, ET.Element] = {}
    children: set[str] = set()
    links = {link.get("name") for link in robot.findall("link")}
    for joint in robot.findall("joint"):
        child = joint.find("child").get("link")
        by_child[child] = joint
        children.add(child)
    if tip not in links:
        raise ValueError(f"link {tip!r} is not in {urdf}")
    path = []
    link = tip
    while link in by_child:
        joint = by_child[link]
        path.append(joint)
        link = joint.find("parent").get("link")
    root = link
    path.reverse()

    joints: list[Joint] = []
    pending = np.eye(4)  # fixed transforms accumulated since the last moving joint
    for element in path:
        origin = element.find("origin")
        t = transform(
            _floats(origin.get("xyz") if origin is not None else None),
            _floats(origin.get("rpy") if origin is not None else None),
        )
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
        lower = float(limit.get("lower", -math.pi)) if limit is not None and kind != "continuous" else -math.pi
        upper = float(limit.get("upper", math.pi)) if limit is not None and kind != "continuous" else math.pi
        joints.append(
            Joint(
                name=element.get("name"),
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
    return SerialChain(name=name or Path(urdf).stem, root=root, tip=tip, joints=tuple(joints), tip_offset=pending)


def bundled_chain(name: str) -> SerialChain:
    """`kuka_iiwa` or `franka_panda`, from PyBullet's data package."""
    if name not in BUNDLED:
        raise KeyError(f"unknown arm {name!r}; known: {sorted(BUNDLED)}")
    path, tip = BUNDLED[name]
    return load_chain(bundled_urdf_path(name), tip, name)
