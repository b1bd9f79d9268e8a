"""Serving numbers of the hybrid IK (`HybridSolver`): time per IK, batch throughput, exactness.

    python -m bench.ik_speed --json bench/results/ik_speed.json

For a few arm geometries it trains a workspace model, then measures over random reachable
targets (uniform in area, plus 10 % each in thin shells at the singular radii) with random
current poses: the served position error (p50/p99/max), the raw network's error beside it, how
often the closed-form fallback was needed; and, for the default arm, one IK in process (median
and p99 µs, single target) and a batch of 65,536 targets (targets/s). Writes the JSON and
bench/results/ik_speed.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from bench.common import md_table
from services.common.messages import TrainConfig, WorkspaceDataset
from services.pinn.planar import HybridSolver, sample_workspace, train

RESULTS = Path(__file__).resolve().parent / "results"
GEOMETRIES = [(0.5, 0.4), (0.3, 0.7), (0.4, 0.4), (2.0, 1.5)]


def model_config(
    l1: float, l2: float, hidden: int, layers: int, epochs: int, n_train: int
) -> TrainConfig:
    return TrainConfig(
        robot={"link_lengths": [l1, l2]},
        dataset=WorkspaceDataset(n_train=n_train, n_eval=1000),
        hidden=hidden,
        layers=layers,
        epochs=epochs,
        seed=0,
    )


def exactness(solver: HybridSolver, n: int, rng: np.random.Generator) -> dict:
    arm = solver.arm
    targets = sample_workspace(arm, n, rng, boundary_share=0.1)
    current = rng.uniform(-math.pi, math.pi, (n, 2))
    res = solver.solve(targets, current)
    err = np.linalg.norm(arm.fk(res.joint_positions) - targets, axis=-1)  # recomputed, not trusted
    return {
        "n": n,
        "error_p50_m": float(np.percentile(err, 50)),
        "error_p99_m": float(np.percentile(err, 99)),
        "error_max_m": float(err.max()),
        "raw_error_p50_m": float(np.percentile(res.raw_position_error_m, 50)),
        "raw_error_p99_m": float(np.percentile(res.raw_position_error_m, 99)),
        "fallback_pct": 100.0 * float(res.fallback.mean()),
        "all_reachable": bool(res.reachable.all()),
    }


def speed(
    solver: HybridSolver, n_single: int, n_batch: int, repeats: int, rng: np.random.Generator
) -> dict:
    arm = solver.arm
    targets = sample_workspace(arm, n_single, rng, boundary_share=0.1)
    current = rng.uniform(-math.pi, math.pi, (n_single, 2))
    for i in range(200):
        solver.solve(targets[i], current[i])
    times = np.empty(n_single)
    for i in range(n_single):
        t0 = time.perf_counter()
        solver.solve(targets[i], current[i])
        times[i] = time.perf_counter() - t0
    batch = sample_workspace(arm, n_batch, rng, boundary_share=0.1)
    batch_current = rng.uniform(-math.pi, math.pi, (n_batch, 2))
    solver.solve(batch[:1024], batch_current[:1024])
    batch_times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solver.solve(batch, batch_current)
        batch_times.append(time.perf_counter() - t0)
    best, median = min(batch_times), float(np.median(batch_times))
    return {
        "single_median_us": 1e6 * float(np.median(times)),
        "single_p99_us": 1e6 * float(np.percentile(times, 99)),
        "batch_size": n_batch,
        "batch_median_ms": 1e3 * median,
        "batch_best_ms": 1e3 * best,
        "batch_targets_per_s_median": n_batch / median,
        "batch_targets_per_s_best": n_batch / best,
    }


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    out: dict = {"geometries": [], "speed": {}}
    started = time.perf_counter()
    for l1, l2 in GEOMETRIES[: 2 if args.quick else None]:
        cfg = model_config(l1, l2, args.hidden, args.layers, args.epochs, args.n_train)
        result = train(cfg, make_plots=False)
        solver = HybridSolver(result.model)
        row = {
            "l1": l1,
            "l2": l2,
            "network": f"{args.layers}×{args.hidden}",
            "train_seconds": result.metrics["train_seconds"],
            "raw_rmse_deg": result.metrics["rmse_deg"],
            **exactness(solver, args.n_error, rng),
        }
        out["geometries"].append(row)
        print(
            f"{l1}/{l2}: p99 {row['error_p99_m']:.2e} m, max {row['error_max_m']:.2e} m, raw p50 {row['raw_error_p50_m']:.2e} m, "
            f"fallback {row['fallback_pct']:.3f} %",
            flush=True,
        )
        if (l1, l2) == GEOMETRIES[0]:
            out["speed"][f"{args.layers}x{args.hidden}"] = speed(
                solver, args.n_single, args.n_batch, args.repeats, rng
            )
            print(out["speed"][f"{args.layers}x{args.hidden}"], flush=True)
    # the service's default network size (TrainConfig defaults), default arm: speed and exactness
    default = TrainConfig()
    cfg = model_config(*GEOMETRIES[0], default.hidden, default.layers, 100, 1000)
    result = train(cfg, make_plots=False)
    solver = HybridSolver(result.model)
    key = f"{default.layers}x{default.hidden}"
    out["speed"][key] = {
        **speed(solver, args.n_single, args.n_batch, args.repeats, rng),
        **exactness(solver, args.n_error, rng),
        "raw_rmse_deg": result.metrics["rmse_deg"],
        "note": "TrainConfig defaults, 100 epochs, 1000 targets",
    }
    print(key, out["speed"][key], flush=True)
    out["setup"] = {
        "targets": "uniform in area over the annulus, plus 10 % each within 3 % of the reach of r_min and r_max; random current poses",
        "models": f"workspace, {args.n_train} labelled targets, {args.epochs} Adam epochs + L-BFGS polish, seed 0",
        "solver": {"refine_steps": solver.refine_steps, "tol_m": solver.tol},
        "single": "HybridSolver.solve on one (2,) target with a (2,) current pose, in process, wall time per call",
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpus": os.cpu_count(),
            "load_average_1min_at_start": args.load_at_start,
            "torch_threads": 1,
        },
        "wall_seconds": time.perf_counter() - started,
    }
    return out


def markdown(r: dict) -> str:
    s = r["setup"]
    lines = [
        "# Served IK: speed and exactness",
        "",
        (
            f"`python -m bench.ik_speed --json FILE` — {s['wall_seconds']:.0f} s on {s['machine']['cpus']} shared cores "
            f"(1-min load average {s['machine']['load_average_1min_at_start']:.1f} at the start), torch {s['machine']['torch']}, one thread."
        ),
        "",
        "Targets: " + s["targets"] + ". Solver: network seed, then at most "
        f"{s['solver']['refine_steps']} DLS steps to {s['solver']['tol_m']:g} m; closed form on the same branch if still > 1e-7 m (fallback).",
        "",
    ]
    speed = [
        [key.replace("x", " × "), f"{v['single_median_us']:.1f} µs", f"{v['single_p99_us']:.1f} µs"]
        + [f"{v['batch_median_ms']:.1f} ms", f"{v['batch_targets_per_s_median'] / 1e6:.2f} M/s"]
        + [f"{v['batch_targets_per_s_best'] / 1e6:.2f} M/s", "≤ 50 µs, ≥ 1 M/s"]
        for key, v in r["speed"].items()
    ]
    head = ["network", "single IK median", "single IK p99", "batch of 65,536 (median)"]
    head += ["throughput (median)", "throughput (best)", "goal"]
    geometries = list(r["geometries"])
    for key, v in r["speed"].items():
        if "error_p99_m" in v:
            geometries.append({"l1": 0.5, "l2": 0.4, "network": key.replace("x", "×"), **v})
    errors = [
        [f"{g['l1']} / {g['l2']}", g["network"], f"{g['raw_rmse_deg']:.2f}°"]
        + [f"{g[k]:.1e} m" for k in ("error_p50_m", "error_p99_m", "error_max_m")]
        + [f"{g[k]:.1e} m" for k in ("raw_error_p50_m", "raw_error_p99_m")]
        + [f"{g['fallback_pct']:.3f} %", "p99 ≤ 1e-6 m"]
        for g in geometries
    ]
    errors_head = ["arm l1 / l2 (m)", "network", "raw RMSE", "served error p50", "p99", "max"]
    errors_head += ["raw network error p50", "p99", "fallback", "goal"]
    lines += [
        md_table(head, speed),
        "",
        md_table(errors_head, errors),
        "",
        f"{r['geometries'][0]['n']:,} targets per geometry; errors recomputed from FK of the served angles.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.ik_speed",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--json", type=Path, default=RESULTS / "ik_speed.json")
    ap.add_argument("--md", type=Path, default=RESULTS / "ik_speed.md")
    ap.add_argument("--hidden", type=int, default=32)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--n-train", type=int, default=1000)
    ap.add_argument("--n-single", type=int, default=5000)
    ap.add_argument("--n-batch", type=int, default=65_536)
    ap.add_argument("--n-error", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="two geometries")
    args = ap.parse_args(argv)
    args.load_at_start = os.getloadavg()[0]
    result = run(args)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    args.md.parent.mkdir(parents=True, exist_ok=True)
    args.md.write_text(markdown(result))
    print(f"wrote {args.json} and {args.md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
