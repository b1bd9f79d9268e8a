"""Seeds from a library of configurations: those whose tip poses are nearest a target."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:  # spatial_ik imports this module
    from services.kinematics.spatial_ik import SpatialIK


class SeedLibrary:
    """Configurations drawn uniformly within the limits, with their tip poses: the configurations
    whose poses are nearest a target are seeds for it (restarts that already sit near a
    solution, unlike random ones). Distance |Δp|² + w·|ΔR|²_F (≈ |Δp|² + 2w·θ²), brute force."""

    CHUNK = 64
    ONE_BY_ONE = 8
    """Up to this many targets are looked up one by one in one compiled pass each
    (`nearest_rows`); more as matrix products in chunks of `CHUNK`."""

    # Its own random stream: a library drawn from the same stream as an evaluation's targets
    # would hold their exact answers (seed 0 is what benchmarks and tests reach for first).
    DEFAULT_SEED = 0x5EED_11B

    def __init__(
        self,
        ik: SpatialIK,  # only its fk_batch and limits
        size: int = 20_000,
        seed: int = DEFAULT_SEED,
        orientation_weight: float = 0.5,
    ) -> None:
        if size < 1:
            raise ValueError(f"size must be ≥ 1, got {size!r}")
        self.position_only = ik.rows == 3
        self.weight = math.sqrt(orientation_weight)
        self.q = np.random.default_rng(seed).uniform(ik.lower, ik.upper, (size, ik.dof))
        # float32: distances only rank candidates, and half the bytes is faster to scan
        self.features = self._features(ik.fk_batch(self.q)).astype(np.float32)
        self.norms = np.einsum("ni,ni->n", self.features, self.features)
        # |f − g|² − |f|² = −2 f·g + |g|²: one matrix product with [f, 1] gives every row's
        # ranking, with no further passes over the distance matrix before the argmin.
        self._ranking = np.ascontiguousarray(
            np.concatenate([-2.0 * self.features, self.norms[:, None]], axis=1).T
        )

    def _features(self, poses: np.ndarray) -> np.ndarray:
        if self.position_only:
            return np.ascontiguousarray(poses[:, :3, 3])
        return np.concatenate(
            [poses[:, :3, 3], self.weight * poses[:, :3, :3].reshape(-1, 9)], axis=1
        )

    def nearest(self, targets: np.ndarray, k: int = 4, rows: int | None = None) -> np.ndarray:
        """(M, k, dof): the k library configurations nearest each target (M, 4, 4), nearest first;
        among the first `rows` only when given (the configurations are drawn independently, so
        any prefix is itself a uniform library: a smaller one to scan)."""
        f = self._features(np.asarray(targets, dtype=float).reshape(-1, 4, 4)).astype(np.float32)
        rows = len(self.q) if rows is None else min(max(1, rows), len(self.q))
        k = min(k, rows)
        if len(f) <= self.ONE_BY_ONE:
            idx = np.empty((len(f), k), dtype=np.intp)
            for i in range(len(f)):
                nearest_rows(self._ranking, f[i], rows, idx[i])
            return self.q[idx]
        f = np.concatenate([f, np.ones((len(f), 1), np.float32)], axis=1)
        ranking = self._ranking[:, :rows]
        idx = np.empty((len(f), k), dtype=np.intp)
        for start in range(0, len(f), self.CHUNK):  # bounded distance matrices (≤ 5 MB)
            d = f[start : start + self.CHUNK] @ ranking
            at = np.arange(len(d))
            # k passes of argmin: for small k ~50× faster than np.argpartition here
            for j in range(k):
                idx[start + at, j] = best = np.argmin(d, axis=1)
                d[at, best] = np.inf
        return self.q[idx]


@njit(cache=True, fastmath=True)
def nearest_rows(ranking, f, rows, idx_out):
    """The len(idx_out) library rows among the first `rows` nearest a target's features f (F,),
    nearest first, into idx_out, from the library's `_ranking` (F + 1, N): |f_r − f|² − |f|²
    = −2 f_r·f + |f_r|² for every row in whole-row array operations (which numba vectorises;
    a loop over the rows' features did not), then one pass keeping the best sorted by
    insertion. One target's lookup costs ~8 µs this way (4,096 rows), where the matrix product
    and k passes of argmin cost ~35 µs back to back at k = 4 and ~95 µs at k = 16, mostly
    Python's per-operation overhead and the passes."""
    k = idx_out.shape[0]
    width = f.shape[0]
    d = ranking[width, :rows].copy()
    for c in range(width):
        d += ranking[c, :rows] * f[c]
    best = np.full(k, np.inf, dtype=np.float32)
    for r in range(rows):
        x = d[r]
        if x < best[k - 1]:
            j = k - 1
            while j > 0 and best[j - 1] > x:
                best[j] = best[j - 1]
                idx_out[j] = idx_out[j - 1]
                j -= 1
            best[j] = x
            idx_out[j] = r
