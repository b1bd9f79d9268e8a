"""Collision-free IK: our several-solution solve with the collision checker against TRAC-IK with
rejection, on poses that have a collision-free solution.

    python -m bench.ik_collision [--arms kuka_iiwa franka_panda] [--n 300] [--train-budget 300]

For each arm, a seeded cell of five obstacles (boxes, spheres and cylinders, in the arm's reach,
none touching the mid-limit pose) and the table; `n` random configurations that touch nothing
(the checker `services.kinematics.collision`, self + table + obstacles) give the poses, so each
pose has a collision-free solution. Then, per pose, in turn:

- ours, `solutions: 1` and `solutions: 8` with the check (`solve_poses(..., is_free=...)`, the
  path `/infer` with `avoid_collisions` takes): solved means reached within 1e-5 m / 1e-5 rad
  and collision-free by the same checker;
- TRAC-IK (pytracik, Speed, 5 ms a call) with rejection: from the mid-limit pose, then from
  random seeds, until an answer the checker finds free or the pose's time budget (default 20 ms)
  is spent;
- a dense reference on the first `--reference-n` poses: 512 random seeds refined, the free ones
  made distinct with the same grain (`branches.DISTINCT_RAD`); coverage is how many of
  min(8, reference) our `solutions: 8` found.

Medians per pose, single thread. Writes bench/results/ik_collision.{json,md}.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from bench.common import cpu_model, machine, md_table
from bench.ik_spatial import rotation_to_quaternion, seed_model, write_report

RESULTS = Path(__file__).parent / "results"
TOL = 1e-5
TRACIK_BUDGET_S = 0.020


def make_cell(chain, model, rng, count: int = 5):
    """Five obstacles in the arm's reach (0.25–0.8 m out, 0–0.9 m up), none touching the
    mid-limit pose."""
    from services.kinematics.collision import CollisionChecker, Scene
    from services.kinematics.collision_scene import Obstacle

    mid = chain.mid_pose()
    obstacles: list = []
    while len(obstacles) < count:
        r, a = rng.uniform(0.25, 0.8), rng.uniform(-np.pi, np.pi)
        position = [r * np.cos(a), r * np.sin(a), rng.uniform(0.05, 0.9)]
        kind = ("box", "sphere", "cylinder")[len(obstacles) % 3]
        name = f"o{len(obstacles)}"
        if kind == "box":
            candidate = Obstacle.box(name, position, rng.uniform(0.05, 0.15, 3))
        elif kind == "sphere":
            candidate = Obstacle.sphere(name, position, rng.uniform(0.03, 0.08))
        else:
            candidate = Obstacle.cylinder(
                name, position, rng.uniform(0.02, 0.05), rng.uniform(0.1, 0.3)
            )
        trial = CollisionChecker(model, Scene(obstacles=(*obstacles, candidate)))
        if trial.free(mid):
            obstacles.append(candidate)
    return CollisionChecker(model, Scene(obstacles=tuple(obstacles))), obstacles


def free_configurations(chain, checker, n: int, rng) -> np.ndarray:
    out = []
    while sum(len(o) for o in out) < n:
        q = rng.uniform(chain.lower, chain.upper, (4 * n, chain.dof))
        out.append(q[checker.free_batch(q)])
    return np.concatenate(out)[:n]


def poses_of(chain, q):
    from services.common.messages import Pose

    tips = chain.fk(q)
    return tips, [
        Pose(position=t[:3, 3].tolist(), orientation=rotation_to_quaternion(t[:3, :3]))
        for t in tips
    ]


def reached(chain, target, q) -> bool:
    from services.kinematics.pose_error import pose_error_norms

    ep, er = pose_error_norms(target, chain.fk(np.asarray(q)))
    return bool(ep <= TOL and er <= TOL)


def run_ours(solver, chain, checker, targets, poses, k: int) -> dict:
    from services.pinn.spatial import solve_poses

    times, solved, found = [], [], []
    for target, pose in zip(targets, poses):
        start = time.perf_counter()
        answer = solve_poses(solver, [pose], solutions=k, is_free=checker.free_batch)
        times.append(time.perf_counter() - start)
        q = answer.joint_positions[0]
        solved.append(bool(answer.solved[0]) and reached(chain, target, q) and checker.free(q))
        found.append(answer.solutions[0].q if answer.solutions else np.empty((0, chain.dof)))
    return {
        "solved": float(np.mean(solved)),
        "median_ms": float(np.median(times) * 1e3),
        "p99_ms": float(np.percentile(times, 99) * 1e3),
        "distinct_median": float(np.median([len(f) for f in found])),
        "_found": found,
    }


def run_tracik(urdf_text: str, chain, checker, targets, budget_s: float, rng) -> dict:
    try:
        import pytracik
    except Exception as exc:  # noqa: BLE001 - a peer that does not install is reported
        return {"installed": False, "error": repr(exc)}
    solver = pytracik.TRAC_IK(
        chain.root, chain.tip, urdf_text, 0.005, TOL / 3**0.5, pytracik.SolveType.Speed
    )
    pytracik.set_joint_limits(
        solver, [float(v) for v in chain.lower], [float(v) for v in chain.upper]
    )
    times, solved, calls = [], [], []
    for target in targets:
        qx, qy, qz, qw = rotation_to_quaternion(target[:3, :3])
        x, y, z = (float(v) for v in target[:3, 3])
        seed, n, ok = chain.mid_pose(), 0, False
        start = time.perf_counter()
        while time.perf_counter() - start < budget_s:
            r = pytracik.ik(solver, seed, x, y, z, qx, qy, qz, qw)
            n += 1
            if r[0] >= 0:
                q = np.asarray(r[1:], dtype=float)
                if reached(chain, target, q) and checker.free(q):
                    ok = True
                    break
            seed = rng.uniform(chain.lower, chain.upper)
        times.append(time.perf_counter() - start)
        solved.append(ok)
        calls.append(n)
    return {
        "installed": True,
        "solved": float(np.mean(solved)),
        "median_ms": float(np.median(times) * 1e3),
        "p99_ms": float(np.percentile(times, 99) * 1e3),
        "calls_median": float(np.median(calls)),
        "budget_ms": budget_s * 1e3,
    }


def dense_reference(solver, checker, targets, ours_found, seeds: int = 512) -> dict:
    from services.pinn.spatial.branches import distinct

    ik, chain = solver.ik, solver.model.chain
    rng = np.random.default_rng(1)
    coverage, reference = [], []
    for target, found in zip(targets, ours_found):
        start = rng.uniform(ik.lower, ik.upper, (seeds, ik.dof))
        q, ok, *_ = ik._batch_refine(np.repeat(target[None], seeds, axis=0), start)
        q = q[ok]
        q = q[checker.free_batch(q)] if len(q) else q
        ref = distinct(chain, q, np.arange(len(q)), 10_000) if len(q) else []
        reference.append(len(ref))
        want = min(8, len(ref))
        if want:
            coverage.append(min(len(found), want) / want)
    return {
        "poses": len(targets),
        "seeds": seeds,
        "reference_distinct_median": float(np.median(reference)) if reference else 0.0,
        "coverage_of_min8": float(np.mean(coverage)) if coverage else None,
    }


def bench_arm(arm: str, args, log) -> dict:
    from services.kinematics import arms
    from services.kinematics.collision import CollisionModel
    from services.kinematics.urdf import bundled_urdf_path
    from services.pinn.spatial import SpatialSolver

    model, _metrics, cached = seed_model(arm, args.models_dir, args.train_budget, False, log)
    solver = SpatialSolver(model)
    chain = model.chain
    collision = CollisionModel.for_arm(arms.get(arm))
    rng = np.random.default_rng(args.seed)
    checker, obstacles = make_cell(chain, collision, rng)
    q = free_configurations(chain, checker, args.n, rng)
    targets, poses = poses_of(chain, q)
    log(f"  {arm}: {len(obstacles)} obstacles, {len(q)} poses of free configurations")
    one = run_ours(solver, chain, checker, targets, poses, 1)
    log(f"  ours k=1: {one['solved']:.2%}, median {one['median_ms']:.3f} ms")
    eight = run_ours(solver, chain, checker, targets, poses, 8)
    log(f"  ours k=8: {eight['solved']:.2%}, median {eight['median_ms']:.3f} ms")
    trac = run_tracik(
        bundled_urdf_path(arm).read_text(), chain, checker, targets, args.tracik_budget, rng
    )
    if trac.get("installed"):
        log(f"  trac-ik + rejection: {trac['solved']:.2%}, median {trac['median_ms']:.3f} ms")
    m = args.reference_n
    reference = dense_reference(solver, checker, targets[:m], eight["_found"][:m])
    log(f"  coverage of the dense reference: {reference['coverage_of_min8']}")
    for r in (one, eight):
        r.pop("_found")
    return {
        "obstacles": [vars(o) for o in obstacles],
        "poses": len(q),
        "model_cached": cached,
        "ours_k1": one,
        "ours_k8": eight,
        "trac_ik_rejection": trac,
        "reference": reference,
        "collision_pairs_checked": len(collision.enabled_pairs),
    }


def markdown(report: dict) -> str:
    env = report["environment"]
    lines = [
        "# Collision-free IK (`python -m bench.ik_collision`)",
        "",
        f"{env['cpu']}, {env['cpus']} CPUs, single thread; load {env['load_average_1min']}.",
        "Poses of random collision-free configurations among five obstacles and the table;",
        "solved = within 1e-5 m / 1e-5 rad and free by the same checker.",
        "",
    ]
    rows = []
    for arm, r in report["arms"].items():
        t = r["trac_ik_rejection"]
        trac = (
            [f"{t['solved']:.2%}", f"{t['median_ms']:.3f} ms"] if t.get("installed") else ["—"] * 2
        )
        cov = r["reference"]["coverage_of_min8"]
        one, eight = r["ours_k1"], r["ours_k8"]
        rows.append(
            [arm, f"{one['solved']:.2%}", f"{one['median_ms']:.3f} ms", f"{eight['solved']:.2%}"]
            + [f"{eight['median_ms']:.3f} ms", f"{eight['distinct_median']:.0f}", *trac]
            + ["—" if cov is None else f"{cov:.1%}"]
        )
    head = ["arm", "ours k=1 solved", "k=1 median", "ours k=8 solved", "k=8 median"]
    head += ["distinct (k=8)", "TRAC-IK + rejection solved", "its median"]
    head += ["coverage of dense reference"]
    lines += [
        md_table(head, rows),
        "",
        (
            f"TRAC-IK's budget per pose: {report['settings']['tracik_budget_ms']:.0f} ms (Speed mode, "
            "5 ms a call, re-seeded at random until free). Seed models trained "
            f"{report['settings']['train_budget_s']:.0f} s per arm."
        ),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", nargs="+", default=["kuka_iiwa", "franka_panda"])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--reference-n", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--train-budget", type=float, default=300.0)
    parser.add_argument("--tracik-budget", type=float, default=TRACIK_BUDGET_S)
    parser.add_argument("--models-dir", type=Path, default=Path("out/models/spatial"))
    parser.add_argument("--json", type=Path, default=RESULTS / "ik_collision.json")
    parser.add_argument("--md", type=Path, default=RESULTS / "ik_collision.md")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    load = os.getloadavg()

    def log(message: str) -> None:
        print(message, flush=True)

    report = {
        "environment": {**machine(load), "cpu": cpu_model()},
        "settings": {
            "n": args.n,
            "tracik_budget_ms": args.tracik_budget * 1e3,
            "train_budget_s": args.train_budget,
            "seed": args.seed,
        },
        "arms": {},
    }
    for arm in args.arms:
        log(f"{arm}:")
        report["arms"][arm] = bench_arm(arm, args, log)
    write_report(report, args.json, args.md, markdown, log)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
