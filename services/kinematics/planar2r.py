"""The planar 2R arm: the paper's 2RP arm with its prismatic joint (perpendicular to the plane)
ignored. Joint 1 (θ1) at the base, joint 2 (θ2) at the elbow; links l1, l2 in metres; angles in
radians, counter-clockwise, θ2 relative to link 1. Arrays carry joints or points in the last axis.

Singular configurations: θ2 = 0 (full extension, r = l1 + l2) and θ2 = ±π (folded, r = |l1 − l2|),
where det J = l1·l2·sin θ2 vanishes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.kinematics._xp import clip, namespace, stack

TAU = 2.0 * math.pi


def wrap_angle(a):
    """Angles into [−π, π)."""
    xp = namespace(a)
    return xp.remainder(a + math.pi, TAU) - math.pi


@dataclass(frozen=True)
class Planar2R:
    l1: float = 0.5
    l2: float = 0.4
    joint_limits: tuple[tuple[float, float], tuple[float, float]] = field(
        default=((-math.pi, math.pi), (-math.pi, math.pi))
    )

    def __post_init__(self) -> None:
        if not (self.l1 > 0 and self.l2 > 0 and math.isfinite(self.l1) and math.isfinite(self.l2)):
            raise ValueError(f"link lengths must be positive and finite, got {self.l1}, {self.l2}")

    @property
    def link_lengths(self) -> tuple[float, float]:
        return (self.l1, self.l2)

    @property
    def r_min(self) -> float:
        return abs(self.l1 - self.l2)

    @property
    def r_max(self) -> float:
        return self.l1 + self.l2

    # ------------------------------------------------------------ forward kinematics (eq. 5)

    def fk(self, q):
        """End-effector position (..., 2) from joints (..., 2)."""
        xp = namespace(q)
        t1, t12 = q[..., 0], q[..., 0] + q[..., 1]
        return stack(
            xp,
            [
                self.l1 * xp.cos(t1) + self.l2 * xp.cos(t12),
                self.l1 * xp.sin(t1) + self.l2 * xp.sin(t12),
            ],
        )

    def elbow(self, q):
        """Elbow position (..., 2)."""
        xp = namespace(q)
        return stack(xp, [self.l1 * xp.cos(q[..., 0]), self.l1 * xp.sin(q[..., 0])])

    def orientation(self, q):
        """End-effector (and camera) heading θ1 + θ2."""
        return q[..., 0] + q[..., 1]

    def jacobian(self, q):
        """∂fk/∂q, shape (..., 2, 2)."""
        xp = namespace(q)
        t1, t12 = q[..., 0], q[..., 0] + q[..., 1]
        s1, c1, s12, c12 = xp.sin(t1), xp.cos(t1), xp.sin(t12), xp.cos(t12)
        row_x = stack(xp, [-self.l1 * s1 - self.l2 * s12, -self.l2 * s12])
        row_y = stack(xp, [self.l1 * c1 + self.l2 * c12, self.l2 * c12])
        return stack(xp, [row_x, row_y], axis=-2)

    # ------------------------------------------------------------ workspace

    def radius(self, p):
        xp = namespace(p)
        return xp.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)

    def reachable(self, p, tol: float = 1e-12):
        """|l1 − l2| ≤ r ≤ l1 + l2 (eq. 11)."""
        r = self.radius(p)
        return (r >= self.r_min - tol) & (r <= self.r_max + tol)

    def nearest_reachable(self, p):
        """The point of the workspace annulus nearest p (p itself when reachable).

        A target at the base with l1 ≠ l2 has every inner-boundary point at the same distance;
        the one on +x is answered.
        """
        xp = namespace(p)
        r = self.radius(p)
        r_clamped = clip(xp, r, self.r_min, self.r_max)
        safe = r > 1e-15
        ux = xp.where(safe, p[..., 0] / xp.where(safe, r, 1.0), 1.0)
        uy = xp.where(safe, p[..., 1] / xp.where(safe, r, 1.0), 0.0)
        return stack(xp, [ux * r_clamped, uy * r_clamped])

    # ------------------------------------------------------------ analytic IK (eq. 11–14)

    def ik_analytic(self, p, elbow: int = 1):
        """Joints reaching p, for the elbow branch sign(θ2) = `elbow` (+1 or −1).

        Out-of-reach targets answer the joints of the nearest reachable point; callers who must
        know use `reachable`. At the singular radii both branches coincide.
        """
        xp = namespace(p)
        p = self.nearest_reachable(p)
        r2 = p[..., 0] ** 2 + p[..., 1] ** 2
        cos_t2 = clip(xp, (r2 - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2), -1.0, 1.0)
        t2 = elbow * xp.arccos(cos_t2)
        t1 = xp.arctan2(p[..., 1], p[..., 0]) - xp.arctan2(
            self.l2 * xp.sin(t2), self.l1 + self.l2 * xp.cos(t2)
        )
        return stack(xp, [wrap_angle(t1), t2])

    def other_branch(self, q):
        """The other elbow solution reaching the same point: the mirror across the base–target line."""
        xp = namespace(q)
        t2 = q[..., 1]
        shift = 2.0 * xp.arctan2(self.l2 * xp.sin(t2), self.l1 + self.l2 * xp.cos(t2))
        return stack(xp, [wrap_angle(q[..., 0] + shift), wrap_angle(-t2)])

    # ------------------------------------------------------------ the end-effector camera (eq. 9–10)

    def camera_to_world(self, relative, q):
        """World (x, y) of a point seen at `relative` (x, y) in the camera frame at pose q.

        The camera sits at the end effector; its x axis points along link 2 (heading θ1 + θ2).
        """
        xp = namespace(relative, q)
        ee = self.fk(q)
        phi = self.orientation(q)
        c, s = xp.cos(phi), xp.sin(phi)
        x, y = relative[..., 0], relative[..., 1]
        return stack(xp, [ee[..., 0] + c * x - s * y, ee[..., 1] + s * x + c * y])

    def world_to_camera(self, world, q):
        """The inverse of `camera_to_world`."""
        xp = namespace(world, q)
        ee = self.fk(q)
        phi = self.orientation(q)
        c, s = xp.cos(phi), xp.sin(phi)
        dx, dy = world[..., 0] - ee[..., 0], world[..., 1] - ee[..., 1]
        return stack(xp, [c * dx + s * dy, -s * dx + c * dy])


# ---------------------------------------------------------------- iterative solvers (numpy)


def _solve2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched 2×2 solve a·x = b, a (..., 2, 2), b (..., 2), closed form (no LAPACK call per item)."""
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    x0 = (a[..., 1, 1] * b[..., 0] - a[..., 0, 1] * b[..., 1]) / det
    x1 = (-a[..., 1, 0] * b[..., 0] + a[..., 0, 0] * b[..., 1]) / det
    return np.stack([x0, x1], -1)


def dls_step(arm: Planar2R, q: np.ndarray, target: np.ndarray, damping: float = 1e-3) -> np.ndarray:
    """One damped-least-squares step Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e.

    λ grows as the arm nears a singular pose (Nakamura–Hanafusa): with w = |det J| and
    w0 = 5 % of the arm's best manipulability, λ² = damping² + λ_max² (1 − w/w0)² below w0. A small
    constant floor keeps J Jᵀ + λ² I invertible even at det J = 0, so steps stay finite.
    """
    j = arm.jacobian(q)
    e = target - arm.fk(q)
    w = np.abs(j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0])
    w0 = 0.05 * arm.l1 * arm.l2
    lam_max = 0.05 * (arm.l1 + arm.l2)
    lam2 = damping**2 + np.where(w < w0, lam_max**2 * (1.0 - w / w0) ** 2, 0.0)
    jjt = j @ np.swapaxes(j, -1, -2)
    jjt = jjt + lam2[..., None, None] * np.eye(2)
    y = _solve2(jjt, e)
    return np.einsum("...ji,...j->...i", j, y)


def pinv_step(arm: Planar2R, q: np.ndarray, target: np.ndarray) -> np.ndarray:
    """One Jacobian pseudo-inverse step Δθ = J⁺ Δx (paper eq. 4); unbounded near singularities."""
    j = arm.jacobian(q)
    e = target - arm.fk(q)
    return np.einsum("...ij,...j->...i", np.linalg.pinv(j), e)


@dataclass
class IterativeResult:
    q: np.ndarray
    iterations: np.ndarray
    error: np.ndarray
    converged: np.ndarray


def solve_iterative(
    arm: Planar2R,
    q0: np.ndarray,
    target: np.ndarray,
    method: str = "dls",
    tol: float = 1e-9,
    max_iter: int = 100,
    damping: float = 1e-3,
) -> IterativeResult:
    """Iterate `method` ("dls" or "pinv") from q0 until |fk(q) − target| ≤ tol, per item."""
    q = np.array(q0, dtype=float, copy=True)
    target = np.asarray(target, dtype=float)
    iterations = np.zeros(q.shape[:-1], dtype=int)
    err = np.linalg.norm(arm.fk(q) - target, axis=-1)
    active = err > tol
    for _ in range(max_iter):
        if not np.any(active):
            break
        qa, ta = q[active], target[active]
        step = dls_step(arm, qa, ta, damping) if method == "dls" else pinv_step(arm, qa, ta)
        q[active] = qa + step
        iterations[active] += 1
        err_a = np.linalg.norm(arm.fk(q[active]) - ta, axis=-1)
        err[active] = err_a
        idx = np.flatnonzero(active.ravel())
        still = np.zeros(active.size, dtype=bool)
        still[idx] = err_a.ravel() > tol
        active = still.reshape(active.shape) & np.isfinite(err)
    q = wrap_angle(q)
    return IterativeResult(q=q, iterations=iterations, error=err, converged=err <= tol)
