"""The array forms the compiled kernels take: a chain's z-form as arrays, a pose as 12 floats.

Separate from `ik_kernel` because more than the IK kernels use them: the collision checker packs
its chain with `chain_arrays`, and `SpatialIK` and the PINN's solver turn poses into the flat
layout (position, then the rotation row-major) at the Python boundary. Called from Python only
(`all_finite` is compiled, but no kernel compiles it in), so numba's cache of the kernels does not
depend on this file.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def chain_arrays(zchain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origins (n, 4, 4), prismatic (n,) bool, tip (4, 4)) of a `ZChain`."""
    return (
        np.ascontiguousarray(np.stack(zchain.origins), dtype=np.float64),
        np.array(zchain.prismatic, dtype=np.bool_),
        np.ascontiguousarray(zchain.tip, dtype=np.float64),
    )


FLAT_INDEX = np.array([3, 7, 11, 0, 1, 2, 4, 5, 6, 8, 9, 10])
"""Where a 4×4 pose's ravelled entries go in the kernels' flat layout (position, rotation rows)."""


@njit(cache=True)
def all_finite(values) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def checked_flat(target) -> tuple[np.ndarray, np.ndarray]:
    """(the 4×4 pose as float64, its flat form (12,)), ValueError naming `target` when it is not a
    4×4 pose of finite values. One pose's check and flattening in about a microsecond: numpy's
    `np.all(np.isfinite(·))` and the slice copies of `flat_targets` cost ~8 µs here, a third of a
    served solve."""
    t = np.asarray(target, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"target: expected a 4×4 pose, got shape {t.shape}")
    flat = t.ravel()[FLAT_INDEX]
    if not all_finite(flat):
        raise ValueError("target: pose holds non-finite values")
    return t, flat


def flat_targets(targets: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses as (N, 12): position, then the rotation row-major (the kernels' layout)."""
    t = np.asarray(targets, dtype=np.float64)
    out = np.empty((len(t), 12))
    out[:, :3] = t[:, :3, 3]
    out[:, 3:] = t[:, :3, :3].reshape(-1, 9)
    return out
