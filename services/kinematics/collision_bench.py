"""How long a collision check takes: µs per configuration of the bundled 7-joint arms with self,
table and five obstacles, one call per configuration and in one batch (one thread).

    .venv/bin/python -m services.kinematics.collision_bench [--n 20000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from services.kinematics import arms
from services.kinematics.collision import CollisionChecker, CollisionModel
from services.kinematics.collision_scene import Obstacle, Scene

FIVE_OBSTACLES = (
    Obstacle.box("box", [0.5, 0.2, 0.3], [0.2, 0.3, 0.2]),
    Obstacle.sphere("ball", [-0.3, 0.4, 0.5], 0.12),
    Obstacle.cylinder("post", [0.2, -0.5, 0.25], 0.08, 0.5),
    Obstacle.box("shelf", [-0.4, -0.3, 0.6], [0.1, 0.4, 0.2], [0.0, 0.3826834, 0.0, 0.9238795]),
    Obstacle.cylinder("bar", [0.0, 0.5, 0.8], 0.05, 0.4, [0.7071068, 0.0, 0.0, 0.7071068]),
)
"""Five obstacles around the bundled arms' workspace (base frame, metres)."""


def measure(name: str, n: int, seed: int = 0) -> dict:
    """µs per configuration (single calls, a batch), over n configurations uniform in the limits."""
    t0 = time.perf_counter()
    model = CollisionModel.for_arm(arms.get(name))
    build_s = time.perf_counter() - t0
    checker = CollisionChecker(model, Scene(FIVE_OBSTACLES))
    rng = np.random.default_rng(seed)
    Q = rng.uniform(model.chain.lower, model.chain.upper, size=(n, model.chain.dof))
    checker.free_batch(Q[:10])  # compiled or loaded from numba's cache before timing
    checker.free(Q[0])
    t0 = time.perf_counter()
    free = checker.free_batch(Q)
    batch = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    for q in Q:
        checker.free(q)
    single = (time.perf_counter() - t0) / n * 1e6
    # The worst case: configurations that are free, where no early exit cuts the work short.
    Qf = Q[free]
    t0 = time.perf_counter()
    checker.free_batch(Qf)
    batch_free = (time.perf_counter() - t0) / max(1, len(Qf)) * 1e6
    return {
        "arm": name,
        "capsules": int(model.packed.caps.shape[0]),
        "enabled_pairs": len(model.enabled_pairs),
        "capsule_pairs": int(checker.capsule_pairs),
        "build_s": round(build_s, 2),
        "free_fraction": round(float(free.mean()), 3),
        "single_us": round(single, 2),
        "batch_us": round(batch, 2),
        "batch_free_only_us": round(batch_free, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20_000)
    args = parser.parse_args()
    for name in ("kuka_iiwa", "franka_panda"):
        print(measure(name, args.n))


if __name__ == "__main__":
    main()
