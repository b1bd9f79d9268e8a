"""The spatial arms a process knows, each by its key: the chain, where the camera sits on the tool,
and the URDF it came from (pure: numpy, no transport, no simulation).

The arms PyBullet ships (`kuka_iiwa`, `franka_panda`) are known by name in every process. An arm
from a user's URDF becomes known when it is registered: sim_robot registers the file it loads
(`register_urdf`), every other process the robot description it gets from the bus
(`register_description`). So the `arm` of an image header, a detection or a model names the same
chain and camera everywhere, and the compute host of a two-host set-up needs no copy of the file.

A URDF arm's key is `urdf-` and 12 hex digits of a sha256 over the URDF text, the tip link and the
camera mount: robots that differ in any of them are different arms, and the same file loaded on
two hosts is the same arm.
"""

from __future__ import annotations

import hashlib
import math
import re
import threading
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from services.kinematics.urdf import BUNDLED, SerialChain, bundled_chain, bundled_urdf_path

URDF_KEY = re.compile(r"^urdf-[0-9a-f]{12}$")

PLANAR = "planar2r"
"""The paper's planar 2R arm: a model family of its own (two link lengths, not a chain)."""


def camera_mount(offset: float, roll: float) -> np.ndarray:
    """The camera frame in the tip frame (4×4): on the tool axis (tip z) `offset` beyond the tip,
    looking along it (camera z = −tip z), its x axis the tip's x turned by `roll` about that axis."""
    if not (math.isfinite(offset) and math.isfinite(roll)):
        raise ValueError(f"camera mount: offset {offset!r} m and roll {roll!r} rad must be finite")
    c, s = math.cos(roll), math.sin(roll)
    if abs(c) < 1e-15 or abs(s) < 1e-15:  # cos π = −1 exactly, not −1 + 1e-16 noise
        c, s = round(c), round(s)
    t = np.eye(4)
    # columns: camera x = (c, s, 0), camera y = z × x = (s, −c, 0), camera z = −tip z
    t[:3, :3] = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
    t[2, 3] = offset
    return t


@dataclass(frozen=True)
class ArmModel:
    """One spatial arm: what the loop, pinn and the console need of it."""

    key: str
    chain: SerialChain
    camera_in_tip: np.ndarray
    """4×4 pose of the camera frame in the tip link's frame."""
    urdf: str = ""
    """A URDF arm's text (after xacro); empty for a bundled arm, whose file every process has."""
    base_dir: Path | None = None
    """Where the URDF's relative paths resolve (sim_robot's file); None for one from the bus."""
    passive: tuple = ()
    """A URDF arm's movable joints off the chain (`urdf_arm.PassiveJoint`: fingers, mimics)."""

    @cached_property
    def tip_in_camera(self) -> np.ndarray:
        return np.linalg.inv(self.camera_in_tip)

    @property
    def bundled(self) -> bool:
        return self.key in BUNDLED


def urdf_key(urdf: str, tip: str, camera_in_tip: np.ndarray) -> str:
    """The key of a URDF arm: its text, its tip and its camera mount (rounded to 1e-9)."""
    h = hashlib.sha256()
    h.update(urdf.encode())
    h.update(b"\0" + tip.encode() + b"\0")
    h.update(np.round(np.asarray(camera_in_tip, dtype=float), 9).tobytes())
    return "urdf-" + h.hexdigest()[:12]


class ArmNotDescribed(LookupError, ValueError):
    """A URDF arm's key that this process has no description of yet: the robot is known, its
    arm not (a LookupError: the loop waits for the description; a ValueError for callers that
    only check input)."""


_known: dict[str, ArmModel] = {}
_lock = threading.Lock()


def _bundled(name: str) -> ArmModel:
    """A bundled arm, its camera mounted as any URDF arm's is by default (`tool_extent`)."""
    from services.kinematics.tool_extent import camera_offset

    path = bundled_urdf_path(name)
    offset = camera_offset(path.read_text(), BUNDLED[name][1], path.parent)
    return ArmModel(name, bundled_chain(name), camera_mount(offset, 0.0))


def is_planar(key: str) -> bool:
    """True for the paper's planar 2R arm, the one arm that is not a chain (`PLANAR`)."""
    return key == PLANAR


def is_spatial(key: str) -> bool:
    """True for a bundled spatial arm's name or any URDF arm's key (registered here or not)."""
    return key in BUNDLED or bool(URDF_KEY.match(key))


def get(key: str) -> ArmModel:
    """The arm `key` names; ValueError (naming `arm`) for a name no process knows or a URDF arm
    not registered in this one yet (its description has not come)."""
    with _lock:
        model = _known.get(key)
        if model is None and key in BUNDLED:
            model = _known[key] = _bundled(key)
    if model is not None:
        return model
    if URDF_KEY.match(key):
        raise ArmNotDescribed(f"arm: {key} is a URDF arm this process has not been described yet")
    raise ValueError(
        f"arm: unknown {key!r}; known: {', '.join(sorted(BUNDLED))} or a URDF arm's urdf-<hex> key"
    )


def register(model: ArmModel) -> ArmModel:
    """Make `model` known by its key (the first registration of a key stays: same key, same arm)."""
    with _lock:
        return _known.setdefault(model.key, model)


def register_urdf(
    urdf: str,
    tip: str | None = None,
    *,
    base_dir: Path | None = None,
    camera_offset_m: float | None = None,
    camera_roll_rad: float = 0.0,
) -> ArmModel:
    """Parse a URDF's text (`services.kinematics.urdf_arm`, UrdfError naming what is wrong) and
    make it known with the camera mounted on its tip: `camera_offset_m` beyond the tip frame,
    by default just beyond everything the tip carries (`tool_extent.camera_offset`)."""
    from services.kinematics.tool_extent import camera_offset
    from services.kinematics.urdf_arm import parse_urdf_arm

    arm = parse_urdf_arm(urdf, tip, base_dir=base_dir)
    if camera_offset_m is None:
        camera_offset_m = camera_offset(urdf, arm.chain.tip, base_dir)
    mount = camera_mount(camera_offset_m, camera_roll_rad)
    key = urdf_key(urdf, arm.chain.tip, mount)
    with _lock:
        known = _known.get(key)
    if known is not None:
        return known
    return register(ArmModel(key, arm.chain, mount, urdf, base_dir, arm.passive))


def register_described(key: str, urdf: str, tip: str, camera_in_tip) -> ArmModel:
    """A URDF arm as a robot description carries it: registered, and checked to be the arm its
    key names (ValueError otherwise: the description was altered or made by another version)."""
    if key in BUNDLED:
        return get(key)
    mount = np.asarray(camera_in_tip, dtype=float)
    if mount.shape != (4, 4) or not np.all(np.isfinite(mount)):
        raise ValueError(f"camera_in_tip: expected a finite 4×4 matrix, got shape {mount.shape}")
    # Checked before the registry is asked: an altered description is refused whether or not
    # this process knows the arm its key names already.
    if urdf_key(urdf, tip, mount) != key:
        raise ValueError(
            f"arm: {key} is not the key of the URDF, tip and camera mount described with it"
        )
    with _lock:
        known = _known.get(key)
    if known is not None:
        return known
    from services.kinematics.urdf_arm import parse_urdf_arm

    arm = parse_urdf_arm(urdf, tip)
    return register(ArmModel(key, arm.chain, mount, urdf, passive=arm.passive))
