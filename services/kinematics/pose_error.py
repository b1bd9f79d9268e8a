"""Pose error of spatial chains: position difference and the rotation vector (log map of SO(3)).

numpy only. The orientation error is the rotation vector (axis · angle) of R* Rᵀ, so its norm is
the angle between the two orientations in radians and it matches the angular rows of the
geometric Jacobian (world frame).
"""

from __future__ import annotations

import math

import numpy as np


def rotation_log(rot) -> np.ndarray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3): axis · angle, angle in [0, π]."""
    r = np.asarray(rot, dtype=float)
    v = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    cos_t = np.clip((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    sin_t = 0.5 * np.linalg.norm(v, axis=-1)
    theta = np.arctan2(sin_t, cos_t)
    with np.errstate(divide="ignore", invalid="ignore"):
        # θ / (2 sin θ), with its series near 0 (where both vanish)
        k = np.where(theta < 1e-6, 0.5 + theta * theta / 12.0, theta / (2.0 * sin_t))
    out = k[..., None] * v
    near_pi = theta > math.pi - 1e-4
    if np.any(near_pi):
        out[near_pi] = _log_near_pi(r[near_pi], theta[near_pi], v[near_pi])
    return out


def _log_near_pi(r: np.ndarray, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Near θ = π the antisymmetric part vanishes; the axis comes from the symmetric part
    (R + Rᵀ)/2 − cos θ·I = (1 − cos θ)·a aᵀ, its sign from the antisymmetric part."""
    cos_t = np.cos(theta)
    sym = 0.5 * (r + np.swapaxes(r, -1, -2)) - cos_t[:, None, None] * np.eye(3)
    col = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
    a = sym[np.arange(len(r)), :, col]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    sign = np.where(np.einsum("ni,ni->n", a, v) < 0, -1.0, 1.0)
    return (sign * theta)[:, None] * a


def pose_error(target, current) -> np.ndarray:
    """(..., 6): position error p* − p (m) and rotation vector of R* Rᵀ (rad), world frame.

    `target` and `current` are homogeneous poses (..., 4, 4); they broadcast."""
    t = np.asarray(target, dtype=float)
    c = np.asarray(current, dtype=float)
    dp = t[..., :3, 3] - c[..., :3, 3]
    return np.concatenate(
        [dp, rotation_log(t[..., :3, :3] @ np.swapaxes(c[..., :3, :3], -1, -2))], -1
    )


def pose_error_norms(target, current) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and orientation error (rad, the angle between the orientations)."""
    e = pose_error(target, current)
    return np.linalg.norm(e[..., :3], axis=-1), np.linalg.norm(e[..., 3:], axis=-1)


def _rotvec_scalar(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    """`rotation_log` of one matrix given row-major, as a 3-tuple (the single-pose path)."""
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01
    sin_t = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_t = 0.5 * (r00 + r11 + r22 - 1.0)
    theta = math.atan2(sin_t, cos_t)
    if theta < 1e-6:
        k = 0.5 + theta * theta / 12.0
    elif theta < math.pi - 1e-4:
        k = theta / (2.0 * sin_t)
    else:
        w = _log_near_pi(
            np.array([[[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]]),
            np.array([theta]),
            np.array([[vx, vy, vz]]),
        )[0]
        return float(w[0]), float(w[1]), float(w[2])
    return k * vx, k * vy, k * vz


def pose_flat(target: np.ndarray) -> tuple:
    """(px, py, pz, r00, r01, …, r22): a 4×4 pose as the single-pose path's float tuple."""
    return (*target[:3, 3].tolist(), *target[:3, :3].ravel().tolist())


def _pose_of(flat12) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = flat12[:3]
    out[:3, :3] = np.reshape(flat12[3:], (3, 3))
    return out


def as_pose(target) -> np.ndarray:
    t = np.asarray(target, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f"target: expected a 4×4 pose, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("target: pose holds non-finite values")
    return t
