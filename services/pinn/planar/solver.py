"""The serving path: network seed → a few DLS steps → the elbow branch nearest the current pose.

The network's answer is close (≈0.01–1°) but not exact; a handful of damped-least-squares steps
from it converge quadratically to the exact joint angles, so the served answer is exact (to
`tol`, ≤ 1e-6 m always: see below) while the network supplies the starting point. The mirror
solution (`Planar2R.other_branch`) reaches the same point, so whichever branch is nearer the
current pose is served, whichever the network took.

Near the singular radii (r → l1 + l2, r → |l1 − l2|) DLS converges more slowly; a target the
steps leave farther than `ACCEPT_TOL_M` from its goal gets the closed-form answer on the same
branch instead (counted in `SolveResult.fallback`; bench/results/ik_speed.md measures how often:
≤ 0.02 % of random targets), so no reachable target is ever served worse than 1e-7 m. An
unreachable target is answered for the nearest reachable point, with `reachable` false.

Speed: the network runs on weights copied out of the torch module once. A single target runs
compiled (`kernel.solve_one`: network, refinement and branch in one numba call, ≈5 µs; the same
steps interpreted took ≈27 µs warm and ≈280 µs after the loop's frame of sleep).
A batch runs the products through `torch.addmm` and everything else in numpy (see
`numpy_mlp.NumpyMLP.forward` for why), in blocks of `BLOCK_ROWS` rows. Callers hold torch to one
intra-op thread (`torch.set_num_threads(1)`; the node, the CLI and the benchmarks do): the
deployment box has 2 cores shared by five processes, and extra threads only spin there (measured:
a benchmark process left at torch's default of 2 solved 1,048,576 targets in 4.2 s, not 0.7 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.kinematics.planar2r import Planar2R, wrap_angle
from services.pinn import family
from services.pinn.planar import kernel
from services.pinn.planar.model import PinnIK
from services.pinn.planar.numpy_mlp import BATCH_CHUNK, NumpyMLP

ACCEPT_TOL_M = 1e-7
"""A refined answer farther than this from its (nearest reachable) target is replaced by the
closed-form one on the same branch."""
DAMPING = 1e-6
"""DLS floor damping λ for refinement (m)."""
SINGULAR_DAMPING = 1e-4
"""λ_max near singular poses as a share of the reach: the same law as `dls_step` (λ grows as
|det J| falls below 5 % of l1·l2), but 500× lighter, because a refinement starts next to the
answer: the heavy damping that keeps a far start safe stalls convergence at the boundary
(measured: 70 % of near-boundary targets still > 1e-7 m after 8 steps with `dls_step`'s 0.05,
none with 1e-4). A step that raises the error is undone and that target's damping raised."""
BLOCK_ROWS = BATCH_CHUNK
"""A batch of more rows is solved in blocks of this many, one after the other: each block's
temporaries (some forty arrays of a row each) then stay in the cache instead of streaming through
memory. Measured (one torch thread, whole and blocked taking turns, load 2.6): 1,048,576 targets
0.77 → 0.47 s, 65,536 targets 44 → 31 ms. The network's own chunk (`numpy_mlp.BATCH_CHUNK`), so
that it sees the same chunks of rows as unblocked, and the rest is row by row: the answers are the
same bit for bit."""
REJECT_DAMPING = 1e-6
"""λ² (as a share of reach²) added after a rejected step, ×10 per further rejection."""
TAU = 2.0 * math.pi


@dataclass
class SolveResult:
    joint_positions: np.ndarray
    """(N, 2) radians in [−π, π)."""
    reachable: np.ndarray
    """(N,) bool: the target was in the workspace; if not, the answer is for the nearest point."""
    position_error_m: np.ndarray
    """(N,) |FK(answer) − (nearest reachable) target|."""
    raw_position_error_m: np.ndarray
    """(N,) the same for the network's own answer, before refinement."""
    world_targets: np.ndarray
    """(N, 2) the targets in the world frame, as asked (not clamped)."""
    fallback: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(N,) the closed-form answer replaced the refined one (see the module docstring)."""


_RESULT_FIELDS = (
    "joint_positions",
    "reachable",
    "position_error_m",
    "raw_position_error_m",
    "world_targets",
    "fallback",
)


def _wrap(a: float) -> float:
    return (a + math.pi) % TAU - math.pi


class HybridSolver:
    kind = family.PLANAR

    def __init__(self, model: PinnIK, refine_steps: int = 8, tol: float = 1e-9) -> None:
        if refine_steps < 0:
            raise ValueError(f"refine_steps must be ≥ 0, got {refine_steps}")
        if not (tol > 0 and math.isfinite(tol)):
            raise ValueError(f"tol must be positive, got {tol}")
        self.model = model
        self.arm: Planar2R = model.arm
        self.refine_steps = int(refine_steps)
        self.tol = float(tol)
        self.model_id: str = str(getattr(model, "model_id", "") or "")
        self.block_rows = BLOCK_ROWS
        self.mlp = NumpyMLP(model)
        self.branches = tuple(model.branches)
        arm = self.arm
        self._l1, self._l2 = arm.l1, arm.l2
        self._rmin, self._rmax = arm.r_min, arm.r_max
        # the singularity-dependent damping (see SINGULAR_DAMPING)
        self._w0 = 0.05 * arm.l1 * arm.l2
        self._lam_max2 = (SINGULAR_DAMPING * arm.r_max) ** 2
        self._reject2 = REJECT_DAMPING * arm.r_max**2
        self._kernel_args = self._pack_kernel()
        self.solve_point(0.5 * (self._rmin + self._rmax), 0.0)  # compiles (or loads) the kernel

    # ------------------------------------------------------------ public

    def solve(self, targets: np.ndarray, current: np.ndarray | None = None) -> SolveResult:
        """IK for world targets (N, 2); `current` (2,) or (N, 2) picks the branch (None: the network's)."""
        t = np.asarray(targets, dtype=float)
        if t.ndim == 1 and t.shape == (2,):
            t = t[None, :]
        if t.ndim != 2 or t.shape[1] != 2 or t.shape[0] == 0:
            raise ValueError(f"targets: expected shape (N, 2), got {np.shape(targets)}")
        if not np.all(np.isfinite(t)):
            raise ValueError("targets: must be finite numbers")
        cur = None
        if current is not None:
            cur = np.asarray(current, dtype=float)
            if cur.shape not in ((2,), (t.shape[0], 2)) or not np.all(np.isfinite(cur)):
                raise ValueError(
                    f"current: expected finite (2,) or ({t.shape[0]}, 2), got shape {cur.shape}"
                )
        if t.shape[0] == 1:
            return self._solve_one(
                float(t[0, 0]), float(t[0, 1]), None if cur is None else cur.reshape(-1, 2)[0]
            )
        return self._solve_batch(t, cur)

    def solve_relative(self, relative: np.ndarray, current: np.ndarray) -> SolveResult:
        """IK for targets seen at `relative` (N, 2) in the camera frame at pose `current` (eq. 9–10)."""
        rel = np.asarray(relative, dtype=float)
        if rel.ndim == 1 and rel.shape == (2,):
            rel = rel[None, :]
        if rel.ndim != 2 or rel.shape[1] != 2 or rel.shape[0] == 0 or not np.all(np.isfinite(rel)):
            raise ValueError(f"relative: expected finite (N, 2), got shape {np.shape(relative)}")
        cur = np.asarray(current, dtype=float)
        if cur.shape not in ((2,), (rel.shape[0], 2)) or not np.all(np.isfinite(cur)):
            raise ValueError(
                f"current: expected finite (2,) or ({rel.shape[0]}, 2), got shape {cur.shape}"
            )
        world = self.arm.camera_to_world(rel, np.broadcast_to(cur, rel.shape))
        return self.solve(world, cur)

    # ------------------------------------------------------------ one target, compiled

    def _pack_kernel(self) -> tuple:
        """`kernel.solve_one`'s parameters and the network's layers as float64 arrays: the first
        layer (hidden, inputs + elbow), the hidden ones stacked (layers − 1, hidden, hidden), the
        output layer (4, hidden)."""
        p = np.zeros(kernel.N_PARAMS)
        p[kernel.L1], p[kernel.L2] = self._l1, self._l2
        p[kernel.R_MIN], p[kernel.R_MAX] = self._rmin, self._rmax
        p[kernel.W0], p[kernel.LAM_MAX2], p[kernel.REJECT2] = (
            self._w0,
            self._lam_max2,
            self._reject2,
        )
        p[kernel.TOL], p[kernel.STEPS] = self.tol, self.refine_steps
        p[kernel.DAMPING2], p[kernel.ACCEPT] = DAMPING * DAMPING, ACCEPT_TOL_M
        p[kernel.POLAR] = float(self.mlp.polar)
        p[kernel.SILU] = float(self.mlp.activation != "tanh")
        w, b = self.mlp.weights, self.mlp.biases
        hdim = w[0].shape[0]
        hidden_w = np.ascontiguousarray(
            np.stack(w[1:-1]) if len(w) > 2 else np.zeros((0, hdim, hdim))
        )
        hidden_b = np.ascontiguousarray(np.stack(b[1:-1]) if len(b) > 2 else np.zeros((0, hdim)))
        return (p, np.ascontiguousarray(w[0]), b[0].copy(), hidden_w, hidden_b,
                np.ascontiguousarray(w[-1]), b[-1].copy())  # fmt: skip

    def solve_point(
        self, x: float, y: float, current: tuple[float, float] | None = None
    ) -> tuple[float, float, float, float, bool, bool]:
        """One world target in plain floats, compiled (`kernel.solve_one`): (q1, q2, position
        error, the network's raw error, fallback, reachable); `current` picks the elbow. The
        caller checks that the values are finite."""
        c1, c2 = current if current is not None else (0.0, 0.0)
        elbow = self._elbow_for(None if current is None else c2)
        # floats whatever the caller passed: an int would compile the kernel again (seconds)
        return kernel.solve_one(
            *self._kernel_args,
            float(x), float(y), current is not None, float(c1), float(c2), float(elbow),
        )  # fmt: skip

    def _elbow_for(self, q2_current: float | None) -> int:
        if q2_current is None or len(self.branches) == 1:
            return self.branches[0]
        return 1 if _wrap(q2_current) >= 0 else -1

    def _solve_one(self, x: float, y: float, cur: np.ndarray | None) -> SolveResult:
        q1, q2, err, raw_err, fallback, reachable = self.solve_point(
            x, y, None if cur is None else (float(cur[0]), float(cur[1]))
        )
        return SolveResult(
            joint_positions=np.array([[q1, q2]]),
            reachable=np.array([reachable]),
            position_error_m=np.array([err]),
            raw_position_error_m=np.array([raw_err]),
            world_targets=np.array([[x, y]]),
            fallback=np.array([fallback]),
        )

    # ------------------------------------------------------------ a batch, vectorised

    def network_seed(self, goal: np.ndarray, elbow: np.ndarray) -> np.ndarray:
        """The network's joint angles (N, 2) for reachable world targets on the given branches."""
        r = np.hypot(goal[:, 0], goal[:, 1])
        return self._seed(goal[:, 0], goal[:, 1], r, elbow)

    def _seed(self, gx: np.ndarray, gy: np.ndarray, r: np.ndarray, elbow: np.ndarray) -> np.ndarray:
        if self.mlp.polar:
            feats = np.stack(
                [(2.0 * r - self._rmin - self._rmax) / (self._rmax - self._rmin), elbow], -1
            )
        else:
            feats = np.stack([gx / self._rmax, gy / self._rmax, elbow], -1)
        h = self.mlp.forward(feats)
        q1 = np.arctan2(h[:, 1], h[:, 0])
        if self.mlp.polar:
            q1 += np.arctan2(gy, gx)
        return np.stack([q1, np.arctan2(h[:, 3], h[:, 2])], -1)

    def _refine(
        self, q: np.ndarray, gx: np.ndarray, gy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """DLS steps (see SINGULAR_DAMPING) until every target is within `tol` or the steps run
        out; answers the angles, the error, and the network's (raw) error."""
        l1, l2 = self._l1, self._l2
        q1, q2 = q[:, 0].copy(), q[:, 1].copy()

        def trig(a1: np.ndarray, a2: np.ndarray):
            a12 = a1 + a2
            return np.sin(a1), np.cos(a1), np.sin(a12), np.cos(a12)

        def error(tx, ty, s1, c1, s12, c12):
            # squared errors while iterating (no sqrt per step); square roots at the end
            ex = tx - (l1 * c1 + l2 * c12)
            ey = ty - (l1 * s1 + l2 * s12)
            return ex, ey, ex * ex + ey * ey

        s1, c1, s12, c12 = trig(q1, q2)
        ex, ey, err = error(gx, gy, s1, c1, s12, c12)
        raw_err = np.sqrt(err)
        tol2 = self.tol * self.tol
        # Work on the targets still above tol, compacted (a few steps finish almost all).
        idx = np.flatnonzero(err > tol2)
        extra = np.zeros(idx.size)
        a1, a2 = q1[idx], q2[idx]
        ts1, tc1, ts12, tc12 = s1[idx], c1[idx], s12[idx], c12[idx]
        tex, tey, terr, tgx, tgy = ex[idx], ey[idx], err[idx], gx[idx], gy[idx]
        for _ in range(self.refine_steps):
            if idx.size == 0:
                break
            j12, j22 = -l2 * ts12, l2 * tc12
            j11, j21 = -l1 * ts1 + j12, l1 * tc1 + j22
            w = np.abs(j11 * j22 - j12 * j21)
            lam2 = (DAMPING * DAMPING) + extra
            near = w < self._w0
            if near.any():
                lam2 = lam2 + np.where(near, self._lam_max2 * (1.0 - w / self._w0) ** 2, 0.0)
            a11 = j11 * j11 + j12 * j12 + lam2
            a12 = j11 * j21 + j12 * j22
            a22 = j21 * j21 + j22 * j22 + lam2
            det = a11 * a22 - a12 * a12
            y0 = (a22 * tex - a12 * tey) / det
            y1 = (a11 * tey - a12 * tex) / det
            n1 = a1 + (j11 * y0 + j21 * y1)
            n2 = a2 + (j12 * y0 + j22 * y1)
            ns1, nc1, ns12, nc12 = trig(n1, n2)
            nex, ney, nerr = error(tgx, tgy, ns1, nc1, ns12, nc12)
            better = nerr < terr
            if better.all():
                a1, a2, ts1, tc1, ts12, tc12, tex, tey, terr = (
                    n1,
                    n2,
                    ns1,
                    nc1,
                    ns12,
                    nc12,
                    nex,
                    ney,
                    nerr,
                )
            else:
                a1, a2 = np.where(better, n1, a1), np.where(better, n2, a2)
                ts1, tc1 = np.where(better, ns1, ts1), np.where(better, nc1, tc1)
                ts12, tc12 = np.where(better, ns12, ts12), np.where(better, nc12, tc12)
                tex, tey, terr = (
                    np.where(better, nex, tex),
                    np.where(better, ney, tey),
                    np.where(better, nerr, terr),
                )
                extra = np.where(better, extra, np.maximum(10.0 * extra, self._reject2))
            done = terr <= tol2
            if done.any():
                d = idx[done]
                q1[d], q2[d], err[d] = a1[done], a2[done], terr[done]
                keep = ~done
                idx, extra = idx[keep], extra[keep]
                a1, a2, ts1, tc1, ts12, tc12 = (
                    a1[keep],
                    a2[keep],
                    ts1[keep],
                    tc1[keep],
                    ts12[keep],
                    tc12[keep],
                )
                tex, tey, terr, tgx, tgy = tex[keep], tey[keep], terr[keep], tgx[keep], tgy[keep]
        if idx.size:
            q1[idx], q2[idx], err[idx] = a1, a2, terr
        return np.stack([q1, q2], -1), np.sqrt(err), raw_err

    def _solve_batch(self, t: np.ndarray, cur: np.ndarray | None) -> SolveResult:
        n, block = t.shape[0], self.block_rows
        if n <= block:
            return self._solve_block(t, cur)
        per_row = cur is not None and cur.ndim == 2
        parts = [
            self._solve_block(t[s : s + block], cur[s : s + block] if per_row else cur)
            for s in range(0, n, block)
        ]
        return SolveResult(
            **{f: np.concatenate([getattr(p, f) for p in parts]) for f in _RESULT_FIELDS}
        )

    def _solve_block(self, t: np.ndarray, cur: np.ndarray | None) -> SolveResult:
        arm = self.arm
        n = t.shape[0]
        r = np.hypot(t[:, 0], t[:, 1])
        reachable = (r >= self._rmin - 1e-12) & (r <= self._rmax + 1e-12)
        rc = np.clip(r, self._rmin, self._rmax)
        gx, gy = t[:, 0], t[:, 1]
        moved = rc != r
        if moved.any():
            # the nearest reachable point, as `Planar2R.nearest_reachable` (origin → +x)
            safe = r > 1e-15
            scale = np.where(safe, rc / np.where(safe, r, 1.0), 0.0)
            gx = np.where(safe, gx * scale, rc)
            gy = gy * scale
        if cur is None or len(self.branches) == 1:
            elbow = np.full(n, float(self.branches[0]))
        else:
            c2 = np.broadcast_to(cur, (n, 2))[:, 1]
            elbow = np.where(wrap_angle(c2) >= 0, 1.0, -1.0)
        q0 = self._seed(gx, gy, rc, elbow)
        q, err, raw_err = self._refine(q0, gx, gy)
        q = wrap_angle(q)
        fallback = ~(err <= ACCEPT_TOL_M)
        goal = None
        if fallback.any():
            goal = np.stack([gx, gy], -1)
            fb = np.flatnonzero(fallback)
            branch = np.where(q[fb, 1] >= 0, 1.0, -1.0)
            q[fb] = arm.ik_analytic(goal[fb], branch)
            err[fb] = np.linalg.norm(arm.fk(q[fb]) - goal[fb], axis=-1)
        if cur is not None:
            c = np.broadcast_to(cur, (n, 2))
            mirror = arm.other_branch(q)
            swap = np.sum(wrap_angle(mirror - c) ** 2, axis=-1) < np.sum(
                wrap_angle(q - c) ** 2, axis=-1
            )
            if swap.any():
                goal = np.stack([gx, gy], -1) if goal is None else goal
                q[swap] = mirror[swap]
                err[swap] = np.linalg.norm(arm.fk(q[swap]) - goal[swap], axis=-1)
        return SolveResult(
            joint_positions=q,
            reachable=reachable,
            position_error_m=err,
            raw_position_error_m=raw_err,
            world_targets=t.copy(),
            fallback=fallback,
        )
