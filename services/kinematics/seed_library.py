"""Seeds from a library of configurations: those whose tip poses are nearest a target."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # spatial_ik imports this module
    from services.kinematics.spatial_ik import SpatialIK


class SeedLibrary:
    """Configurations drawn uniformly within the limits, with their tip poses: the configurations
    whose poses are nearest a target are seeds for it (restarts that already sit near a
    solution, unlike random ones). Distance |Δp|² + w·|ΔR|²_F (≈ |Δp|² + 2w·θ²), brute force."""

    CHUNK = 64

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
        f = np.concatenate([f, np.ones((len(f), 1), np.float32)], axis=1)
        ranking = self._ranking if rows is None else self._ranking[:, : max(1, rows)]
        k = min(k, ranking.shape[1])
        idx = np.empty((len(f), k), dtype=np.intp)
        for start in range(0, len(f), self.CHUNK):  # bounded distance matrices (≤ 5 MB)
            d = f[start : start + self.CHUNK] @ ranking
            at = np.arange(len(d))
            # k passes of argmin: for small k ~50× faster than np.argpartition here
            for j in range(k):
                idx[start + at, j] = best = np.argmin(d, axis=1)
                d[at, best] = np.inf
        return self.q[idx]
