"""The hybrid solve: the spatial PINN's seeds refined by damped least squares within the limits.

Seed order (`SpatialSolver.solve`): the network's heads, best-scored first (the current pose
before them when its error is already below the best head's predicted one); when every head
fails — a hard pose, near limits or singularities — the configurations of the nearest poses in
a `SeedLibrary` (20,000 configurations sampled from the joint space; one pose's lookup finds
the 16 nearest among the first 4,096), the current pose if it did not lead, then uniformly random configurations.
The heads' attempts give up sooner than the others (`SEED_STALL_WINDOW`). With the current
joints (`solve_near`, the loop's question) the local mode's answer leads, then the current
joints. The single-pose path runs the networks and the first attempts compiled (`net_kernel`);
the batch path runs the networks in torch and the attempts compiled (`ik_kernel.refine_many`).
"""

from __future__ import annotations

import contextlib
import copy
import math
import threading
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from services.kinematics import ik_kernel
from services.kinematics.kernel_layout import chain_arrays, checked_flat, flat_targets
from services.kinematics.spatial_ik import (
    RESTARTS,
    BatchIKSolution,
    DLSOptions,
    IKSolution,
    SeedLibrary,
    SpatialIK,
    pose_flat,
)
from services.pinn import family
from services.pinn.spatial import net_kernel
from services.pinn.spatial.local import STEP_DAMPING, LocalPinn, in_local_domain
from services.pinn.spatial.model import SpatialPinn


class LocalSeeder:
    """The local mode for ONE pose: compiled (`net_kernel.local_seed`) when it takes the step
    input (`use_step`), else in torch."""

    def __init__(self, local: LocalPinn) -> None:
        self.model = local
        ik_chain = local.chain
        self.arrays = chain_arrays(local.zchain)
        self.lower, self.upper = ik_chain.lower.astype(float), ik_chain.upper.astype(float)
        self.mid = 0.5 * (self.lower + self.upper)
        self.half = 0.5 * (self.upper - self.lower)
        self.e_scale = local.e_scale.double().numpy()
        self.compiled = local.use_step
        linears = [m for m in local.trunk if isinstance(m, nn.Linear)]
        self.packed = net_kernel.pack_mlp(
            [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears],
            local.out.weight.detach().numpy(),
            local.out.bias.detach().numpy(),
        )

    def __call__(self, target12: np.ndarray, q0) -> np.ndarray:
        q0 = np.asarray(q0, dtype=float)
        if not self.compiled:
            return self.model.predict(q0[None], _pose12(target12)[None])[0]
        q = np.empty(len(q0))
        o, p, t = self.arrays
        net_kernel.local_seed(
            o, p, t, self.lower, self.upper, self.mid, self.half, target12, q0, STEP_DAMPING,
            self.e_scale, self.model.step_scale, self.model.correction_scale, *self.packed, q,
        )  # fmt: skip
        return q


@contextlib.contextmanager
def _torch_threads(threads: int):
    """torch on `threads` threads inside the block when above 1 (torch's setting is the
    process's: left alone otherwise)."""
    if threads <= 1:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _pose12(t12: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = t12[:3]
    out[:3, :3] = np.reshape(t12[3:], (3, 3))
    return out


SEED_DAMPING = 1e-4
"""λ the compiled first pass starts from (the refinement's default: 1e-2, for seeds far from the
answer). The network's heads and the current joints are near it (2–4 cm), where the undamped
Gauss–Newton step is the right one: 6–21 % fewer Jacobian evaluations a pose on the project's
arms (mean over 3,000 poses), none solved fewer. The fallback's library and random seeds keep
the default: from the mid-limit pose λ = 1e-4 took more evaluations, not fewer."""


SEED_STALL_WINDOW = 5
"""The compiled first pass's stall rule (`DLSOptions.stall_window`, with no λ reset): an attempt
from a network seed whose squared error has not halved in 5 Jacobian evaluations is given up
for the next seed. A head that converges does so in ~8 (p90 17 on the xArm6's later heads);
one that fails ran 18–30 evaluations under the refinement's default (8, one reset), which the
library's and the random seeds keep: from the mid-limit pose the tighter rule solved fewer.
Hard poses' evaluations fell ×0.6 (xArm6, random 7-joint chain; 3,000 poses)."""

MAX_TOOL_POINTS = 16
"""Tool points (`pointing`) a solver keeps a refinement for; the loop asks one per robot."""
SINGLE_LIBRARY_ROWS = 4096
"""How many of the library's configurations one pose's lookup scans (`SeedLibrary.nearest`'s
`rows`; a batch scans all). A single lookup comes after every head has missed, with the
library's 1 MB of features out of the cache. In numpy that was 0.25 ms of a hard pose's ~0.5 in
context, 0.10 ms over 4,096 rows; compiled (`seed_library.nearest_rows`) 4,096 rows take ~20 µs in
context and all 20,000 ~70 µs, with no lower p99 for the farther seeds (random six-joint chain)."""


class SpatialSolver:
    """PINN seeds refined by damped least squares within the joint limits."""

    kind = family.SPATIAL

    def __init__(
        self,
        model: SpatialPinn,
        options: DLSOptions | None = None,
        library_size: int = 20_000,
        library_seeds: int = 16,
        library_after: int | None = None,
        batch_threads: int = 1,
    ) -> None:
        opts = options or DLSOptions(position_only=model.position_only)
        if opts.position_only != model.position_only:
            raise ValueError("options.position_only must match the model's position_only")
        self.model = model
        self.model_id: str = str(model.model_id or "")
        self.ik = SpatialIK(model.chain, opts)
        self.seeder = model.numpy_seeder()
        self.library = SeedLibrary(self.ik, library_size) if library_size else None
        # 16 nearest-pose seeds before the random restarts (4 until the lookup was compiled, when
        # 16 cost ~95 µs to find): a random six-joint chain's 10,000 poses (same model, same
        # run) p99 0.53 → 0.34 ms, ×0.59 → ×0.42 against the refinement from the mid-limit
        # pose; the xArm6's, the random 7-joint chain's and the six-axis arm's within ±0.03.
        self.library_seeds = library_seeds
        # The library's seeds come after this many of the network's (None: after every head).
        # All of them first, in the compiled call: a hard pose's second head costs ~1 µs an
        # iteration there, the library's nearest-pose lookup and Python's attempts ~0.1 ms. On
        # the iiwa's default model (3,000 poses, same run) the p99 fell ×0.75 → ×0.31 against
        # the refinement from the mid-limit pose; the median did not move (one head solves 99 %).
        self.library_after = self.seeder.heads if library_after is None else library_after
        self._local = threading.local()
        self.local = LocalSeeder(model.local) if model.local is not None else None
        # threads of a batch (`solve_batch`): torch's for the networks' pass, numba's for the
        # attempts; 1 keeps a batch on the caller's thread (the pinn service: its CPU is shared)
        self.batch_threads = max(1, int(batch_threads))
        self.ik.batch_threads = self.batch_threads
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every compiled path once, here at load, not in the first request: numba compiles
        a kernel on its first call (tens of seconds in a fresh clone on this box, cached on disk
        after that; loading the cache ~1–2 s a process)."""
        mid = self.model.chain.mid_pose()
        target = self.ik.fk(self.ik.clamp(mid + 0.05))  # not at mid: solve_near runs its network
        self.solve(target, mid, restarts=0, rng=np.random.default_rng(0))
        self.solve_near(target, mid, restarts=0, rng=np.random.default_rng(0))
        self.ik.solve_batch(target[None], mid[None], restarts=0)
        if self.batch_threads > 1:  # the threaded attempts: a batch of their size
            self.ik.solve_batch(
                np.repeat(target[None], 256, axis=0), mid[None].repeat(256, axis=0), restarts=0
            )

    def aiming(self) -> SpatialSolver:
        """This solver for aims (`DLSOptions.aim`: position and tool axis, the rotation about it
        free): the same networks, seeds and library, the refinement on the aim's five rows."""
        if self.ik.rows == 5:
            return self
        sibling = self.__dict__.get("_aiming")
        if sibling is None:  # two threads may both make one: the same solver, no harm
            ik = SpatialIK(self.model.chain, replace(self.ik.options, aim=True))
            sibling = self._aiming = self._sibling(ik)
        return sibling

    def pointing(self, point) -> SpatialSolver:
        """This solver for the position of `point` (3, m), fixed in the tip's frame
        (`IKRequest.tool_point_m`): the refinement on the chain whose tip is that point, position
        only; the networks and library seed it as for the tip (the current joints first, as the
        loop asks, are what it is refined from)."""
        key = tuple(round(float(v), 9) for v in point)
        siblings = self.__dict__.setdefault("_pointing", {})
        sibling = siblings.get(key)
        if sibling is None:  # two threads may both make one: the same solver, no harm
            offset = np.eye(4)
            offset[:3, 3] = key
            chain = replace(self.model.chain, tip_offset=self.model.chain.tip_offset @ offset)
            options = replace(self.ik.options, position_only=True, aim=False)
            sibling = self._sibling(SpatialIK(chain, options))
            if len(siblings) >= MAX_TOOL_POINTS:  # a client sending a new point each call
                siblings.clear()
            siblings[key] = sibling
        return sibling

    def _sibling(self, ik: SpatialIK) -> SpatialSolver:
        """This solver refining with `ik` instead: the same networks, seeds and library, none of
        its siblings (`aiming`, `pointing`) and its own packed kernel arguments."""
        sibling = copy.copy(self)
        for name in ("_aiming", "_pointing"):
            sibling.__dict__.pop(name, None)
        sibling.ik = ik
        ik.batch_threads = self.batch_threads
        return sibling

    def local_seed(self, target: np.ndarray, q_current) -> np.ndarray | None:
        """The local mode's joints for one pose (4, 4) from the current joints, if it has one."""
        if self.local is None:
            return None
        return self.local(flat_targets(np.asarray(target, dtype=float)[None])[0], q_current)

    def solve_near(self, target, q_current, *, restarts: int = RESTARTS, rng=None) -> IKSolution:
        """Joints for one pose from the current joints (the loop's and `/infer`'s question): the
        local mode's answer first when the pose is within its domain of the current one (a tool
        move ≤ 5 cm, a turn ≤ 0.2 rad: `in_local_domain`), then the current joints themselves,
        each refined; only when those fail the global path (`solve`, without the current joints:
        tried already). Near the current configuration the answer stays on the arm's branch."""
        target, t12 = checked_flat(target)
        q0 = self.ik.clamp(q_current)
        if q0.shape != (self.ik.dof,):
            raise ValueError(f"current: expected {self.ik.dof} joints, got shape {q0.shape}")
        seeds = [q0]
        if self.local is not None:
            # where the arm already is the pose, it stays (the network's answer would move it
            # by up to its own error, within tolerance but off the current joints)
            o, p, t = self.ik._arrays
            _, ep, er = ik_kernel.errors_at(
                o, p, t, self.ik.lower, self.ik.upper, t12, q0, self.ik.rows
            )
            there = ep <= self.ik.options.tol_position and er <= self.ik.options.tol_orientation
            # Only for a move it was trained on: beyond that its answer is rarely a better seed
            # than the current joints, and a refinement that fails costs the most. (Far seeds,
            # iiwa, Panda, six-axis: median ×0.59–0.67, p90 ×0.57–0.62; near ones unchanged.)
            if not there and in_local_domain(ep, er):
                seeds = [self.local(t12, q0), q0]
        first = self.ik.first_converged(t12, np.stack(seeds))
        if first.ok:
            return first
        more = self.solve(target, None, restarts=restarts, rng=rng)
        more.iterations += first.iterations
        more.attempts += first.attempts
        return more

    def candidates(
        self, target: np.ndarray, q_current=None, flat: tuple | None = None
    ) -> list[np.ndarray]:
        """The network's seeds in the order to try: heads by score (lowest predicted loss first);
        the current pose first when its actual loss is below the best head's predicted one, else
        last."""
        return self._candidates(target, q_current, flat)[0]

    def _candidates(self, target, q_current, flat) -> tuple[list[np.ndarray], bool]:
        seeds, score = self.seeder(target)
        order = np.argsort(score)
        out = [seeds[k] for k in order]
        current_first = False
        if q_current is not None:
            current = self.ik.clamp(q_current)
            cost = self.ik.flat_cost(
                flat if flat is not None else pose_flat(target), current.tolist()
            )
            current_first = math.log(cost + 1e-12) < score[order[0]]
            out.insert(0 if current_first else len(out), current)
        return out, current_first

    def solve(
        self,
        target,
        q_current=None,
        *,
        restarts: int = RESTARTS,
        solutions: int = 1,
        rng: np.random.Generator | None = None,
    ) -> IKSolution:
        """Joints for one pose (4, 4): the `candidates`, with the library's nearest-pose seeds
        after the first `library_after` network seeds (and after the current pose when it leads),
        then random restarts (`SpatialIK.solve`). With `solutions` > 1 the first that many
        converged solutions are collected and the one nearest `q_current` is returned."""
        if solutions == 1:
            return self._solve_compiled(target, q_current, restarts, rng)
        target, _ = checked_flat(target)
        flat = pose_flat(target)
        seeds, current_first = self._candidates(target, q_current, flat)
        after = self.library_after + int(current_first)

        def then_library():
            yield from seeds[:after]
            if self.library is not None:  # reached only when those seeds failed: a hard pose
                yield from self.library.nearest(
                    target[None], self.library_seeds, SINGLE_LIBRARY_ROWS
                )[0]
            yield from seeds[after:]

        return self.ik.solve_checked(
            target, flat, then_library(), q_current, restarts=restarts, solutions=solutions, rng=rng
        )

    def kernel_arg_groups(self) -> tuple[tuple, tuple, tuple]:
        """`seed_and_solve`'s arguments that do not change between poses, in its three groups:
        the chain's arrays and limits, the network's weights and input layout, the first pass's
        refinement options (λ from `SEED_DAMPING`, the stall rule `SEED_STALL_WINDOW`), rows and
        library_after."""
        ik, sd = self.ik, self.seeder
        chain_args = (*ik._arrays, ik.lower, ik.upper)
        net_args = (
            sd.reach, sd.position_only, *sd._packed, sd.wrist, sd.wrist_offset, sd.arm_frame,
            sd.shoulder, sd.heads, sd.mid, sd.half,
        )  # fmt: skip
        near = replace(
            ik.options,
            damping=min(ik.options.damping, SEED_DAMPING),
            stall_window=min(ik.options.stall_window, SEED_STALL_WINDOW),
            stall_resets=0,
        )
        solve_args = (ik._kernel_options(near, ik.projections), ik.rows, self.library_after)
        return chain_args, net_args, solve_args

    def _kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`kernel_arg_groups` packed once per refinement (`aiming()`'s copy has its own) into
        `seed_and_solve_packed`'s three buffers. Gathered per call (a property, a dataclass hashed
        for the options' cache, ~20 attribute reads) they cost about a third of a position-only
        solve, and passed one by one numba's unboxing of the 23 another ~2 µs."""
        cached = self.__dict__.get("_kernel_args_for")
        if cached is None or cached[0] is not self.ik:
            packed = net_kernel.pack_seed_and_solve(*self.kernel_arg_groups())
            cached = self._kernel_args_for = (self.ik, packed)
        return cached[1]

    def _scratch(self) -> tuple[np.ndarray, np.ndarray]:
        """This thread's buffers for the compiled call's ordered seeds and flat target: reused,
        because three allocations a call were ~5 % of a served solve (the solver is shared by
        the service's threads, hence one pair per thread)."""
        local = self._local
        try:
            return local.ordered, local.flat
        except AttributeError:
            local.ordered = np.empty((self.seeder.heads + 1, self.ik.dof))
            local.flat = np.empty(12)
            return local.ordered, local.flat

    def _solve_compiled(self, target, q_current, restarts, rng) -> IKSolution:
        """`solve` for one solution with the compiled kernels: the first seeds (the current pose
        when it leads, the network's heads best-scored first) in one call; the rest only for a
        pose they miss."""
        ik, sd = self.ik, self.seeder
        target = np.ascontiguousarray(target, dtype=np.float64)  # the kernel's C layout
        if target.shape != (4, 4):
            raise ValueError(f"target: expected a 4×4 pose, got shape {target.shape}")
        has_current = q_current is not None
        q_cur = np.asarray(q_current, dtype=float) if has_current else sd.mid
        ordered, t12 = self._scratch()
        q = np.empty(ik.dof)
        attempts, ok, ep, er, it, m, lead = net_kernel.seed_and_solve_packed(
            *self._kernel_args(), target, q_cur, has_current, ordered, q, t12
        )
        if attempts < 0:
            raise ValueError("target: pose holds non-finite values")
        first = IKSolution(q, bool(ok), ep, er, it, attempts)
        if ok:
            return first
        after = self.library_after + int(lead)
        ordered = ordered[:m]
        if self.library is None and after >= len(ordered) and not restarts:
            return first
        # a hard pose: the library's nearest-pose seeds, the other heads, then random restarts
        t12 = t12.copy()
        rest = list(ordered[after:].copy())
        if self.library is not None:
            rest = (
                list(self.library.nearest(target[None], self.library_seeds, SINGLE_LIBRARY_ROWS)[0])
                + rest
            )
        more = ik.solve_checked(
            target, t12, rest, q_current, restarts=restarts, solutions=1, rng=rng
        )
        more.iterations += first.iterations
        more.attempts += first.attempts
        if not more.ok and first.position_error + first.orientation_error < (
            more.position_error + more.orientation_error
        ):
            first.iterations, first.attempts = more.iterations, more.attempts
            return first
        return more

    def _batch_seeds(self, targets: np.ndarray, q_current) -> tuple[np.ndarray, int]:
        """(seeds (N, K, dof) in order, how many come before the library's), as `solve_batch`
        tries them."""
        seeds, score = self.model.seeds(targets)
        order = np.argsort(score, axis=1)
        ordered = np.take_along_axis(seeds, order[:, :, None], axis=1)
        if q_current is None:
            return ordered, self.library_after
        n = len(targets)
        current = self.ik.clamp(
            np.broadcast_to(np.asarray(q_current, dtype=float), (n, self.ik.dof))
        )
        if self.model.local is not None:
            # current joints given: the local mode's answer, then the current joints, lead
            local = self.model.local.predict(current, targets)
            return np.concatenate(
                [local[:, None], current[:, None], ordered], axis=1
            ), self.library_after + 2
        e, _, _ = self.ik._batch_error(targets, self.ik.fk_batch(current))
        first = (
            np.log(np.einsum("ni,ni->n", e, e) + 1e-12)
            < np.take_along_axis(score, order[:, :1], axis=1)[:, 0]
        )
        ordered = np.where(
            first[:, None, None],
            np.concatenate([current[:, None], ordered], axis=1),
            np.concatenate([ordered, current[:, None]], axis=1),
        )
        return ordered, self.library_after + int(first.any())

    def solve_batch(
        self,
        targets,
        q_current=None,
        *,
        restarts: int = RESTARTS,
        rng: np.random.Generator | None = None,
    ) -> BatchIKSolution:
        """Joints for many poses (N, 4, 4): seeds ordered as in `solve` (the current pose, (dof,)
        or (N, dof), first where it is already closer, else last; the library's seeds computed
        only for the poses the first seeds left unsolved), then random restarts. The network runs
        in torch here, on `batch_threads` threads (else on the caller's setting)."""
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 3 or targets.shape[1:] != (4, 4):
            raise ValueError(f"targets: expected (N, 4, 4), got shape {targets.shape}")
        if not np.all(np.isfinite(targets)):
            raise ValueError("targets: poses hold non-finite values")
        with _torch_threads(self.batch_threads):
            ordered, after = self._batch_seeds(targets, q_current)
        library, k = self.library, self.library_seeds

        def library_seeds(indices):
            # as many as the batch will try in one round (see SpatialIK.solve_batch)
            return library.nearest(targets[indices], max(1, min(k, 1024 // len(indices))))

        return self.ik.solve_batch(
            targets,
            ordered,
            restarts=restarts,
            rng=rng,
            more_seeds=library_seeds if library is not None else None,
            more_seeds_at=after,
        )
