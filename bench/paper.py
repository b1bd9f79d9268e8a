"""The paper's results table, re-run: PINN, plain FNN, iterative Jacobian, analytic IK.

    python -m bench.paper --json bench/results/paper.json      # 10 seeds (the default)
    python -m bench.paper --quick                              # 3 seeds, shorter training

Writes the JSON (`--json`) and bench/results/paper.md (`--md`). Every definition the numbers
depend on (accuracy, noise units, which region each point set covers) is written into the .md
beside the table, from the same constants the code uses.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from bench.common import md_table
from services.common.messages import LineDataset, TrainConfig, WorkspaceDataset
from services.kinematics.planar2r import Planar2R, solve_iterative, wrap_angle
from services.pinn.planar import (
    ACCURACY_TOL_FRACTION,
    HybridSolver,
    angle_metrics,
    datasets,
    train,
)

RESULTS = Path(__file__).resolve().parent / "results"

PAPER = {
    "pinn": {"accuracy_pct": 96.2, "accuracy_std_pct": 0.4, "rmse_deg": 0.85},
    "fnn": {"accuracy_pct": 91.5, "rmse_deg": 2.1},
    "jacobian": {"accuracy_pct": 99.0, "iterations": "5–6", "time_ms": 3.0},
    "noise": {"pinn_rmse_deg": 1.5, "fnn_rmse_deg": 4.5},
    "pinn_inference_ms": 2.0,
    "final_loss": 0.6243,
}
# The paper's σ = 0.5 "on the coordinates" carries no unit; its arm and line are table-top sized
# (tens of cm), so its units are taken as centimetres: σ = 0.5 cm = 5 mm. (In metres σ = 0.5 m
# would exceed the whole arm; in millimetres 0.5 mm would be below a camera's pixel footprint.)
NOISE_SIGMA_M = 0.005
NOISE_DRAWS = 20
JACOBIAN_HOME = (0.0, math.pi / 2)
JACOBIAN_TOL_M = 1e-6
JACOBIAN_MAX_ITER = 100


def mean_std(values: list[float]) -> tuple[float, float]:
    values = [float(v) for v in values]
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def time_per_call(fn, n: int) -> tuple[float, float]:
    """Median and p99 seconds of `fn()` over n calls (after a warm-up)."""
    for _ in range(min(50, n)):
        fn()
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times)), float(np.percentile(times, 99))


def noisy_metrics(model, data: datasets.IKDataset, rng: np.random.Generator) -> dict[str, float]:
    """RMSE (deg) on the untrained part under input noise: the model vs analytic IK of the same
    noisy input (the floor: what exact IK does with the noise), both against the true angles."""
    arm = model.arm
    mask = data.eval_untrained
    pred, floor = [], []
    for _ in range(NOISE_DRAWS):
        noisy = data.eval_targets + rng.normal(0.0, NOISE_SIGMA_M, data.eval_targets.shape)
        with torch.no_grad():
            tt = torch.as_tensor(noisy)
            q = model.angles_from_heads(
                model.heads(tt, torch.as_tensor(data.eval_elbow)), tt
            ).numpy()
        pred.append(q[mask] - data.eval_q[mask])
        floor.append(arm.ik_analytic(noisy, 1)[mask] - data.eval_q[mask])

    def rmse(errs: list[np.ndarray]) -> float:
        e = wrap_angle(np.concatenate(errs))
        return float(np.degrees(np.sqrt(np.mean(e**2))))

    return {"rmse_deg": rmse(pred), "floor_rmse_deg": rmse(floor)}


def jacobian_row(arm: Planar2R, data: datasets.IKDataset) -> dict:
    """Eq. 4 (Δθ = J⁺ Δx) iterated from the home pose to each untrained-part target, one at a time."""
    mask = data.eval_untrained
    targets = data.eval_targets[mask]
    q0 = np.array([JACOBIAN_HOME])
    qs, its, conv, times = [], [], [], []
    for p in targets:
        t0 = time.perf_counter()
        res = solve_iterative(
            arm, q0, p[None], method="pinv", tol=JACOBIAN_TOL_M, max_iter=JACOBIAN_MAX_ITER
        )
        times.append(time.perf_counter() - t0)
        qs.append(res.q[0])
        its.append(int(res.iterations[0]))
        conv.append(bool(res.converged[0]))
    q = np.array(qs)
    m = angle_metrics(arm, q, data.eval_q[mask], targets, np.ones(len(targets), dtype=bool))
    return {
        "rmse_deg": m["rmse_deg"],
        "accuracy_pct": m["accuracy_pct"],
        "accuracy_std_pct": 0.0,
        "position_error_m_mean": m["position_error_m_mean"],
        "iterations_mean": float(np.mean(its)),
        "iterations_max": int(np.max(its)),
        "converged_pct": 100.0 * float(np.mean(conv)),
        "other_branch_pct": 100.0 * float(np.mean(np.sign(q[:, 1]) != 1)),
        "time_ms_median": 1e3 * float(np.median(times)),
    }


def analytic_row(arm: Planar2R, data: datasets.IKDataset) -> dict:
    mask = data.eval_untrained
    targets = data.eval_targets[mask]
    q = arm.ik_analytic(targets, 1)
    m = angle_metrics(arm, q, data.eval_q[mask], targets, np.ones(len(targets), dtype=bool))
    one = targets[:1]
    med, _ = time_per_call(lambda: arm.ik_analytic(one, 1), 2000)
    return {
        "rmse_deg": m["rmse_deg"],
        "accuracy_pct": m["accuracy_pct"],
        "accuracy_std_pct": 0.0,
        "position_error_m_mean": m["position_error_m_mean"],
        "time_ms_median": 1e3 * med,
    }


def textbook_analytic(arm: Planar2R, p: np.ndarray) -> np.ndarray:
    """Eq. 11–14 as printed: arccos with no clamping (NaN beyond reach)."""
    with np.errstate(invalid="ignore"):
        c = (p[..., 0] ** 2 + p[..., 1] ** 2 - arm.l1**2 - arm.l2**2) / (2 * arm.l1 * arm.l2)
        t2 = np.arccos(c)
        t1 = np.arctan2(p[..., 1], p[..., 0]) - np.arctan2(
            arm.l2 * np.sin(t2), arm.l1 + arm.l2 * np.cos(t2)
        )
    return np.stack([t1, t2], -1)


def singular_table(solver: HybridSolver) -> list[dict]:
    """What each method answers at and beyond the singular radii (a workspace-trained PINN)."""
    arm = solver.arm
    a = 0.7  # direction of the targets (rad)
    cases = [
        ("full extension, r = l1 + l2", arm.r_max),
        ("just inside full extension, r = l1 + l2 − 1 µm", arm.r_max - 1e-6),
        ("inner boundary, r = |l1 − l2|", arm.r_min),
        ("just outside the inner boundary, r = |l1 − l2| + 1 µm", arm.r_min + 1e-6),
        ("beyond reach, r = 1.2 (l1 + l2)", 1.2 * arm.r_max),
        ("inside the hole, r = |l1 − l2| / 2", 0.5 * arm.r_min),
    ]
    q0 = np.array([JACOBIAN_HOME])
    rows = []
    for name, r in cases:
        p = np.array([[r * math.cos(a), r * math.sin(a)]])
        goal = arm.nearest_reachable(p)
        row: dict = {"case": name, "r_m": r}
        qt = textbook_analytic(arm, p)
        row["analytic_textbook"] = _answer(arm, qt, goal)
        row["analytic_clamped"] = _answer(arm, arm.ik_analytic(p, 1), goal)
        for method in ("pinv", "dls"):
            res = solve_iterative(
                arm,
                q0,
                goal if method == "dls" else p,
                method=method,
                tol=JACOBIAN_TOL_M,
                max_iter=JACOBIAN_MAX_ITER,
            )
            row[f"jacobian_{method}"] = {
                **_answer(arm, res.q, goal),
                "iterations": int(res.iterations[0]),
                "converged": bool(res.converged[0]),
            }
        raw = solver.network_seed(goal, np.array([1.0]))
        row["pinn_raw"] = _answer(arm, raw, goal)
        served = solver.solve(p, np.array(JACOBIAN_HOME))
        row["pinn_served"] = {
            **_answer(arm, served.joint_positions, goal),
            "reachable": bool(served.reachable[0]),
            "fallback": bool(served.fallback[0]),
        }
        rows.append(row)
    return rows


def _answer(arm: Planar2R, q: np.ndarray, goal: np.ndarray) -> dict:
    finite = bool(np.all(np.isfinite(q)))
    err = float(np.linalg.norm(arm.fk(q) - goal)) if finite else float("nan")
    return {"finite": finite, "error_to_nearest_m": err}


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(1)
    arm = Planar2R()
    line = LineDataset()
    base = TrainConfig(
        dataset=line,
        physics_weight=0.6,
        epochs=args.epochs,
        learning_rate=3e-3,
        hidden=args.hidden,
        layers=args.layers,
        seed=0,
    )
    variants = {"pinn": {}, "fnn": {"physics_weight": 0.0}}
    if not args.no_cartesian:
        variants["pinn_cartesian"] = {}
        variants["fnn_cartesian"] = {"physics_weight": 0.0}
    per: dict[str, list[dict]] = {k: [] for k in variants}
    first_models = {}
    started = time.perf_counter()
    for seed in range(args.seeds):
        for name, update in variants.items():
            cfg = base.model_copy(update={**update, "seed": seed})
            features = "cartesian" if name.endswith("cartesian") else "polar"
            result = train(
                cfg,
                make_plots=(seed == 0 and name == "pinn"),
                polish_iterations=args.polish,
                features=features,
            )
            m = dict(result.metrics)
            noise = noisy_metrics(result.model, result.dataset, np.random.default_rng(1000 + seed))
            m["noise_rmse_deg"] = noise["rmse_deg"]
            m["noise_floor_rmse_deg"] = noise["floor_rmse_deg"]
            per[name].append(m)
            if seed == 0:
                first_models[name] = result
            print(
                f"seed {seed} {name:15s} rmse {m['rmse_deg']:.4f}° (trained part {m['rmse_deg_trained']:.4f}°) "
                f"acc {m['accuracy_pct']:.1f}% noise {m['noise_rmse_deg']:.3f}° (floor {m['noise_floor_rmse_deg']:.3f}°) "
                f"loss {m['loss']:.3g} {m['train_seconds']:.1f}s",
                flush=True,
            )
    data = first_models["pinn"].dataset

    def summary(name: str) -> dict:
        rows = per[name]
        out = {}
        for key in (
            "rmse_deg",
            "accuracy_pct",
            "rmse_deg_trained",
            "position_error_m_mean",
            "noise_rmse_deg",
            "noise_floor_rmse_deg",
            "loss",
            "train_seconds",
        ):
            mu, sd = mean_std([r[key] for r in rows])
            out[key] = mu
            out[f"{key}_std"] = sd
        out["accuracy_std_pct"] = out.pop("accuracy_pct_std")
        out["rmse_std_deg"] = out.pop("rmse_deg_std")
        return out

    result = {name: summary(name) for name in variants}
    result["jacobian"] = jacobian_row(arm, data)
    result["analytic"] = analytic_row(arm, data)
    floor = mean_std([r["noise_floor_rmse_deg"] for r in per["pinn"]])[0]
    result["noise"] = {
        "sigma_m": NOISE_SIGMA_M,
        "pinn_rmse_deg": result["pinn"]["noise_rmse_deg"],
        "fnn_rmse_deg": result["fnn"]["noise_rmse_deg"],
        "floor_rmse_deg": floor,
        "pinn_over_floor": result["pinn"]["noise_rmse_deg"] / floor,
    }
    result["seeds"] = args.seeds

    # inference time of the paper-line PINN (seed 0): raw network (torch, numpy) and served
    model = first_models["pinn"].model
    solver = HybridSolver(model)
    target = data.eval_targets[-1]
    tt = torch.as_tensor(target[None])
    with torch.no_grad():
        torch_med, _ = time_per_call(lambda: model.predict_world(tt), 2000)
    served_med, served_p99 = time_per_call(
        lambda: solver.solve(target, np.array(JACOBIAN_HOME)), 5000
    )
    np_med, _ = time_per_call(lambda: solver.mlp.forward_one((0.3,), 1), 5000)
    result["inference"] = {
        "torch_forward_ms": 1e3 * torch_med,
        "numpy_forward_ms": 1e3 * np_med,
        "served_hybrid_ms": 1e3 * served_med,
        "served_hybrid_p99_ms": 1e3 * served_p99,
    }

    # training time to the paper's accuracy: a short budget
    fast = []
    for seed in range(min(3, args.seeds)):
        cfg = base.model_copy(update={"seed": seed, "epochs": args.fast_epochs})
        r = train(cfg, make_plots=False, polish_iterations=args.fast_polish)
        fast.append(
            {"rmse_deg": r.metrics["rmse_deg"], "train_seconds": r.metrics["train_seconds"]}
        )
    result["fast_training"] = {
        "epochs": args.fast_epochs,
        "polish_iterations": args.fast_polish,
        "rmse_deg_max": max(f["rmse_deg"] for f in fast),
        "train_seconds_max": max(f["train_seconds"] for f in fast),
        "train_seconds_mean": statistics.fmean(f["train_seconds"] for f in fast),
    }
    # near-singular targets, with a workspace-trained PINN (the line model never saw them)
    ws = train(
        TrainConfig(
            dataset=WorkspaceDataset(n_train=200, n_eval=2000),
            hidden=args.hidden,
            layers=args.layers,
            epochs=300,
            seed=0,
        ),
        make_plots=False,
    )
    result["singular"] = singular_table(HybridSolver(ws.model))
    result["workspace_model"] = {
        k: ws.metrics[k]
        for k in ("rmse_deg", "accuracy_pct", "position_error_m_mean", "train_seconds")
    }

    # last (it leaves torch's thread pool at 2 for a moment): the same short run with 2 threads
    torch.set_num_threads(2)
    r2 = train(
        base.model_copy(update={"epochs": args.fast_epochs}),
        make_plots=False,
        polish_iterations=args.fast_polish,
    )
    torch.set_num_threads(1)
    result["fast_training"]["train_seconds_2_threads"] = r2.metrics["train_seconds"]

    result["setup"] = {
        "arm": {"l1": arm.l1, "l2": arm.l2},
        "line": line.model_dump(),
        "regions": data.regions,
        "network": {
            "hidden": args.hidden,
            "layers": args.layers,
            "activation": "tanh",
            "inputs": "polar: (r scaled to [−1, 1], elbow ±1); cartesian: (x/R, y/R, elbow)",
        },
        "training": {
            "physics_weight": 0.6,
            "epochs": args.epochs,
            "learning_rate": 3e-3,
            "polish": "Levenberg–Marquardt",
            "polish_iterations": args.polish,
        },
        "accuracy_definition": f"share of evaluation points whose predicted angles put the end effector within "
        f"{ACCURACY_TOL_FRACTION:.0%} of the reach (l1 + l2), i.e. "
        f"{1e3 * ACCURACY_TOL_FRACTION * arm.r_max:.0f} mm, of the target",
        "noise": f"Gaussian σ = {1e3 * NOISE_SIGMA_M:g} mm on each input coordinate (the paper's 0.5 read as cm), "
        f"{NOISE_DRAWS} draws per seed; RMSE against the noise-free true angles",
        "jacobian": f"eq. 4 (Δθ = J⁺Δx, no damping) from the home pose θ = (0, 90°) to each target, "
        f"tolerance {JACOBIAN_TOL_M:g} m, at most {JACOBIAN_MAX_ITER} iterations, one target per call",
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpus": os.cpu_count(),
            "load_average_1min_at_start": args.load_at_start,
            "torch_threads": 1,
        },
        "wall_seconds": time.perf_counter() - started,
    }
    result["plots"] = sorted(first_models["pinn"].plots)
    for name, png in first_models["pinn"].plots.items():
        (args.md.parent / f"paper_{name}").write_bytes(png)
    return result


def fmt(mu: float, sd: float | None = None, digits: int = 3, unit: str = "") -> str:
    if sd is None:
        return f"{mu:.{digits}g}{unit}"
    return f"{mu:.{digits}g}{unit} ± {sd:.2g}{unit}"


def markdown(r: dict) -> str:
    s = r["setup"]
    p, f, j, a, n = r["pinn"], r["fnn"], r["jacobian"], r["analytic"], r["noise"]
    inf = r["inference"]
    methods_head = [
        "method", "accuracy, untrained part (paper)", "accuracy (pinnbot)", "RMSE, untrained part (paper)",
        "RMSE (pinnbot)", "end-effector error (pinnbot)", "time per IK (paper)", "time per IK (pinnbot)",
    ]  # fmt: skip
    methods = [
        ["PINN", "96.2 % ± 0.4 %", f"{p['accuracy_pct']:.1f} % ± {p['accuracy_std_pct']:.2g} %",
            "0.85°", fmt(p["rmse_deg"], p["rmse_std_deg"], 3, "°"),
            f"{1e3 * p['position_error_m_mean']:.3g} mm (raw network)", "2 ms (RTX 3060)",
            (f"{inf['torch_forward_ms']:.3g} ms raw (torch), {inf['numpy_forward_ms'] * 1e3:.0f} µs raw (numpy), "
             f"{inf['served_hybrid_ms'] * 1e3:.0f} µs served exact")],
        ["plain FNN (λ = 0)", "91.5 %", f"{f['accuracy_pct']:.1f} % ± {f['accuracy_std_pct']:.2g} %",
            "2.1°", fmt(f["rmse_deg"], f["rmse_std_deg"], 3, "°"),
            f"{1e3 * f['position_error_m_mean']:.3g} mm", "—", "same network"],
        ["iterative Jacobian (eq. 4)", "≈ 99 % (well-conditioned)", f"{j['accuracy_pct']:.1f} %",
            "—", f"{j['rmse_deg']:.3g}°",
            f"{1e3 * j['position_error_m_mean']:.2g} mm", "≈ 3 ms, 5–6 iterations",
            f"{j['time_ms_median']:.3g} ms, {j['iterations_mean']:.1f} iterations (max {j['iterations_max']})"],
        ["analytic (eq. 11–14)", "exact", f"{a['accuracy_pct']:.1f} %",
            "—", f"{a['rmse_deg']:.2g}°",
            f"{1e3 * a['position_error_m_mean']:.2g} mm", "—", f"{a['time_ms_median'] * 1e3:.0f} µs"],
    ]  # fmt: skip
    lines = [
        "# The paper's results table, re-run by pinnbot",
        "",
        (
            f"`python -m bench.paper --json FILE` — {r['seeds']} seeds (mean ± std over seeds), "
            f"{s['wall_seconds']:.0f} s wall time on {s['machine']['cpus']} shared cores "
            f"(1-min load average {s['machine']['load_average_1min_at_start']:.1f} at the start)."
        ),
        "",
        md_table(methods_head, methods),
        "",
        md_table(
            ["under input noise (RMSE, untrained part)", "paper", "pinnbot"],
            [
                ["PINN", "1.5°", f"{n['pinn_rmse_deg']:.3f}° ({n['pinn_over_floor']:.3f} × floor)"],
                ["plain FNN", "4.5°", f"{n['fnn_rmse_deg']:.3f}°"],
                [
                    "floor: exact analytic IK of the same noisy inputs",
                    "—",
                    f"{n['floor_rmse_deg']:.3f}°",
                ],
            ],
        ),
        "",
        (
            f"Final training loss: paper 0.6243 (its loss scale is not given); pinnbot {p['loss']:.3g} ± {p['loss_std']:.2g} "
            "(data MSE in rad² + λ · mean squared FK distance / (l1·l2))."
        ),
        (
            f"Training time: {p['train_seconds']:.1f} s ± {p['train_seconds_std']:.2g} s per PINN at the table's settings; "
            f"to the paper's accuracy (≤ 0.85°) with {r['fast_training']['epochs']} epochs + {r['fast_training']['polish_iterations']} "
            f"polish iterations: at most {r['fast_training']['train_seconds_max']:.2f} s (worst RMSE {r['fast_training']['rmse_deg_max']:.3f}°), "
            f"{r['fast_training']['train_seconds_2_threads']:.2f} s with 2 torch threads instead of 1."
        ),
        "",
    ]
    if "pinn_cartesian" in r:
        pc, fc = r["pinn_cartesian"], r["fnn_cartesian"]
        cartesian = [
            [label, acc, fmt(m["rmse_deg"], m["rmse_std_deg"], 3, "°"), f"{m['rmse_deg_trained']:.3g}°", f"{m['noise_rmse_deg']:.3f}°"]
            for label, m, acc in (
                ("PINN, polar input (the table above)", p, f"{p['accuracy_pct']:.1f} %"),
                ("PINN, Cartesian input", pc, f"{pc['accuracy_pct']:.1f} % ± {pc['accuracy_std_pct']:.2g} %"),
                ("FNN, Cartesian input", fc, f"{fc['accuracy_pct']:.1f} % ± {fc['accuracy_std_pct']:.2g} %"),
            )
        ]  # fmt: skip
        lines += [
            "The same, with the network fed Cartesian (x, y) instead of the polar input (rotation-equivariant by construction):",
            "",
            md_table(
                ["method", "accuracy", "RMSE, untrained part", "RMSE, trained part", "under noise"],
                cartesian,
            ),
            "",
        ]
    lines += [
        "## Definitions",
        "",
        f"- **Accuracy**: {s['accuracy_definition']}. The paper does not define its own.",
        "- **RMSE**: over both joints and all untrained-part points, wrap-safe, in degrees, against analytic IK on the elbow-up branch (the labels' branch).",
        (
            f"- **Noise**: {s['noise']}. Units: the paper's σ = 0.5 has no unit; its arm and line are table-top sized, "
            "so its units are taken as cm (σ = 0.5 m would exceed the arm; 0.5 mm would be below a pixel's footprint)."
        ),
        f"- **Iterative Jacobian**: {s['jacobian']}. Deterministic, hence no std.",
        (
            f"- **Network**: MLP {s['network']['layers']} × {s['network']['hidden']} tanh, inputs {s['network']['inputs']}; "
            "outputs (cos, sin) of (β, θ2) with θ1 = atan2(y, x) + β (wrap-safe). The forward pass converts camera → world (eq. 9–10) itself."
        ),
        (
            f"- **Training**: λ = {s['training']['physics_weight']}, {s['training']['epochs']} full-batch Adam epochs (lr {s['training']['learning_rate']}, cosine decay), "
            f"then {s['training']['polish_iterations']} {s['training']['polish']} iterations on the same loss; "
            "`--epochs 10000` runs the paper's 10,000 epochs. The FNN is the same network, data and optimiser with λ = 0."
        ),
        "",
        "### Which region each point set covers",
        "",
    ]
    lines += [f"- **{k}**: {v}" for k, v in s["regions"].items()]
    lines += [
        "",
        "Only the physics loss sees the collocation points; the evaluation points take part in no loss.",
        "",
        "## Near singular configurations: what each method answers",
        "",
        (
            f"Targets along a ray at 0.7 rad; the PINN here is a workspace model ({r['workspace_model']['rmse_deg']:.2f}° raw RMSE over random targets). "
            "Errors are to the nearest reachable point. `textbook` is eq. 11–14 with no clamping; pinnbot's analytic IK clamps to the workspace."
        ),
        "",
    ]
    singular = []
    for row in r["singular"]:

        def cell(d: dict, extra: str = "") -> str:
            if not d["finite"]:
                return "NaN (no answer)"
            return f"{d['error_to_nearest_m']:.2g} m{extra}"

        def iterative(d: dict) -> str:
            return cell(
                d, f", {d['iterations']} it" + ("" if d["converged"] else ", not converged")
            )

        served = row["pinn_served"]
        fallback = ", closed-form fallback" if served["fallback"] else ""
        served_cell = f"{cell(served)}, reachable: {str(served['reachable']).lower()}{fallback}"
        singular.append(
            [row["case"], cell(row["analytic_textbook"]), cell(row["analytic_clamped"])]
            + [iterative(row["jacobian_pinv"]), iterative(row["jacobian_dls"])]
            + [cell(row["pinn_raw"]), served_cell]
        )
    singular_head = ["target", "analytic, textbook", "analytic, clamped", "Jacobian eq. 4 (pinv)"]
    singular_head += ["DLS", "PINN raw", "PINN served"]
    lines += [
        md_table(singular_head, singular),
        "",
        "The Jacobian method is given the raw target (beyond reach it cannot converge); DLS is given the nearest reachable point.",
        "",
        "Plots (seed 0 PINN): `paper_loss.png` (fig. 7), `paper_predicted_vs_actual.png` (fig. 8).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.paper",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--json", type=Path, default=RESULTS / "paper.json")
    ap.add_argument("--md", type=Path, default=RESULTS / "paper.md")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--epochs", type=int, default=1000, help="Adam epochs (the paper: 10000)")
    ap.add_argument(
        "--polish", type=int, default=100, help="Levenberg–Marquardt iterations after Adam"
    )
    ap.add_argument("--hidden", type=int, default=32)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument("--fast-epochs", type=int, default=100)
    ap.add_argument("--fast-polish", type=int, default=30)
    ap.add_argument("--no-cartesian", action="store_true", help="skip the Cartesian-input rows")
    ap.add_argument(
        "--quick", action="store_true", help="3 seeds, 300 epochs, 60 polish iterations"
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.epochs, args.polish = 3, 300, 60
    args.load_at_start = os.getloadavg()[0]
    args.md.parent.mkdir(parents=True, exist_ok=True)
    result = run(args)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2, default=float))
    args.md.write_text(markdown(result))
    print(f"wrote {args.json} and {args.md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
