"""The joint controller: a PID on each joint (paper eq. 6) that outputs torque.

    τ = Kp·e + Ki·∫e dt + Kd·ė,   e = r − q

(or, for an arm whose joints are strongly coupled, τ = M(q)·(Kp·e + Ki·∫e dt + Kd·ė) with the
joint-space mass matrix M: see `JointPID.update`'s `inertia`).

It does not chase a new target with a step: a setpoint shaper moves the reference r toward the
target along a velocity- and acceleration-limited profile, and the PID tracks r (so ė = ṙ − q̇ is
known without differentiating a noisy signal). An optional feedforward (the world passes the arm's
inverse dynamics of the reference motion) supplies the torque the motion needs, so the PID only
corrects. Torque is clamped to the effort limit. Anti-windup: the integral grows only once the
reference has arrived and the error is small (it must not store the transient and release it as a
slow creep), never while the output is saturated (unless the error unwinds it), and is bounded to
a fraction of the effort limit. A joint already faster than its velocity limit gets no torque that
would speed it up further.

Targets are resolved wrap-aware against the joint limits: of the angles equivalent to the target
(target + 2πk), the one inside the limits nearest the current position is tracked; a target with
no equivalent inside the limits is clamped to the nearer limit.

Pure numpy: no PyBullet here, so the controller is tested on its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Feedforward = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
Inertia = Callable[[np.ndarray], np.ndarray]

TAU = 2.0 * math.pi
_LIMIT_EPS = 1e-9
CRUISE_FRACTION = 0.9
"""The reference's top speed, as a fraction of the velocity limit."""
DECELERATION_MARGIN = 0.9
"""The reference plans its stop with this fraction of the acceleration limit."""


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles into [−π, π)."""
    return np.remainder(a + math.pi, TAU) - math.pi


def resolve_target(
    target: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """Per joint: the equivalent of `target` (mod 2π) inside [lower, upper] nearest q, else the nearer limit."""
    target, q = np.asarray(target, float), np.asarray(q, float)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    nearest = q + wrap(target - q)
    out = np.empty_like(nearest)
    for j in range(nearest.size):
        span_turns = math.ceil((upper[j] - lower[j]) / TAU) + 1
        candidates = nearest[j] + TAU * np.arange(-span_turns, span_turns + 1)
        inside = candidates[
            (candidates >= lower[j] - _LIMIT_EPS) & (candidates <= upper[j] + _LIMIT_EPS)
        ]
        if inside.size:
            out[j] = np.clip(inside[np.argmin(np.abs(inside - q[j]))], lower[j], upper[j])
        else:
            to_lower = abs(wrap(np.array(target[j] - lower[j])))
            to_upper = abs(wrap(np.array(target[j] - upper[j])))
            out[j] = lower[j] if to_lower <= to_upper else upper[j]
    return out


@dataclass(frozen=True)
class PIDGains:
    """Per-joint gains and limits (SI: N·m/rad, N·m/(rad·s), N·m·s/rad, rad/s, rad/s², N·m)."""

    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]
    max_velocity: tuple[float, ...]
    max_acceleration: tuple[float, ...]
    max_effort: tuple[float, ...]
    integral_effort_fraction: float = 0.3
    """The integral term never exceeds this fraction of the effort limit (anti-windup bound)."""
    integral_zone: float = 0.01
    """The integral grows only while |e| is below this (rad): it removes a residual offset, and
    must not store the transient overshoot, which it would then release as a slow creep."""

    def __post_init__(self) -> None:
        n = len(self.kp)
        for name in ("ki", "kd", "max_velocity", "max_acceleration", "max_effort"):
            values = getattr(self, name)
            if len(values) != n:
                raise ValueError(f"{name} has {len(values)} values, kp has {n}")
        for name in ("kp", "ki", "kd"):
            if any(not (math.isfinite(v) and v >= 0) for v in getattr(self, name)):
                raise ValueError(f"{name} must be finite and ≥ 0")
        for name in ("max_velocity", "max_acceleration", "max_effort"):
            if any(not (math.isfinite(v) and v > 0) for v in getattr(self, name)):
                raise ValueError(f"{name} must be finite and > 0")

    @property
    def n_joints(self) -> int:
        return len(self.kp)


class SetpointShaper:
    """Moves a reference toward its goal with |ṙ| ≤ v_max and |r̈| ≤ a_max, stopping at the goal."""

    def __init__(self, max_velocity: np.ndarray, max_acceleration: np.ndarray) -> None:
        self.v_max = np.asarray(max_velocity, float)
        self.a_max = np.asarray(max_acceleration, float)
        self.r = np.zeros_like(self.v_max)
        self.r_dot = np.zeros_like(self.v_max)
        self.r_ddot = np.zeros_like(self.v_max)

    def reset(self, r: np.ndarray) -> None:
        self.r = np.array(r, float)
        self.r_dot = np.zeros_like(self.r)
        self.r_ddot = np.zeros_like(self.r)

    def update(self, goal: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        # Per joint in plain floats: numpy's per-call overhead on 2-element arrays cost more than
        # the physics step itself.
        r, r_dot, r_ddot = [], [], []
        for j in range(self.r.size):
            g, rj, vj = float(goal[j]), float(self.r[j]), float(self.r_dot[j])
            v_max, a_max = float(self.v_max[j]), float(self.a_max[j])
            d = g - rj
            # The fastest speed from which the reference can still stop at the goal, slowing by
            # a·dt per step (the discrete form of √(2·a·d), which would arrive too fast and
            # leave the PID a velocity step); planned with a margin below a_max so that the
            # acceleration clip below does not bind.
            step = DECELERATION_MARGIN * a_max * dt
            v_stop = step * (math.sqrt(0.25 + 2.0 * abs(d) / (step * dt)) - 0.5)
            v_wanted = math.copysign(min(v_max, v_stop), d) if d != 0.0 else 0.0
            dv = min(max(v_wanted - vj, -a_max * dt), a_max * dt)
            v_next = vj + dv
            r_next = rj + v_next * dt
            if abs(d) < 1e-12 or (g - r_next) * d <= 0.0:  # arrived (or would pass the goal)
                r_next, v_next = g, 0.0
            r.append(r_next)
            r_dot.append(v_next)
            r_ddot.append((v_next - vj) / dt)
        self.r, self.r_dot, self.r_ddot = np.array(r), np.array(r_dot), np.array(r_ddot)
        return self.r, self.r_dot


class JointPID:
    """Tracks the last target; `update(q, q_dot, dt)` answers the joint torques to apply."""

    def __init__(self, gains: PIDGains, lower: np.ndarray, upper: np.ndarray) -> None:
        self.gains = gains
        self.max_velocity = np.asarray(gains.max_velocity, float)
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        # The reference cruises a little below the velocity limit: the joint lags and then
        # catches up with the reference, briefly faster than it.
        self.shaper = SetpointShaper(CRUISE_FRACTION * self.max_velocity, gains.max_acceleration)
        self.integral = np.zeros(gains.n_joints)
        self.target = np.zeros(gains.n_joints)
        self.last_effort = np.zeros(gains.n_joints)

    def reset(self, q: np.ndarray) -> None:
        """Hold q: the target and the reference at q, no motion, no integral."""
        q = np.asarray(q, float)
        self.target = np.clip(q, self.lower, self.upper)
        self.shaper.reset(self.target)
        self.integral = np.zeros_like(self.integral)

    def set_target(self, target: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Track `target` from the current position q; answers the resolved (in-limits) target."""
        self.target = resolve_target(target, q, self.lower, self.upper)
        return self.target

    def update(
        self,
        q: np.ndarray,
        q_dot: np.ndarray,
        dt: float,
        feedforward: Feedforward | None = None,
        inertia: Inertia | None = None,
    ) -> np.ndarray:
        """Torques for this step; `feedforward(r, ṙ, r̈)`, when given, adds the torque the
        reference motion needs by the arm's model (inverse dynamics), so the PID only corrects.

        `inertia(q)`, when given, is the arm's joint-space mass matrix at q: the PID's output is
        then a joint acceleration, turned into torques by it (computed-torque control), and the
        gains are per unit of inertia (1/s², 1/s³, 1/s). Every joint then responds alike whatever
        its coupling with the others: per-joint torque gains on a 7-joint arm excite the nearly
        massless relative motion of two joints whose axes line up (the iiwa's 1 and 3 at q2 = 0),
        which an explicit step of a few ms cannot damp."""
        r, r_dot = self.shaper.update(self.target, dt)
        ff = (
            feedforward(r, r_dot, self.shaper.r_ddot)
            if feedforward is not None
            else np.zeros_like(r)
        )
        g = self.gains
        n = r.size
        e = [float(r[j]) - float(q[j]) for j in range(n)]
        e_dot = [float(r_dot[j]) - float(q_dot[j]) for j in range(n)]
        weight = None if inertia is None else np.asarray(inertia(q), dtype=float)

        def output(integral: list[float]) -> list[float]:
            pid = [g.kp[j] * e[j] + g.ki[j] * integral[j] + g.kd[j] * e_dot[j] for j in range(n)]
            if weight is not None:
                pid = (weight @ np.array(pid)).tolist()
            return [float(ff[j]) + pid[j] for j in range(n)]

        previous = [float(v) for v in self.integral]
        unsaturated = output(previous)
        integral = []
        for j in range(n):
            ki, limit = g.ki[j], g.max_effort[j]
            i = previous[j]
            saturated = abs(unsaturated[j]) >= limit
            # Anti-windup: integrate only once the reference has arrived and the error is small
            # (the lag while it moves is the PD's job and would wind the integral up), and only
            # while the output has room or the error pulls it back out of saturation.
            settling = r_dot[j] == 0.0 and abs(e[j]) < g.integral_zone
            if settling and (not saturated or e[j] * unsaturated[j] < 0.0):
                i += e[j] * dt
            if ki > 0:
                # the integral term's torque is bounded; weighted, by the joint's own inertia
                scale = 1.0 if weight is None else float(weight[j, j])
                bound = g.integral_effort_fraction * limit / (ki * scale)
                i = min(max(i, -bound), bound)
            else:
                i = 0.0
            integral.append(i)
        effort = []
        for j, u in enumerate(output(integral)):
            v = float(q_dot[j])
            if abs(v) > g.max_velocity[j] and u * v > 0.0:
                u = 0.0  # already too fast: no torque that would speed the joint up further
            limit = g.max_effort[j]
            effort.append(min(max(u, -limit), limit))
        self.integral = np.array(integral)
        self.last_effort = np.array(effort)
        return self.last_effort
