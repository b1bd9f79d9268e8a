"""Inverse kinematics of a spatial serial chain: damped least squares within joint limits.

Two paths over the same algorithm, both numpy/`math` only (no torch, no transport):

- `SpatialIK.solve` — one pose. The per-call overhead of numpy on 6×7 arrays would dominate, so
  the chain's forward kinematics, geometric Jacobian and the 6×6 damped normal-equation solve are
  generated once per chain as straight-line Python over floats (`_compile`): constant transforms
  folded in, zero and unit factors dropped, no loops and no arrays inside an iteration.
- `SpatialIK.solve_batch` — many poses at once, vectorised numpy over the poses still unsolved
  (an active set that shrinks as poses converge).

The step is Levenberg–Marquardt on the pose error e = (p* − p, log(R* Rᵀ)) in the world frame:
dq = Jᵀ (J Jᵀ + λ I)⁻¹ e. λ shrinks after a step that lowers |e|² and grows (the step is retried)
after one that does not. Joint limits by projection: the joints a step would push past a limit
are moved to the limit, and the others solved again, without those columns, for the error that
leaves (repeated while that pushes further joints out). Measured on 3000 iiwa poses, the first
attempt from the mid-limit pose solved 72 % when such joints were instead frozen where they were
(columns dropped, then clamped) and 96 % with the projection. Steps are capped at `max_step`.
An attempt stalls when |e|² has not halved over `stall_window` evaluations (or λ passes
`damping_max`); the first stall resets λ and goes on, the second ends the attempt, as do the
tolerance and `max_iterations`. Restarts come from further seeds, then uniformly random
configurations within the limits.

Orientation error is the rotation vector (axis · angle, the log map of SO(3)) of R* Rᵀ, so its
norm is the angle between the two orientations in radians, and it matches the angular rows of
the geometric Jacobian. Position-only solving drops the three angular rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from services.kinematics import dls_numpy, ik_kernel
from services.kinematics.dls_numpy import spd_solve  # noqa: F401 - re-exported
from services.kinematics.ik_codegen import compile_chain
from services.kinematics.pose_error import (  # noqa: F401 - re-exported: callers import them from here
    _log_near_pi,
    _pose_of,
    _rotvec_scalar,
    as_pose,
    pose_error,
    pose_error_norms,
    pose_flat,
    rotation_log,
)
from services.kinematics.seed_library import SeedLibrary  # noqa: F401 - re-exported
from services.kinematics.urdf import SerialChain, ZChain

# ---------------------------------------------------------------------------- results and options


@dataclass(frozen=True)
class DLSOptions:
    tol_position: float = 1e-5  # m
    tol_orientation: float = 1e-5  # rad
    position_only: bool = False
    # The aim: the position and the tool's z axis along the target's, the rotation about that
    # axis free (5 constraints: what a 5-joint arm can meet, e.g. a tool camera looking straight
    # down at a point). Needs the compiled kernel; overrides position_only's three rows.
    aim: bool = False
    max_iterations: int = 40  # Jacobian evaluations per attempt
    damping: float = 1e-2  # initial λ (added to the diagonal of J Jᵀ, m² / rad²)
    damping_min: float = 1e-12
    damping_max: float = 1e2  # past this the attempt has stalled
    damping_up: float = 5.0
    damping_down: float = 0.1
    # An attempt whose squared error has not fallen below stall_ratio × what it was stall_window
    # Jacobian evaluations ago has settled in a local minimum (typically against a joint limit):
    # a restart from another seed is cheaper than crawling on.
    stall_window: int = 8
    stall_ratio: float = 0.5
    # On the first such stall (or λ past damping_max) λ is reset to `damping` and the attempt goes
    # on from where it is: a λ grown large while crawling along a limit is often all that holds it.
    stall_resets: int = 1
    max_step: float = 1.0  # rad (m for prismatic joints): longer steps are scaled down to this

    def __post_init__(self) -> None:
        for name in ("tol_position", "tol_orientation", "damping", "damping_min", "damping_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be ≥ 1, got {self.max_iterations!r}")
        if not (self.damping_up > 1 and 0 < self.damping_down < 1):
            raise ValueError("damping_up must be > 1 and damping_down in (0, 1)")


@dataclass
class IKSolution:
    q: np.ndarray  # (dof,), within the joint limits
    ok: bool  # errors within tolerance
    position_error: float  # m
    orientation_error: float  # rad, measured (also when solving for position only)
    iterations: int  # Jacobian evaluations over all attempts
    attempts: int  # seeds and restarts tried


@dataclass
class BatchIKSolution:
    q: np.ndarray  # (N, dof)
    ok: np.ndarray  # (N,) bool
    position_error: np.ndarray  # (N,)
    orientation_error: np.ndarray  # (N,)
    attempts: np.ndarray  # (N,) int
    iterations: int = 0  # batched Jacobian evaluations (over the active set)
    stats: dict = field(default_factory=dict)

    @property
    def solve_rate(self) -> float:
        return float(np.mean(self.ok)) if len(self.ok) else 0.0


def _aim_error(t12: np.ndarray, p12: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((N, 5) aim errors as `ik_kernel.pose_err_ws` makes them (rows = 5), (N,) the angle (rad)
    between the tool's z axis and the target's), poses in the kernels' flat form."""
    z, zs = p12[:, [5, 8, 11]], t12[:, [5, 8, 11]]
    w = np.cross(z, zs)
    sin_t = np.linalg.norm(w, axis=1)
    theta = np.arctan2(sin_t, np.einsum("ni,ni->n", z, zs))
    k = np.where(sin_t > 1e-12, theta / np.maximum(sin_t, 1e-300), 1.0)
    out = np.empty((len(t12), 5))
    out[:, :3] = t12[:, :3] - p12[:, :3]
    out[:, 3] = k * np.einsum("ni,ni->n", t12[:, [3, 6, 9]], w)
    out[:, 4] = k * np.einsum("ni,ni->n", t12[:, [4, 7, 10]], w)
    return out, theta


RESTARTS = 128
"""Random restarts of one pose after its seeds, as many as a batch's (`solve_batch`): paid only
by a pose the seeds miss. A random six-joint chain's 10,000 poses from the mid-limit seed: 31
unsolved with 48, 3 with 128 (8 ms each), 2 with 256 (16 ms)."""


class SpatialIK:
    """Damped least squares IK for one `SerialChain`, within its joint limits."""

    def __init__(self, chain: SerialChain, options: DLSOptions | None = None) -> None:
        self.chain = chain
        self.options = options or DLSOptions()
        self.dof = chain.dof
        self.lower = chain.lower.astype(float)
        self.upper = chain.upper.astype(float)
        self.zchain = ZChain.of(chain)
        self.rows = 5 if self.options.aim else 3 if self.options.position_only else 6
        if self.options.aim and not ik_kernel.AVAILABLE:
            raise ValueError("aim: solving for an aim needs the compiled kernel (numba)")
        self._fk, self._fk_jac, self._solve, self._advance = compile_chain(
            self.zchain,
            6 if self.rows == 5 else self.rows,  # the aim's generated code serves fk only
            [float(v) for v in self.lower],
            [float(v) for v in self.upper],
            self.options.max_step,
        )
        self._lo = [float(v) for v in self.lower]
        self._hi = [float(v) for v in self.upper]
        # The compiled attempt (`ik_kernel`), when numba imports: same algorithm, ~10× faster.
        self.compiled = ik_kernel.AVAILABLE
        self._arrays = ik_kernel.chain_arrays(self.zchain)
        self._kopt: dict = {}
        self.projections = 3  # passes of the limit projection per step
        # The batch's later rounds hold the hard poses, whose attempts mostly fail: there an
        # attempt is cut shorter (a batched iteration waits for its slowest row) and more random
        # restarts run instead (Panda, 10,000 poses: 0.55 → 0.40 s at the same solve rate).
        self.restart_options = replace(
            self.options, max_iterations=min(self.options.max_iterations, 15), stall_resets=0
        )
        # ... and its first round stops crawling attempts sooner too (Panda, 10,000 poses: 25 → 15
        # iterations 0.199 → 0.182 s, 91.8 → 91.0 % solved by the first seed, all solved in the end)
        self.first_batch_options = replace(
            self.options, max_iterations=min(self.options.max_iterations, 15)
        )
        self.batch_projections = 1  # one pass: further passes cost more rows of work than they save
        # numba threads for a batch's attempts (1: the caller's thread only; the pinn service
        # keeps 1, its CPU is shared with the loop's services)
        self.batch_threads = 1

    # ------------------------------------------------------------ forward kinematics

    def fk(self, q) -> np.ndarray:
        """Tip pose (4, 4) of one configuration (the generated code; agrees with `chain.fk`)."""
        v = self._fk(*(float(x) for x in q))
        out = np.eye(4)
        out[:3, 3] = v[:3]
        out[:3, :3] = np.reshape(v[3:], (3, 3))
        return out

    def fk_batch(self, q) -> np.ndarray:
        """Tip poses (N, 4, 4) of configurations (N, dof), vectorised."""
        return self._batch_fk_jac(np.asarray(q, dtype=float), jacobian=False)[0]

    def clamp(self, q) -> np.ndarray:
        return np.clip(np.asarray(q, dtype=float), self.lower, self.upper)

    def random_configurations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower, self.upper, (n, self.dof))

    # ------------------------------------------------------------ one pose

    def _error(self, target_flat, pose):
        px, py, pz, r00, r01, r02, r10, r11, r12, r20, r21, r22 = pose
        tx, ty, tz, a00, a01, a02, a10, a11, a12, a20, a21, a22 = target_flat
        ex, ey, ez = tx - px, ty - py, tz - pz
        if self.rows == 3:
            return (ex, ey, ez), math.sqrt(ex * ex + ey * ey + ez * ez), 0.0
        if self.rows == 5:  # as `ik_kernel.pose_err_ws`
            e, theta = _aim_error(
                np.array([target_flat], dtype=float), np.array([pose], dtype=float)
            )
            return tuple(e[0]), math.sqrt(ex * ex + ey * ey + ez * ez), float(theta[0])
        # R* Rᵀ, row-major
        wx, wy, wz = _rotvec_scalar(
            a00 * r00 + a01 * r01 + a02 * r02, a00 * r10 + a01 * r11 + a02 * r12, a00 * r20 + a01 * r21 + a02 * r22,
            a10 * r00 + a11 * r01 + a12 * r02, a10 * r10 + a11 * r11 + a12 * r12, a10 * r20 + a11 * r21 + a12 * r22,
            a20 * r00 + a21 * r01 + a22 * r02, a20 * r10 + a21 * r11 + a22 * r12, a20 * r20 + a21 * r21 + a22 * r22,
        )  # fmt: skip
        return (
            (ex, ey, ez, wx, wy, wz),
            math.sqrt(ex * ex + ey * ey + ez * ez),
            math.sqrt(wx * wx + wy * wy + wz * wz),
        )

    def _refine_python_reference(self, target_flat, q0):
        """The generated-Python attempt, whatever `compiled` says (the kernels' reference)."""
        return dls_numpy.refine_python(self, target_flat, q0)

    def _kernel_options(self, opt: DLSOptions, projections: int) -> np.ndarray:
        key = (opt, projections)
        vec = self._kopt.get(key)
        if vec is None:
            vec = self._kopt[key] = ik_kernel.option_vector(opt, projections)
        return vec

    def _refine(self, target_flat, q0):
        """One LM attempt from q0 (a list, clamped here): (q, ok, pos_err, rot_err, iterations)."""
        if self.compiled:
            q = np.empty(self.dof)
            o, p, t = self._arrays
            ok, ep, er, it = ik_kernel.refine(
                o, p, t, self.lower, self.upper, np.asarray(target_flat, dtype=float),
                np.asarray(q0, dtype=float), self._kernel_options(self.options, self.projections),
                self.rows, q,
            )  # fmt: skip
            return q, ok, ep, er, it
        return dls_numpy.refine_python(self, target_flat, q0)

    def first_converged(self, target12: np.ndarray, seeds: np.ndarray) -> IKSolution:
        """Attempts (compiled) from `seeds` (K, dof) in order until one converges, for a target in
        `ik_kernel.flat_targets` form; the lowest-error attempt with `ok` False if none does."""
        q = np.empty(self.dof)
        o, p, t = self._arrays
        attempts, ok, ep, er, it = ik_kernel.first_converged(
            o, p, t, self.lower, self.upper, target12, np.ascontiguousarray(seeds, dtype=float),
            self._kernel_options(self.options, self.projections), self.rows, q,
        )  # fmt: skip
        if self.rows == 3:
            er = self._orientation_error(_pose_of(target12), q)
        return IKSolution(q, bool(ok), ep, er, it, attempts)

    def seed_cost(self, target, q) -> float:
        """|e|² of the pose error at q (clamped), the quantity the steps lower (m² + rad²)."""
        target = as_pose(target)
        return self.flat_cost(
            pose_flat(target),
            [min(max(float(v), lo), hi) for v, lo, hi in zip(q, self._lo, self._hi)],
        )

    def refine(self, target, q0) -> IKSolution:
        """One attempt from `q0` (clamped into the limits first)."""
        target = as_pose(target)
        q, ok, ep, er, it = self._refine(pose_flat(target), [float(v) for v in q0])
        return IKSolution(
            np.array(q), ok, ep, self._orientation_error(target, q) if self.rows == 3 else er, it, 1
        )

    def _orientation_error(self, target, q) -> float:
        """The orientation error at q (within the limits), also where only the position is
        solved for (reported): compiled, ~1 µs, where the generated FK and numpy's log map took
        ~40 µs, most of a position-only solve."""
        if self.compiled:
            o, p, t = self._arrays
            t12 = ik_kernel.checked_flat(target)[1]
            return float(
                ik_kernel.errors_at(
                    o, p, t, self.lower, self.upper, t12, np.asarray(q, dtype=float), 6
                )[2]
            )
        return float(pose_error_norms(target, self.fk(q))[1])

    def solve(
        self,
        target,
        seeds=(),
        q_current=None,
        *,
        restarts: int = RESTARTS,
        solutions: int = 1,
        rng: np.random.Generator | None = None,
    ) -> IKSolution:
        """Joints reaching `target` (4×4): attempts from each of `seeds` in order, then up to
        `restarts` uniformly random configurations within the limits.

        Stops at the first `solutions` converged attempts and returns the one nearest (Euclidean,
        rad) to `q_current` (the first converged one when `q_current` is None). When none
        converges, the attempt with the lowest error is returned with `ok` False."""
        target, flat = ik_kernel.checked_flat(target)
        return self.solve_checked(
            target,
            flat if self.compiled else pose_flat(target),
            seeds,
            q_current,
            restarts=restarts,
            solutions=solutions,
            rng=rng,
        )

    def solve_checked(
        self, target, flat, seeds, q_current, *, restarts: int, solutions: int, rng
    ) -> IKSolution:
        """`solve` for a target already validated, with its `pose_flat` (callers that also use
        the flat form, like the PINN's hybrid solve, skip a second validation)."""
        current = None if q_current is None else [float(v) for v in q_current]
        found: list[tuple] = []
        best = None
        iterations = attempts = 0

        def attempts_from():
            yield from seeds
            generator = rng if rng is not None else np.random.default_rng()
            for _ in range(restarts):
                yield generator.uniform(self.lower, self.upper)

        for seed in attempts_from():
            q, ok, ep, er, it = self._refine(flat, [float(v) for v in seed])
            iterations += it
            attempts += 1
            if ok:
                found.append((q, ep, er))
                if len(found) >= solutions:
                    break
            elif best is None or ep + er < best[1] + best[2]:
                best = (q, ep, er)
        if found:
            if current is not None and len(found) > 1:
                q, ep, er = min(
                    found, key=lambda f: sum((a - b) ** 2 for a, b in zip(f[0], current))
                )
            else:
                q, ep, er = found[0]
            ok = True
        elif best is not None:
            (q, ep, er), ok = best, False
        else:
            raise ValueError("seeds: nothing to start from (no seeds and restarts = 0)")
        if self.rows == 3:
            er = self._orientation_error(target, q)
        return IKSolution(np.array(q), ok, ep, er, iterations, attempts)

    def flat_cost(self, flat, q) -> float:
        """|e|² at q (a sequence within the limits) for a target in `pose_flat` form."""
        e, _, _ = self._error(flat, self._fk(*q))
        return sum(v * v for v in e)

    # ------------------------------------------------------------ many poses

    def _batch_fk_jac(self, q: np.ndarray, jacobian: bool = True):
        """Tip poses (N, 4, 4) and Jacobians (N, rows, dof) of q (N, dof), from the z-form."""
        z = self.zchain
        pos, cols, joint_pos, joint_axis = z.frames(q)
        pose = np.zeros((len(q), 4, 4))
        for j in range(3):
            pose[:, :3, j] = cols[j]
        pose[:, :3, 3] = pos
        pose[:, 3, 3] = 1.0
        if not jacobian:
            return pose, None
        jac = np.empty((len(q), self.rows, self.dof))
        for i in range(self.dof):
            a = joint_axis[i]
            if z.prismatic[i]:
                jac[:, :3, i] = a
                if self.rows == 6:
                    jac[:, 3:, i] = 0.0
                continue
            d = pos - joint_pos[i]
            ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
            dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
            # a × d by components: np.cross costs more in axis handling than in arithmetic here
            jac[:, 0, i] = ay * dz - az * dy
            jac[:, 1, i] = az * dx - ax * dz
            jac[:, 2, i] = ax * dy - ay * dx
            if self.rows == 6:
                jac[:, 3:, i] = a
        return pose, jac

    def _batch_error(self, targets, pose):
        if self.rows == 3:
            e = targets[:, :3, 3] - pose[:, :3, 3]
            return e, np.sqrt(np.einsum("ni,ni->n", e, e)), np.zeros(len(e))
        if self.rows == 5:
            e, theta = _aim_error(ik_kernel.flat_targets(targets), ik_kernel.flat_targets(pose))
            return e, np.sqrt(np.einsum("ni,ni->n", e[:, :3], e[:, :3])), theta
        e = pose_error(targets, pose)
        ep = np.sqrt(np.einsum("ni,ni->n", e[:, :3], e[:, :3]))
        er = np.sqrt(np.einsum("ni,ni->n", e[:, 3:], e[:, 3:]))
        return e, ep, er

    def _batch_refine(self, targets: np.ndarray, q0: np.ndarray, opt: DLSOptions | None = None):
        """One LM attempt for every row (vectorised over the rows still active: converged,
        stalled or exhausted rows leave). Returns q, ok, pos_err, rot_err, batched iterations."""
        opt = opt or self.options
        n = len(targets)
        if self.compiled:
            o, p, t = self._arrays
            q = np.empty((n, self.dof))
            ok, ep, er = np.empty(n, dtype=bool), np.empty(n), np.empty(n)
            total = ik_kernel.refine_rows(
                self.batch_threads, o, p, t, self.lower, self.upper, ik_kernel.flat_targets(targets),
                np.ascontiguousarray(q0, dtype=float),
                self._kernel_options(opt, self.projections), self.rows, q, ok, ep, er,
            )  # fmt: skip
            return q, ok, ep, er, total
        return dls_numpy.batch_refine(self, targets, q0, opt)

    def solve_batch(
        self,
        targets,
        seeds=None,
        *,
        restarts: int = RESTARTS,
        width: int = 4,
        row_budget: int = 1024,
        rng: np.random.Generator | None = None,
        more_seeds=None,
        more_seeds_at: int | None = None,
    ) -> BatchIKSolution:
        """Joints for many poses (N, 4, 4).

        `seeds` (N, K, dof) or (N, dof), in order of preference (e.g. nearest to the current pose
        first; default: the mid-limit pose): the first seed of every pose, then for the poses still
        unsolved the next seeds, several at once, and so on; then uniformly random configurations,
        several at once, until `restarts` of them were tried. A round tries at least `width` seeds
        per pose (random ones) and as many more as keep it within `row_budget` attempts: a batched
        iteration costs about the same for a few rows as for a few thousand, so the last hard
        poses get many restarts in one round rather than one round each. Of the attempts of one
        round the first converged in order is kept, so preference holds within a round too.

        `more_seeds(indices) -> (len(indices), K2, dof)`, when given, is asked once, when the
        first `more_seeds_at` seeds (default: all) have been tried, for further seeds of the poses
        still unsolved, tried next (e.g. `SeedLibrary.nearest`: worth computing only for the few
        hard poses)."""
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 3 or targets.shape[1:] != (4, 4):
            raise ValueError(f"targets: expected (N, 4, 4), got shape {targets.shape}")
        if not np.all(np.isfinite(targets)):
            raise ValueError("targets: poses hold non-finite values")
        if width < 1 or row_budget < 1:
            raise ValueError(f"width and row_budget must be ≥ 1, got {width!r}, {row_budget!r}")
        n = len(targets)
        if seeds is None:
            seeds = np.broadcast_to(self.chain.mid_pose(), (n, 1, self.dof))
        seeds = np.asarray(seeds, dtype=float)
        if seeds.ndim == 2:
            seeds = seeds[:, None, :]
        if seeds.ndim != 3 or seeds.shape[0] != n or seeds.shape[2] != self.dof:
            raise ValueError(f"seeds: expected (N, K, {self.dof}) with N = {n}, got {seeds.shape}")
        generator = rng if rng is not None else np.random.default_rng()
        q = self.clamp(seeds[:, 0]).copy()
        ok = np.zeros(n, dtype=bool)
        ep = np.full(n, np.inf)
        er = np.full(n, np.inf)
        attempts = np.zeros(n, dtype=int)
        iterations = 0
        k_seeds = seeds.shape[1]
        labels = [f"seed{k}" for k in range(k_seeds)]  # names of the seed columns, for the stats
        next_seed, tried_random = 0, 0
        solved_by: dict[str, int] = {}
        while True:
            todo = np.flatnonzero(~ok)
            if not todo.size:
                break
            if more_seeds is not None and next_seed >= min(
                k_seeds, k_seeds if more_seeds_at is None else more_seeds_at
            ):
                extra = np.asarray(more_seeds(todo), dtype=float)
                more_seeds = None
                if extra.ndim != 3 or extra.shape[0] != todo.size or extra.shape[2] != self.dof:
                    raise ValueError(
                        f"more_seeds: expected ({todo.size}, K, {self.dof}), got {extra.shape}"
                    )
                k2 = extra.shape[1]
                grown = np.empty((n, k_seeds + k2, self.dof))
                grown[:, :next_seed] = seeds[:, :next_seed]
                grown[:, next_seed : next_seed + k2] = self.chain.mid_pose()  # solved poses: unused
                grown[todo, next_seed : next_seed + k2] = extra
                grown[:, next_seed + k2 :] = seeds[:, next_seed:]
                seeds, k_seeds = grown, grown.shape[1]
                labels[next_seed:next_seed] = [f"more{j}" for j in range(k2)]
            if next_seed >= k_seeds and tried_random >= restarts:
                break
            fits = max(1, row_budget // todo.size)
            if next_seed < k_seeds:
                kind, k = "seed", next_seed
                w = 1 if k == 0 else min(k_seeds - k, fits)
                start = seeds[todo, k : k + w]
                next_seed += w
            else:
                kind, k = "random", tried_random
                w = min(restarts - k, max(width, fits))
                start = generator.uniform(self.lower, self.upper, (todo.size, w, self.dof))
                tried_random += w
            qk, okk, epk, erk, it = self._batch_refine(
                np.repeat(targets[todo], w, axis=0),
                start.reshape(-1, self.dof),
                self.first_batch_options if k == 0 and kind == "seed" else self.restart_options,
            )
            iterations += it
            qk, okk = qk.reshape(todo.size, w, self.dof), okk.reshape(todo.size, w)
            epk, erk = epk.reshape(todo.size, w), erk.reshape(todo.size, w)
            # the first converged attempt of each pose, else its lowest-error one
            pick = np.where(okk.any(axis=1), np.argmax(okk, axis=1), np.argmin(epk + erk, axis=1))
            rows = np.arange(todo.size)
            qk, okk, epk, erk = qk[rows, pick], okk[rows, pick], epk[rows, pick], erk[rows, pick]
            attempts[todo] += np.where(okk, pick + 1, w)
            better = okk | (epk + erk < ep[todo] + er[todo])
            idx = todo[better]
            q[idx], ok[idx], ep[idx], er[idx] = qk[better], okk[better], epk[better], erk[better]
            if kind == "seed":
                name = labels[k] + (f"..{labels[k + w - 1]}" if w > 1 else "")
            else:
                name = f"random{k}" + (f"..{k + w - 1}" if w > 1 else "")
            solved_by[name] = int(okk.sum())
        if self.rows == 3:
            er = pose_error_norms(targets, self.fk_batch(q))[1]
        return BatchIKSolution(q, ok, ep, er, attempts, iterations, {"solved_by_round": solved_by})
