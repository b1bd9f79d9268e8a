"""Inverse kinematics of a spatial serial chain: damped least squares within joint limits.

Each attempt runs in the compiled kernel (`ik_kernel`, numba; no torch, no transport):

- `SpatialIK.solve` — one pose: attempts from its seeds in order, then random restarts.
- `SpatialIK.solve_batch` — many poses at once, in rounds over the poses still unsolved (each
  round one kernel call over every pose's attempts of that round).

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

from dataclasses import replace

import numpy as np

from services.kinematics import ik_kernel
from services.kinematics.dls_options import BatchIKSolution, DLSOptions, IKSolution
from services.kinematics.kernel_layout import chain_arrays, checked_flat, flat_targets
from services.kinematics.pose_error import (  # noqa: F401 - re-exported: callers import them from here
    _pose_of,
    as_pose,
    pose_error,
    pose_error_norms,
    pose_flat,
    rotation_log,
)
from services.kinematics.seed_library import SeedLibrary  # noqa: F401 - re-exported
from services.kinematics.urdf import SerialChain, ZChain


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

RESTART_CHUNK = 8
"""A single-pose solve's random restarts are drawn and tried this many at a time, in one compiled
call (`solve_flat`): a Python-level call per attempt cost ~3–5 µs of an attempt's ~25–45 µs. Few
enough that a pose the first restarts solve does not pay for drawing many."""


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
        self._arrays = chain_arrays(self.zchain)
        self._kopt: dict = {}
        self.projections = 3  # passes of the limit projection per step
        # The batch's later rounds hold the hard poses, whose attempts mostly fail: there an
        # attempt is cut shorter and more random restarts run instead (Panda, 10,000 poses:
        # 0.55 → 0.40 s at the same solve rate).
        self.restart_options = replace(
            self.options, max_iterations=min(self.options.max_iterations, 15), stall_resets=0
        )
        # ... and its first round stops crawling attempts sooner too (Panda, 10,000 poses: 25 → 15
        # iterations 0.199 → 0.182 s, 91.8 → 91.0 % solved by the first seed, all solved in the end)
        self.first_batch_options = replace(
            self.options, max_iterations=min(self.options.max_iterations, 15)
        )
        # numba threads for a batch's attempts (1: the caller's thread only; the pinn service
        # keeps 1, its CPU is shared with the loop's services)
        self.batch_threads = 1

    # ------------------------------------------------------------ forward kinematics

    def fk(self, q) -> np.ndarray:
        """Tip pose (4, 4) of one configuration (the kernel's FK; agrees with `chain.fk`)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof,):
            raise ValueError(f"q: expected {self.dof} joint values, got shape {q.shape}")
        flat = np.empty((1, 12))
        ik_kernel.fk_many(*self._arrays, q[None], flat)
        return _pose_of(flat[0])

    def fk_batch(self, q) -> np.ndarray:
        """Tip poses (N, 4, 4) of configurations (N, dof), vectorised."""
        return self._batch_fk_jac(np.asarray(q, dtype=float), jacobian=False)[0]

    def fk_few(self, q) -> np.ndarray:
        """`fk_batch` through the compiled kernel, one configuration after another: ~1 µs each
        where `fk_batch` costs ~80 µs and more with the count, so the faster below a few hundred."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"q: expected (N, {self.dof}) joint values, got shape {q.shape}")
        flat = np.empty((len(q), 12))
        ik_kernel.fk_many(*self._arrays, q, flat)
        out = np.zeros((len(q), 4, 4))
        out[:, :3, 3] = flat[:, :3]
        out[:, :3, :3] = flat[:, 3:].reshape(-1, 3, 3)
        out[:, 3, 3] = 1.0
        return out

    def clamp(self, q) -> np.ndarray:
        return np.clip(np.asarray(q, dtype=float), self.lower, self.upper)

    def random_configurations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower, self.upper, (n, self.dof))

    # ------------------------------------------------------------ one pose

    def _kernel_options(self, opt: DLSOptions, projections: int) -> np.ndarray:
        key = (opt, projections)
        vec = self._kopt.get(key)
        if vec is None:
            vec = self._kopt[key] = ik_kernel.option_vector(opt, projections)
        return vec

    def _refine(self, target_flat, q0):
        """One LM attempt from q0 (clamped here): (q, ok, pos_err, rot_err, iterations)."""
        q = np.empty(self.dof)
        o, p, t = self._arrays
        ok, ep, er, it = ik_kernel.refine(
            o, p, t, self.lower, self.upper, np.asarray(target_flat, dtype=float),
            np.asarray(q0, dtype=float), self._kernel_options(self.options, self.projections),
            self.rows, q,
        )  # fmt: skip
        return q, ok, ep, er, it

    def first_converged(self, target12: np.ndarray, seeds: np.ndarray) -> IKSolution:
        """Attempts from `seeds` (K, dof) in order until one converges, for a target in
        `kernel_layout.flat_targets` form; the lowest-error attempt with `ok` False if none does."""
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
        return self.flat_cost(pose_flat(as_pose(target)), q)

    def refine(self, target, q0) -> IKSolution:
        """One attempt from `q0` (clamped into the limits first)."""
        target = as_pose(target)
        q, ok, ep, er, it = self._refine(pose_flat(target), q0)
        return IKSolution(
            np.array(q), ok, ep, self._orientation_error(target, q) if self.rows == 3 else er, it, 1
        )

    def _orientation_error(self, target, q) -> float:
        """The orientation error at q (within the limits), also where only the position is
        solved for (reported): compiled, ~1 µs, where numpy's FK and log map took ~40 µs, most
        of a position-only solve."""
        o, p, t = self._arrays
        t12 = checked_flat(target)[1]
        return float(
            ik_kernel.errors_at(
                o, p, t, self.lower, self.upper, t12, np.asarray(q, dtype=float), 6
            )[2]
        )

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
        target, flat = checked_flat(target)
        return self.solve_checked(
            target,
            flat,
            seeds,
            q_current,
            restarts=restarts,
            solutions=solutions,
            rng=rng,
        )

    def solve_checked(
        self, target, flat, seeds, q_current, *, restarts: int, solutions: int, rng
    ) -> IKSolution:
        """`solve` for a target already validated, with its flat form (`pose_flat` or
        `kernel_layout.checked_flat`'s; callers that also use the flat form, like the PINN's
        hybrid solve, skip a second validation)."""
        if solutions == 1:  # the first converged: no need to compare solutions in Python
            seeds = np.asarray(list(seeds), dtype=float)
            if seeds.size == 0:
                seeds = seeds.reshape(0, self.dof)
            if seeds.ndim != 2 or seeds.shape[1] != self.dof:
                raise ValueError(f"seeds: expected rows of {self.dof} joints, got {seeds.shape}")
            return self.solve_flat(np.asarray(flat, dtype=float), seeds, restarts, rng)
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
            q, ok, ep, er, it = self._refine(flat, seed)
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

    def solve_flat(self, target12: np.ndarray, seeds: np.ndarray, restarts: int, rng) -> IKSolution:
        """The first converged attempt for a target in flat form: from `seeds` (K, dof) in
        order, then up to `restarts` uniformly random configurations (`RESTART_CHUNK` drawn at a
        time from `rng`), each group in one compiled call (`first_converged`); when none
        converges, the lowest-error attempt with `ok` False."""
        best: IKSolution | None = None
        best_cost = np.inf
        iterations = attempts = 0
        group, left = seeds, restarts
        generator = rng
        while True:
            if len(group):
                s = self.first_converged(target12, group)
                iterations += s.iterations
                attempts += s.attempts
                if s.ok:
                    best = s
                    break
                # ranked by the error solved for (a position-only solve reports the
                # orientation's too, which it does not try to lower)
                cost = s.position_error + (s.orientation_error if self.rows != 3 else 0.0)
                if cost < best_cost:
                    best, best_cost = s, cost
            if left <= 0:
                break
            if generator is None:
                generator = np.random.default_rng()
            m = min(RESTART_CHUNK, left)
            left -= m
            group = generator.uniform(self.lower, self.upper, (m, self.dof))
        if best is None:
            raise ValueError("seeds: nothing to start from (no seeds and restarts = 0)")
        best.iterations, best.attempts = iterations, attempts
        return best

    def flat_cost(self, flat, q) -> float:
        """|e|² at q (clamped into the limits) for a target in flat form (`pose_flat`)."""
        o, p, t = self._arrays
        return float(
            ik_kernel.errors_at(
                o, p, t, self.lower, self.upper, np.asarray(flat, dtype=float),
                np.asarray(q, dtype=float), self.rows,
            )[0]
        )  # fmt: skip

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
            e, theta = _aim_error(flat_targets(targets), flat_targets(pose))
            return e, np.sqrt(np.einsum("ni,ni->n", e[:, :3], e[:, :3])), theta
        e = pose_error(targets, pose)
        ep = np.sqrt(np.einsum("ni,ni->n", e[:, :3], e[:, :3]))
        er = np.sqrt(np.einsum("ni,ni->n", e[:, 3:], e[:, 3:]))
        return e, ep, er

    def _batch_refine(self, targets: np.ndarray, q0: np.ndarray, opt: DLSOptions | None = None):
        """One LM attempt for every row, in one kernel call (on `batch_threads` of numba's).
        Returns q, ok, pos_err, rot_err, and the iterations summed over the rows."""
        opt = opt or self.options
        n = len(targets)
        o, p, t = self._arrays
        q = np.empty((n, self.dof))
        ok, ep, er = np.empty(n, dtype=bool), np.empty(n), np.empty(n)
        total = ik_kernel.refine_rows(
            self.batch_threads, o, p, t, self.lower, self.upper, flat_targets(targets),
            np.ascontiguousarray(q0, dtype=float),
            self._kernel_options(opt, self.projections), self.rows, q, ok, ep, er,
        )  # fmt: skip
        return q, ok, ep, er, total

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
        per pose (random ones) and as many more as keep it within `row_budget` attempts: a round
        has a fixed cost (the kernel call and the numpy around it), so the last hard poses get
        many restarts in one round rather than one round each. Of the attempts of one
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
