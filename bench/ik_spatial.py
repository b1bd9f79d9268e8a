"""Spatial-arm IK: the PINN + damped least squares against other solvers, on the same poses.

    python -m bench.ik_spatial [--n 10000] [--arms kuka_iiwa franka_panda] [--json FILE]

For each arm (PyBullet's bundled kuka_iiwa and franka_panda URDFs): N reachable poses, the FK of
configurations drawn uniformly within the joint limits. Every solver starts from the mid-limit
pose. A pose counts as solved when the returned joints are within the limits and put the tip
within 1e-5 m and 1e-5 rad of it, measured by the reference FK (`SerialChain.fk`, which agrees
with PyBullet's double-precision link state to ~1e-15). Times are per pose, wall clock, failures
included; "batch" is one call on all N poses (network inference included).

Solvers:
- `pinn+dls`: the spatial PINN's seeds refined by DLS within limits (`SpatialSolver.solve`,
  lean single-pose path), and `pinn+dls batch` (`SpatialSolver.solve_batch`, vectorised). Seed
  order: the network's best-scored head; if that fails, nearest-pose configurations from a
  20,000-sample library of the joint space; then the other heads; then random restarts.
- `dls (mid seed)`: the same DLS without the network: from the mid-limit pose, then random
  restarts — what the network's seeds are worth; timed in turn with `pinn+dls`, target by
  target, so that the machine's drift over the run falls on both alike.
  `pinn+dls batch (2 threads)` is the same batch with torch's pass and the attempts on two threads.
- `pinn raw`: the network alone (the head its score ranks first), unrefined: the first stage.
- `pinn two-stage raw`: that head, then the local network once from it (`SpatialPinn.two_stage`);
  unrefined, but the local network's input includes one damped least-squares step from the head
  (a Jacobian-based step, not an iterative solver), and its label says so.
- PyBullet `calculateInverseKinematics` (joints reset to mid-limit before each call; default
  20 iterations, and 1000 iterations at residual 1e-10), ikpy (`inverse_kinematics_frame`,
  orientation_mode "all") and the Robotics Toolbox's `ik_LM` (tol = ½·(1e-5)², joint_limits)
  when they import; they are not project dependencies: the bench looks for them in
  `--benchdeps` (a `pip install --target` folder, appended to sys.path here only).

The trained seed model is cached under `--models-dir` (out/, never committed) and reused when
its chain and training config match; `--retrain` forces a new one. Writes the JSON and
`bench/results/ik_spatial.md`.
"""

from __future__ import annotations

import os

# numpy's OpenBLAS would start a thread per core for the library search and the seeder's
# products; on this shared 2-core box those threads spin against the other processes (the
# library lookup for 950 poses took 0.02 s single-threaded and 0.07–0.24 s threaded). One
# thread, like torch's. Set before numpy loads OpenBLAS; an explicit setting is kept.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import functools
import json
import math
import platform
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.common import cpu_model, md_table

RESULTS = Path(__file__).resolve().parent / "results"
TOL = 1e-5
LOCAL_MOVE_M, LOCAL_TURN_RAD = 0.05, 0.2  # as services.pinn.spatial.local (imported late: torch)
REFERENCES = {
    "kuka_iiwa": "TRAC-IK: 99.84 % in 0.31 ms (published)",
    "franka_panda": "TRAC-IK: 99.70 % in 0.38 ms; IKFlow ≈ 6.8 mm unrefined (published)",
}
TARGETS = {"solve_rate": 0.999, "median_ms": 0.3, "batch_10k_s": 0.5}
# The seed model the bench trains (or reuses from --models-dir): time-bound (the step count is
# only a cap); a third of the budget goes to the local mode. 192 wide, not 256 or 384: one pose's
# pass over the weights is memory-bound and was most of a solve's time once the refinement was
# compiled (Panda, one pose: 384×4 with 16 heads 80 µs, 128×3 with 8 heads 21 µs, loaded box).
BATCH_THREADS = 2  # the batch also runs on this many threads (torch's pass, numba's attempts)
TWO_STAGE = "pinn two-stage raw"
LABELS = {
    "pinn raw": "pinn raw (first stage: the picked head)",
    TWO_STAGE: "pinn two-stage raw (head → local net; its input: one damped step)",
    "pinn local raw": "pinn local raw (its input: one damped step)",
}
SEED_MODEL = {"hidden": 192, "layers": 3, "heads": 12, "steps": 200_000, "local_share": 1 / 3}


# ---------------------------------------------------------------------------- helpers


def rotation_to_quaternion(r: np.ndarray) -> list[float]:
    """(x, y, z, w), PyBullet's order."""
    t = np.trace(r)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    i = int(np.argmax(np.diag(r)))
    if i == 0:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        return [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    if i == 1:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        return [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
    return [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]


def urdf_joint_path(urdf: Path, tip: str) -> list[tuple[str, str]]:
    """(joint name, type) from the root link to `tip`, fixed joints included."""
    robot = ET.parse(str(urdf)).getroot()
    by_child = {j.find("child").get("link"): j for j in robot.findall("joint")}
    path, link = [], tip
    while link in by_child:
        j = by_child[link]
        path.append((j.get("name"), j.get("type")))
        link = j.find("parent").get("link")
    return path[::-1]


def _child_link(urdf: Path, joint: str) -> str:
    robot = ET.parse(str(urdf)).getroot()
    return next(
        j.find("child").get("link") for j in robot.findall("joint") if j.get("name") == joint
    )


def _version(module: str) -> str | None:
    try:
        return __import__(module).__version__
    except ImportError:
        return None


def summarise(
    chain, targets, q, times_s, extra: dict | None = None, position_only: bool = False
) -> dict:
    """Solve rate, times and errors of one solver's answers (`position_only`: the orientation is
    reported, not required)."""
    from services.kinematics.spatial_ik import pose_error_norms

    q = np.asarray(q, dtype=float)
    pos, rot = pose_error_norms(targets, chain.fk(q))
    inside = chain.within_limits(q)
    ok = inside & (pos <= TOL) & ((rot <= TOL) | position_only)
    times_ms = np.asarray(times_s, dtype=float) * 1e3
    out = {
        "n": len(targets),
        "solve_rate": float(ok.mean()),
        "within_limits": float(inside.mean()),
        "median_ms": float(np.median(times_ms)) if times_ms.size else None,
        "mean_ms": float(np.mean(times_ms)) if times_ms.size else None,
        "p99_ms": float(np.percentile(times_ms, 99)) if times_ms.size else None,
        "position_error_median_m": float(np.median(pos)),
        "position_error_mean_m": float(np.mean(pos)),
        "position_error_max_solved_m": float(pos[ok].max()) if ok.any() else None,
        "orientation_error_median_rad": float(np.median(rot)),
        "orientation_error_mean_rad": float(np.mean(rot)),
        "orientation_error_max_solved_rad": float(rot[ok].max()) if ok.any() else None,
    }
    out.update(extra or {})
    return out


# ---------------------------------------------------------------------------- our solvers


def seed_model(arm: str, models_dir: Path, budget_s: float, retrain: bool, log):
    from services.pinn.spatial import SpatialTrainConfig, load_spatial, save_spatial, train_spatial

    config = SpatialTrainConfig(arm=arm, time_budget_s=budget_s, **SEED_MODEL)
    folder = (
        models_dir
        / f"{arm}-full-h{config.hidden}x{config.layers}-k{config.heads}-w{int(config.wrist)}-a{int(config.arm_frame)}-l{int(config.local)}-b{budget_s:.0f}-s{config.seed}"
    )
    if folder.exists() and not retrain:
        try:
            model, meta = load_spatial(folder)
            if meta.get("config") == asdict(config):
                log(f"  seed model: cached {folder}")
                return model, meta["metrics"], True
        except ValueError as exc:
            log(f"  cached model unusable ({exc}); retraining")
    log(f"  training the seed model ({budget_s:.0f} s budget, 1 thread)")
    result = train_spatial(config)
    save_spatial(result.model, folder, config, result.metrics)
    return result.model, result.metrics, False


def library_solve(ik, library, target, k: int, mid, rng):
    """The seed library alone: its k nearest-pose seeds through the same compiled refinement as
    the network's (one call), then random restarts."""
    from services.kinematics.kernel_layout import flat_targets

    first = ik.first_converged(flat_targets(target[None])[0], library.nearest(target[None], k)[0])
    if first.ok:
        return first
    more = ik.solve(target, (), mid, rng=rng)
    more.attempts += first.attempts
    return more


def run_batch(solver, chain, targets, q0s, rng_seed: int, position_only: bool = False) -> dict:
    """`solve_batch` on all poses: a warm-up, then three runs (the median reported)."""
    solver.solve_batch(
        targets[:300], None if q0s is None else q0s[:300], rng=np.random.default_rng(0)
    )
    runs = []
    for _ in range(3):
        start = time.perf_counter()
        batch = solver.solve_batch(targets, q0s, rng=np.random.default_rng(rng_seed))
        runs.append(time.perf_counter() - start)
    elapsed = float(np.median(runs))
    return summarise(
        chain, targets, batch.q, [],
        {"batch_s": elapsed, "batch_runs_s": runs, "per_pose_ms": elapsed / len(targets) * 1e3,
         "threads": solver.batch_threads, "rounds_of_last_run": batch.stats["solved_by_round"]},
        position_only,
    )  # fmt: skip


def run_local(model, q0s, targets, rng_seed: int, log) -> dict:
    """The local mode's question (current joints + a pose ≤ 5 cm / 0.2 rad away): the network
    alone, the network + refinement (single pose and batch), and DLS from the current joints."""
    from services.kinematics.spatial_ik import SpatialIK
    from services.pinn.spatial import SpatialSolver

    chain = model.chain
    solver = SpatialSolver(model)
    out = {}
    for t, q0 in zip(targets[:50], q0s[:50]):  # warm-up
        solver.solve_near(t, q0, rng=np.random.default_rng(0))
    rng = np.random.default_rng(rng_seed)
    qs, times, attempts = [], [], []
    for t, q0 in zip(targets, q0s):
        start = time.perf_counter()
        s = solver.solve_near(t, q0, rng=rng)
        times.append(time.perf_counter() - start)
        qs.append(s.q)
        attempts.append(s.attempts)
    out["pinn local+dls"] = summarise(
        chain,
        targets,
        np.stack(qs),
        times,
        {"first_seed_solved": float(np.mean(np.array(attempts) == 1))},
    )
    log(
        f"  local pinn+dls: {out['pinn local+dls']['solve_rate']:.4%}, median {out['pinn local+dls']['median_ms']:.3f} ms"
    )
    out["pinn local+dls batch"] = run_batch(solver, chain, targets, q0s, rng_seed)
    start = time.perf_counter()
    raw = model.local.predict(q0s, targets)
    out["pinn local raw"] = summarise(
        chain, targets, raw, [], {"batch_s": time.perf_counter() - start}
    )
    start_pos, start_rot = pose_errors(chain, targets, q0s)
    out["pinn local raw"].update(
        {
            "move_median_m": float(np.median(start_pos)),
            "turn_median_rad": float(np.median(start_rot)),
        }
    )
    ik = SpatialIK(chain)
    rng = np.random.default_rng(rng_seed)
    qs, times = [], []
    for t, q0 in zip(targets, q0s):
        start = time.perf_counter()
        s = ik.solve(t, [q0], q0, rng=rng)
        times.append(time.perf_counter() - start)
        qs.append(s.q)
    out["dls (from current)"] = summarise(chain, targets, np.stack(qs), times)
    log(
        f"  local dls from current: {out['dls (from current)']['solve_rate']:.4%}, median {out['dls (from current)']['median_ms']:.3f} ms"
    )
    return out


def pose_errors(chain, targets, q):
    from services.kinematics.spatial_ik import pose_error_norms

    return pose_error_norms(targets, chain.fk(np.asarray(q, dtype=float)))


TURN_BLOCK = 250
"""Targets timed in a row by one solver before the other takes its turn (`run_ours`)."""


def run_ours(model, targets, configurations, rng_seed: int, log) -> dict:
    import torch

    from services.kinematics.spatial_ik import DLSOptions, SpatialIK, pose_error_norms
    from services.pinn.spatial import SpatialSolver

    torch.set_num_threads(1)
    chain = model.chain
    mid = chain.mid_pose()
    solver = SpatialSolver(model)
    out = {}
    only = model.position_only

    judge = functools.partial(summarise, position_only=only)  # a position-only model: positions

    # The seed library must not hold the answers: it draws from its own random stream.
    overlap = len(
        {row.tobytes() for row in solver.library.q} & {row.tobytes() for row in configurations}
    )
    if overlap:
        raise RuntimeError(
            f"the seed library holds {overlap} of the benchmark's own configurations"
        )

    # warm-up: first calls pay for allocations and caches, not for the algorithm
    for t in targets[:50]:
        solver.solve(t, mid, rng=np.random.default_rng(0))

    # pinn+dls and the same refinement from the mid-limit seed, timed in turn, a block of
    # `TURN_BLOCK` targets each (which goes first alternates): this machine's speed drifts by
    # tens of per cent over a run, and the ratio of the two is what the goal is about, so both see
    # the same drift; in blocks, not target by target, so that each runs with its own data in
    # the caches as a service calling it does (one by one, the iiwa's ratio rose 0.54 -> 0.80).
    ik = SpatialIK(chain, DLSOptions(position_only=only))
    for t in targets[:50]:
        ik.solve(t, [mid], mid, rng=np.random.default_rng(0))
    rng, mid_rng = np.random.default_rng(rng_seed), np.random.default_rng(rng_seed)
    qs, times, attempts = [], [], []
    mid_qs, mid_times = [], []

    def ours(t):
        start = time.perf_counter()
        s = solver.solve(t, mid, rng=rng)
        times.append(time.perf_counter() - start)
        qs.append(s.q)
        attempts.append(s.attempts)

    def from_mid(t):
        start = time.perf_counter()
        s = ik.solve(t, [mid], mid, rng=mid_rng)
        mid_times.append(time.perf_counter() - start)
        mid_qs.append(s.q)

    for i, start_at in enumerate(range(0, len(targets), TURN_BLOCK)):
        block = targets[start_at : start_at + TURN_BLOCK]
        for run in (ours, from_mid) if i % 2 == 0 else (from_mid, ours):
            for t in block:
                run(t)
    attempts = np.array(attempts)
    out["pinn+dls"] = judge(
        chain,
        targets,
        np.stack(qs),
        times,
        {"first_seed_solved": float(np.mean(attempts == 1)), "max_attempts": int(attempts.max())},
    )
    log(
        f"  pinn+dls: {out['pinn+dls']['solve_rate']:.4%}, median {out['pinn+dls']['median_ms']:.3f} ms"
    )

    for threads, label in (
        (1, "pinn+dls batch"),
        (BATCH_THREADS, f"pinn+dls batch ({BATCH_THREADS} threads)"),
    ):
        out[label] = run_batch(
            SpatialSolver(model, batch_threads=threads), chain, targets, None, rng_seed, only
        )
        log(
            f"  {label}: {out[label]['solve_rate']:.4%} in {out[label]['batch_s']:.3f} s (runs {', '.join(f'{r:.3f}' for r in out[label]['batch_runs_s'])})"
        )
    out["pinn+dls batch"]["rounds"] = out["pinn+dls batch"].pop("rounds_of_last_run")

    start = time.perf_counter()
    seeds, score = model.seeds(targets)
    seed_s = time.perf_counter() - start
    rows = np.arange(len(targets))
    ranked = np.argmin(score, axis=1)
    pos, rot = pose_error_norms(targets[:, None], chain.fk(seeds))
    cost = pos**2 + rot**2
    best = np.argmin(cost, axis=1)
    per_head = {
        "per_head_position_error_median_m": [float(v) for v in np.median(pos, axis=0)],
        "per_head_orientation_error_median_rad": [float(v) for v in np.median(rot, axis=0)],
        "per_head_picked": [
            float(v) for v in np.bincount(ranked, minlength=seeds.shape[1]) / len(ranked)
        ],
    }
    out["pinn raw"] = judge(
        chain,
        targets,
        seeds[rows, ranked],
        [],
        {
            "batch_s": seed_s,
            "best_head_position_error_median_m": float(np.median(pos[rows, best])),
            "best_head_orientation_error_median_rad": float(np.median(rot[rows, best])),
            "heads": int(seeds.shape[1]),
            **per_head,
        },
    )

    if model.local is not None:
        # the picked head, then the local network once from it: its input includes one damped
        # least-squares step from the head (a Jacobian-based step, not an iterative solver)
        start = time.perf_counter()
        two = model.two_stage(targets)
        out[TWO_STAGE] = judge(chain, targets, two, [], {"batch_s": time.perf_counter() - start})

    out["dls (mid seed)"] = judge(chain, targets, np.stack(mid_qs), mid_times)
    log(
        f"  dls (mid seed): {out['dls (mid seed)']['solve_rate']:.4%}, median {out['dls (mid seed)']['median_ms']:.3f} ms"
    )

    # The library alone (no network): its nearest-pose seeds first, for every pose.
    library = solver.library
    rng = np.random.default_rng(rng_seed)
    qs, times, attempts = [], [], []
    for t in targets:
        start = time.perf_counter()
        s = library_solve(ik, library, t, solver.library_seeds, mid, rng)
        times.append(time.perf_counter() - start)
        qs.append(s.q)
        attempts.append(s.attempts)
    out["library+dls (no network)"] = judge(
        chain,
        targets,
        np.stack(qs),
        times,
        {"first_seed_solved": float(np.mean(np.array(attempts) == 1))},
    )
    log(
        f"  library+dls: {out['library+dls (no network)']['solve_rate']:.4%}, median {out['library+dls (no network)']['median_ms']:.3f} ms"
    )
    return out


# ---------------------------------------------------------------------------- other solvers


def run_pybullet(arm: str, chain, targets, log) -> dict:
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

    from services.kinematics.urdf import bundled_urdf_path

    out = {}
    bc = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        body = bc.loadURDF(str(bundled_urdf_path(arm)), useFixedBase=True)
        info = [bc.getJointInfo(body, j) for j in range(bc.getNumJoints(body))]
        link_index = {i[12].decode(): i[0] for i in info}
        movable = [i[0] for i in info if i[2] != pybullet.JOINT_FIXED]
        names = [info[m][1].decode() for m in movable]
        cols = [names.index(n) for n in chain.joint_names]
        mid_full = [0.5 * (info[m][8] + info[m][9]) for m in movable]
        tip = link_index[chain.tip]
        # currentPositions= is not used: with it PyBullet 3.2.7 returns off-target answers (~0.1 m
        # on the iiwa even when started at the solution); the joint state is reset instead.
        for label, kwargs in (
            ("pybullet (20 it)", {}),
            ("pybullet (1000 it)", {"maxNumIterations": 1000, "residualThreshold": 1e-10}),
        ):
            qs, times = [], []
            for t in targets:
                for m, v in zip(movable, mid_full):
                    bc.resetJointState(body, m, v)
                position, orientation = list(t[:3, 3]), rotation_to_quaternion(t[:3, :3])
                start = time.perf_counter()
                q = bc.calculateInverseKinematics(body, tip, position, orientation, **kwargs)
                times.append(time.perf_counter() - start)
                qs.append(np.asarray(q)[cols])
            out[label] = summarise(chain, targets, np.stack(qs), times)
            log(
                f"  {label}: {out[label]['solve_rate']:.4%}, median {out[label]['median_ms']:.3f} ms"
            )
    finally:
        bc.disconnect()
    return out


def _import_benchdeps(benchdeps: Path | None, module: str):
    """Import `module`, from the venv or else from `benchdeps` (appended to sys.path, so the
    venv's own numpy and friends keep precedence)."""
    import importlib

    try:
        return importlib.import_module(module), "venv"
    except ImportError:
        pass
    if benchdeps is not None and benchdeps.is_dir() and str(benchdeps) not in sys.path:
        sys.path.append(str(benchdeps))
    return importlib.import_module(module), str(benchdeps)


def run_ikpy(urdf: Path, chain, targets, benchdeps, log, position_only: bool = False) -> dict:
    """ikpy's `inverse_kinematics_frame` from the mid-limit pose, on the chain of `urdf`."""
    import warnings

    try:
        _import_benchdeps(benchdeps, "ikpy")
        import ikpy
        import ikpy.chain
    except Exception as exc:  # noqa: BLE001 - a missing or broken optional solver is reported, not fatal
        return {"ikpy": {"installed": False, "error": repr(exc)}}
    path = urdf_joint_path(urdf, chain.tip)
    arm = chain.name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # The whole path, link and joint by joint: from the root alone ikpy follows the first
        # child it finds, which on a tree (a second tool frame, fingers) is not the tip's branch.
        elements = [chain.root] + [
            name for joint, _ in path for name in (joint, _child_link(urdf, joint))
        ]
        full = ikpy.chain.Chain.from_urdf_file(str(urdf), base_elements=elements, name=arm)
        links = full.links[: 1 + len(path)]
        if [link.name for link in links[1:]] != [name for name, _ in path]:
            return {
                "ikpy": {
                    "installed": True,
                    "error": f"ikpy's chain {[link.name for link in links]} does not follow {path}",
                }
            }
        mask = [False] + [kind != "fixed" for _, kind in path]
        ik_chain = ikpy.chain.Chain(links, active_links_mask=mask, name=arm)
    active = [i for i, m in enumerate(mask) if m]
    initial = np.zeros(len(links))
    initial[active] = chain.mid_pose()
    qs, times = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t in targets:
            start = time.perf_counter()
            full_q = ik_chain.inverse_kinematics_frame(
                t, initial_position=initial, orientation_mode=None if position_only else "all"
            )
            times.append(time.perf_counter() - start)
            qs.append(np.asarray(full_q)[active])
    result = summarise(
        chain,
        targets,
        np.stack(qs),
        times,
        {"installed": True, "version": getattr(ikpy, "__version__", "?")},
        position_only,
    )
    log(
        f"  ikpy: {result['solve_rate']:.4%}, median {result['median_ms']:.3f} ms (n={len(targets)})"
    )
    return {"ikpy": result}


def run_rtb(
    urdf: Path,
    chain,
    targets,
    benchdeps,
    log,
    q0s=None,
    label: str = "rtb ik_LM",
    position_only: bool = False,
) -> dict:
    """The Robotics Toolbox's ik_LM on the chain of `urdf` from the mid-limit pose, or from `q0s`
    (N, dof) per pose (`position_only`: its error weights on the position alone)."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rtb, _ = _import_benchdeps(benchdeps, "roboticstoolbox")
    except Exception as exc:  # noqa: BLE001 - a missing or broken optional solver is reported, not fatal
        return {"rtb ik_LM": {"installed": False, "error": repr(exc)}}
    # The toolbox's URDF loader resolves mesh packages through xacro and fails on the Panda's
    # relative mesh paths, and on a <transmission>'s text (xArm6: "could not convert string to
    # float: 'reduction'"); neither changes kinematics, so it loads a copy without them.
    tree = ET.parse(str(urdf))
    root = tree.getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    for transmission in root.findall("transmission"):
        root.remove(transmission)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{chain.name}.urdf"
        tree.write(str(path))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            robot = rtb.Robot.URDF(str(path))
    # Its URDF reader must see the arm we do: FK at a few configurations against the reference.
    probe = np.random.default_rng(0).uniform(chain.lower, chain.upper, (5, chain.dof))
    misread = max(float(np.abs(robot.fkine(q, end=chain.tip).A - chain.fk(q)).max()) for q in probe)
    if misread > 1e-6:
        return {
            label: {
                "installed": True,
                "version": rtb.__version__,
                "error": f"its URDF reader misreads this arm (FK differs from PyBullet's and KDL's by {misread:.3g})",
            }
        }
    starts = np.broadcast_to(chain.mid_pose(), (len(targets), chain.dof)) if q0s is None else q0s
    weights = {"mask": np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])} if position_only else {}
    qs, times = [], []
    tol = 0.5 * TOL * TOL  # its tol bounds ½|e|² of the 6-vector error
    for t, q0 in zip(targets, starts):
        start = time.perf_counter()
        sol = robot.ik_LM(
            t,
            end=chain.tip,
            q0=np.array(q0),
            ilimit=30,
            slimit=100,
            tol=tol,
            joint_limits=True,
            **weights,
        )
        times.append(time.perf_counter() - start)
        qs.append(np.asarray(sol[0], dtype=float)[: chain.dof])
    result = summarise(
        chain,
        targets,
        np.stack(qs),
        times,
        {"installed": True, "version": rtb.__version__},
        position_only,
    )
    log(f"  {label}: {result['solve_rate']:.4%}, median {result['median_ms']:.3f} ms")
    return {label: result}


# ---------------------------------------------------------------------------- report


HEADER = ["solver", "n", "solved", "median ms", "mean ms", "p99 ms", "batch s"]
HEADER += ["pos err median (m)", "rot err median (rad)", "within limits"]


def _f(v, fmt):
    return "–" if v is None else format(v, fmt)


def table(solvers: dict) -> list[str]:
    rows = []
    for name, s in solvers.items():
        if not s.get("installed", True) or "solve_rate" not in s:
            rows.append([name, "–", f"not run: {s.get('error', 'not installed')}"] + [""] * 7)
            continue
        label = LABELS.get(name, name) + (f" ({s['version']})" if "version" in s else "")
        times = [_f(s[k], ".3f") for k in ("median_ms", "mean_ms", "p99_ms")]
        rows.append(
            [label, f"{s['n']:,}", f"{s['solve_rate']:.2%}", *times, _f(s.get("batch_s"), ".3f")]
            + [f"{s['position_error_median_m']:.2e}", f"{s['orientation_error_median_rad']:.2e}"]
            + [f"{s['within_limits']:.2%}"]
        )
    return md_table(HEADER, rows, align=["left"] + ["right"] * 9).split("\n")


def target_checks(r: dict) -> list[tuple[str, bool | None, str]]:
    """(target, met, the numbers) for one arm, from the issue's list."""
    sv, local = r["solvers"], r.get("local", {}).get("solvers", {})
    ours, lib, lm = sv["pinn+dls"], sv["library+dls (no network)"], sv.get("rtb ik_LM", {})
    raw = sv["pinn raw"]
    batch_rates = [b["solve_rate"] for name, b in sv.items() if name.startswith("pinn+dls batch")]
    out = [
        ("solved ≥ 99.9 % (single pose, batch)", min(ours["solve_rate"], *batch_rates) >= 0.999,
         f"{ours['solve_rate']:.2%}, {', '.join(f'{v:.2%}' for v in batch_rates)}"),
        ("pinn+dls median ≤ 0.8 × ik_LM's", None if "median_ms" not in lm else ours["median_ms"] <= 0.8 * lm["median_ms"],
         f"{ours['median_ms']:.3f} vs {lm.get('median_ms', float('nan')):.3f} ms (×{ours['median_ms'] / lm['median_ms'] if lm.get('median_ms') else float('nan'):.2f})"),
        ("pinn+dls ≥ 1.5 × faster than library+dls", lib["median_ms"] >= 1.5 * ours["median_ms"],
         f"{lib['median_ms']:.3f} vs {ours['median_ms']:.3f} ms (×{lib['median_ms'] / ours['median_ms']:.2f})"),
        ("raw global ≤ 10 mm and ≤ 0.05 rad (median), the first stage alone (the head the score picks)",
         raw["position_error_median_m"] <= 0.010 and raw["orientation_error_median_rad"] <= 0.05,
         f"{raw['position_error_median_m'] * 1e3:.1f} mm, {raw['orientation_error_median_rad']:.3f} rad"),
    ]  # fmt: skip
    if TWO_STAGE in sv:
        two = sv[TWO_STAGE]
        out.append(("raw global ≤ 10 mm and ≤ 0.05 rad (median), two-stage: the picked head, then the local network once (its input includes one damped least-squares step from the head)",
                    two["position_error_median_m"] <= 0.010 and two["orientation_error_median_rad"] <= 0.05,
                    f"{two['position_error_median_m'] * 1e3:.2f} mm, {two['orientation_error_median_rad']:.4f} rad"))  # fmt: skip
    for name, b in sv.items():
        if name.startswith("pinn+dls batch"):
            out.append((f"batch of 10,000 ≤ 0.3 s, {b.get('threads', 1)} thread{'s' if b.get('threads', 1) > 1 else ''}",
                        b["batch_s"] <= 0.3 if b["n"] >= 10_000 else None, f"{b['batch_s']:.3f} s for {b['n']:,}"))  # fmt: skip
    if "pinn local raw" in local:
        lr = local["pinn local raw"]
        out.append(("raw local ≤ 1 mm (median)", lr["position_error_median_m"] <= 0.001,
                    f"{lr['position_error_median_m'] * 1e3:.2f} mm, {lr['orientation_error_median_rad']:.4f} rad"))  # fmt: skip
    return out


def arm_section(arm: str, r: dict) -> list[str]:
    seed, sv = r["seed_model"], r["solvers"]
    arch, met = seed["architecture"], seed["metrics"]
    raw = sv["pinn raw"]
    lines = [
        f"## {arm}",
        "",
        f"Seed model: MLP {arch['layers']}×{arch['hidden']} ({arch['activation']}), {arch['heads']} heads, "
        f"{'position only' if arch['position_only'] else 'full pose'}{', wrist input' if arch.get('wrist') else ''}{', arm-frame inputs' if arch.get('arm_frame') else ''}; "
        f"trained self-supervised (FK physics loss) for {met.get('train_time_s', float('nan')):.0f} s, {int(met.get('steps', 0))} steps"
        + (f", then its local mode for {met['local_train_time_s']:.0f} s, {int(met['local_steps'])} steps" if "local_train_time_s" in met else "")
        + f", 1 thread{' (cached model)' if seed['cached'] else ''}. Reference: {REFERENCES[arm]}.",
        "",
        *table(sv),
        "",
        f"Raw network (unrefined, the head ranked first by its score): position error median "
        f"{raw['position_error_median_m'] * 1e3:.1f} mm (mean {raw['position_error_mean_m'] * 1e3:.1f} mm), orientation "
        f"{raw['orientation_error_median_rad']:.3f} rad; best of its {raw['heads']} heads in hindsight "
        f"{raw['best_head_position_error_median_m'] * 1e3:.1f} mm / {raw['best_head_orientation_error_median_rad']:.3f} rad. "
        "Per head (median mm / rad, share of poses the score picks it): "
        + ", ".join(
            f"{k}: {p * 1e3:.0f} / {o:.2f} ({w:.0%})"
            for k, (p, o, w) in enumerate(zip(raw["per_head_position_error_median_m"], raw["per_head_orientation_error_median_rad"], raw["per_head_picked"]))
        )
        + "."
        + (f" Two-stage (the picked head, then the local network once from it; that network's input includes one damped "
           f"least-squares step from the head, a Jacobian-based step, not an iterative solver): "
           f"{sv[TWO_STAGE]['position_error_median_m'] * 1e3:.2f} mm / {sv[TWO_STAGE]['orientation_error_median_rad']:.4f} rad median "
           f"(mean {sv[TWO_STAGE]['position_error_mean_m'] * 1e3:.1f} mm), {sv[TWO_STAGE]['batch_s']:.3f} s for {sv[TWO_STAGE]['n']:,} poses."
           if TWO_STAGE in sv else ""),
        (f"First network seed solved {sv['pinn+dls']['first_seed_solved']:.2%} of poses (single-pose path); "
        f"the library's first nearest-pose seeds {sv['library+dls (no network)']['first_seed_solved']:.2%}. "
        f"Batch rounds, poses solved in each (seedK: network head K by score, moreK: library seed K, randomK: restart K): "
        f"{sv['pinn+dls batch']['rounds']}; batch runs {', '.join(f'{v:.3f}' for v in sv['pinn+dls batch']['batch_runs_s'])} s."),
        "",
    ]  # fmt: skip
    if "local" in r:
        loc = r["local"]["solvers"]
        lr = loc["pinn local raw"]
        lines += [
            f"### {arm}: local mode (current joints + a pose ≤ {LOCAL_MOVE_M * 100:.0f} cm / {LOCAL_TURN_RAD} rad away)",
            "",
            (f"{lr['n']:,} problems: current joints uniform within the limits, the target a small joint move away "
            f"(tool move median {lr['move_median_m'] * 1e3:.1f} mm, turn {lr['turn_median_rad']:.3f} rad). "
            "Each solver starts at the current joints."),
            "",
            *table(loc),
            "",
            (f"Raw local network: {lr['position_error_median_m'] * 1e3:.2f} mm / {lr['orientation_error_median_rad']:.4f} rad median; "
            f"the damped step it is given as an input, alone: {met.get('local_step_only_position_error_median_m', float('nan')) * 1e3:.2f} mm "
            f"(training-time evaluation, 2000 problems)."),
            "",
        ]  # fmt: skip
    lines += ["Targets (issue 17):", ""]
    for name, ok, numbers in target_checks(r):
        mark = "not measured" if ok is None else ("met" if ok else "**missed**")
        lines.append(f"- {name}: {mark} ({numbers})")
    return lines + [""]


def markdown(report: dict) -> str:
    env = report["environment"]
    lines = [
        "# Spatial-arm IK (`python -m bench.ik_spatial`)",
        "",
        (
            f"{report['n']:,} reachable poses per arm (FK of configurations uniform within the joint limits, seed {report['seed']}), "
            f"every solver started at the mid-limit pose. Solved = within the joint limits and within {TOL:g} m and {TOL:g} rad, "
            "checked with the reference FK. Times are wall clock per pose, failures included."
        ),
        "",
        (
            f"Machine: {env['cpu']}, {env['cores']} cores shared with other work (load average {env['load_before']} before, "
            f"{env['load_after']} after); Python {env['python']}, numpy {env['numpy']} (OpenBLAS threads: {env.get('openblas_threads')}), "
            f"torch {env['torch']} (1 thread), numba {env.get('numba')}."
        ),
        "",
    ]
    for arm, r in report["arms"].items():
        lines += arm_section(arm, r)
    lines += [
        "Peer solvers (bench/requirements.txt, `make bench-deps`): "
        + "; ".join(f"{k}: {v}" for k, v in report["optional_solvers"].items()),
        "",
        "Notes:",
        "- Times move with the load of this shared box; compare solvers within one run.",
        (
            "- The seed library draws its 20,000 configurations from its own random stream; the run "
            "checks that it holds none of the benchmark's configurations. `library+dls` uses the "
            "same compiled refinement as `pinn+dls`: the difference is the seeds and their cost."
        ),
        (
            "- PyBullet: called after resetting the joints to mid-limit (its `currentPositions=` "
            "argument gave off-target answers here); it targets the link frame; it does not keep to "
            "the joint limits unless given null-space limits, which made it slower and less "
            "accurate here."
        ),
        "- ikpy runs on the first poses only (tens of ms each), the same poses as the others' first.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arms", nargs="+", default=["kuka_iiwa", "franka_panda"])
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=RESULTS / "ik_spatial.json")
    parser.add_argument("--md", type=Path, default=RESULTS / "ik_spatial.md")
    parser.add_argument("--models-dir", type=Path, default=Path("out/models/spatial"))
    parser.add_argument(
        "--train-budget",
        type=float,
        default=900.0,
        help="seed-model training per arm (s): global mode, then the local mode",
    )
    parser.add_argument("--retrain", action="store_true")
    parser.add_argument(
        "--benchdeps",
        type=Path,
        default=Path("/tmp/benchdeps"),
        help="pip --target folder with ikpy / roboticstoolbox-python",
    )
    parser.add_argument(
        "--pybullet-n", type=int, default=None, help="poses for PyBullet (default: all)"
    )
    parser.add_argument(
        "--rtb-n", type=int, default=None, help="poses for the Robotics Toolbox (default: all)"
    )
    parser.add_argument(
        "--ikpy-n",
        type=int,
        default=500,
        help="poses for ikpy (tens of ms each; the first of the same poses)",
    )
    parser.add_argument("--no-compare", action="store_true", help="only our solvers")
    parser.add_argument("--no-local", action="store_true", help="skip the local-mode problems")
    args = parser.parse_args(argv)

    import numpy
    import torch

    from services.kinematics.urdf import bundled_chain, bundled_urdf_path

    def log(msg: str) -> None:
        print(msg, flush=True)

    report = {
        "n": args.n,
        "seed": args.seed,
        "tolerance": TOL,
        "targets": TARGETS,
        "environment": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": numpy.__version__,
            "torch": torch.__version__,
            "numba": _version("numba"),
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "load_before": [round(v, 2) for v in os.getloadavg()],
        },
        "arms": {},
        "optional_solvers": {},
    }
    for arm in args.arms:
        log(f"== {arm}")
        chain = bundled_chain(arm)
        rng = np.random.default_rng(args.seed)
        configurations = rng.uniform(chain.lower, chain.upper, (args.n, chain.dof))
        targets = chain.fk(configurations)
        model, metrics, cached = seed_model(
            arm, args.models_dir, args.train_budget, args.retrain, log
        )
        solvers = run_ours(model, targets, configurations, args.seed + 1, log)
        if not args.no_compare:
            solvers.update(run_pybullet(arm, chain, targets[: args.pybullet_n], log))
            solvers.update(
                run_rtb(bundled_urdf_path(arm), chain, targets[: args.rtb_n], args.benchdeps, log)
            )
            solvers.update(
                run_ikpy(bundled_urdf_path(arm), chain, targets[: args.ikpy_n], args.benchdeps, log)
            )
        report["arms"][arm] = {
            "seed_model": {
                "architecture": model.architecture(),
                "metrics": metrics,
                "cached": cached,
            },
            "solvers": solvers,
        }
        if model.local is not None and not args.no_local:
            from services.pinn.spatial.local import local_problems

            q0s, local_targets = local_problems(chain, args.n, args.seed + 7)
            local = run_local(model, q0s, local_targets, args.seed + 1, log)
            if not args.no_compare:
                local.update(
                    run_rtb(
                        bundled_urdf_path(arm),
                        chain,
                        local_targets[: args.rtb_n],
                        args.benchdeps,
                        log,
                        q0s,
                        "rtb ik_LM (from current)",
                    )
                )
            report["arms"][arm]["local"] = {"seed": args.seed + 7, "solvers": local}
        for name in ("ikpy", "rtb ik_LM"):
            if name in solvers:
                s = solvers[name]
                report["optional_solvers"][name] = (
                    "installed" + (f" {s['version']}" if "version" in s else "")
                    if s.get("installed")
                    else f"not available ({s.get('error')})"
                )
    write_report(report, args.json, args.md, markdown, log)
    return 0


def write_report(report: dict, json_path: Path, md_path: Path, markdown, log) -> None:
    """The load after the run into the report, then its JSON and its `markdown(report)`."""
    report["environment"]["load_after"] = [round(v, 2) for v in os.getloadavg()]
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(report, indent=2))
    md_path.write_text(markdown(report))
    log(f"wrote {json_path} and {md_path}")


def exit_quietly(rc: int) -> None:
    """Exit with `rc`; past the Robotics Toolbox without its shutdown noise: its nanobind
    extensions print a page of "leaked instance" warnings at interpreter shutdown (module-level
    objects outlive the module), and everything is written by now."""
    if "roboticstoolbox" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


if __name__ == "__main__":
    exit_quietly(main())
