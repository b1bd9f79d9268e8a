"""IK for any arm from its URDF: pinnbot's PINN + refinement against the tools people use.

    python -m bench.ik_urdf --urdf PATH [--tip LINK] [--xacro-args "a:=1"] [--n 10000] [--json FILE]
    python -m bench.ik_urdf --project-arms      every arm the project ships or generates

For one arm (no code or constant written for it): the default model a first start trains for it
(`services.pinn.fleet.bootstrap_config`, the same time budget, timed: the bootstrap time), then N
reachable targets — the FK of configurations uniform within the joint limits; full poses at six
joints or more, positions below — solved by

- `pinn+dls`: the model's seeds refined within the limits (the service's single-pose path), and
  `pinn+dls batch` (one call on all N);
- `dls (mid seed)`: the same refinement from the mid-limit pose with no network (what the network
  is worth), and `library+dls (no network)` (nearest-pose seeds from a sampled library);
- `pinn raw`: the network alone, unrefined;
- peers, when they import: TRAC-IK (`pytracik`, Speed mode, 5 ms timeout, ε = 1e-5/√3 per axis,
  the URDF's <limit>s; full poses only),
  the Robotics Toolbox's `ik_LM` and ikpy (`bench/requirements.txt`, `make bench-deps`).

Solved = within the joint limits and within 1e-5 m (and 1e-5 rad for full poses) by the
reference FK. Writes the JSON and a markdown table (`bench/results/ik_urdf.{json,md}`).
"""

from __future__ import annotations

import os

os.environ.setdefault(
    "OPENBLAS_NUM_THREADS", "1"
)  # as bench.ik_spatial: one thread on 2 shared cores

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import ik_spatial
from bench.common import cpu_model
from bench.ik_spatial import TOL, rotation_to_quaternion, summarise

RESULTS = Path(__file__).resolve().parent / "results"
PROJECT_ARMS = Path(__file__).resolve().parents[1] / "tests" / "data" / "arms"
GOALS = {
    "solve_rate": 0.999,
    "vs_fastest_peer": 0.8,
    "vs_mid_seed_median": 0.7,
    "vs_mid_seed_p99": 0.5,
    "bootstrap_s": 120.0,
}


def project_arms(out_dir: Path) -> list[tuple[Path, str | None]]:
    """(URDF, tip) of every arm the project ships for its tests or generates, and PyBullet's xArm6."""
    import pybullet_data

    from services.kinematics.random_arm import random_chain_urdf

    arms: list[tuple[Path, str | None]] = [
        (PROJECT_ARMS / "six_axis_arm.urdf", "tool0"),
        (PROJECT_ARMS / "five_axis_gripper_arm.urdf", "tool0"),
        (Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf", None),
        (Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf", "lbr_iiwa_link_7"),
        (Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf", "panda_hand"),
    ]
    out_dir.mkdir(parents=True, exist_ok=True)
    for dof in (4, 6, 7):
        path = out_dir / f"random_chain_{dof}dof.urdf"
        path.write_text(
            random_chain_urdf(np.random.default_rng(100 + dof), dof, name=f"random_chain_{dof}dof")
        )
        arms.append((path, None))
    return [(p, t) for p, t in arms if p.is_file()]


def bootstrap_model(urdf_text: str, tip: str, budget_s: float, log):
    """The default model a first start trains for this arm (fleet bootstrap's config), timed."""
    from services.common.messages import UrdfSpec
    from services.common.robots import spec_chain
    from services.pinn.fleet import bootstrap_config
    from services.pinn.spatial import spatial_training_config, train_spatial

    spec = UrdfSpec(urdf=urdf_text, name="bench", tip_link=tip)
    chain = spec_chain(spec)
    spec = spec.model_copy(update={"position_only": chain.dof < 6})
    config = spatial_training_config(bootstrap_config(spec, 0, 0, budget_s))
    log(f"  training the default model ({budget_s:.0f} s budget, 1 thread)")
    started = time.perf_counter()
    result = train_spatial(config, chain=chain)
    return result.model, result.metrics, time.perf_counter() - started


def run_tracik(urdf_text: str, chain, targets, log) -> dict:
    """TRAC-IK (pytracik) from the mid-limit pose: Speed mode, its 5 ms timeout, ε = 1e-5/√3."""
    try:
        import pytracik
    except Exception as exc:  # noqa: BLE001 - a peer that does not install is reported, not fatal
        return {"trac-ik": {"installed": False, "error": repr(exc)}}
    # Its ε bounds each component of the error (KDL's Equal): TOL/√3 per axis is TOL in norm,
    # the bench's criterion (with ε = TOL, 16 of 399 answers it called solved were up to 1.4e-5).
    solver = pytracik.TRAC_IK(
        chain.root, chain.tip, urdf_text, 0.005, TOL / 3**0.5, pytracik.SolveType.Speed
    )
    if pytracik.get_num_joints(solver) != chain.dof:
        return {
            "trac-ik": {
                "installed": True,
                "error": f"its chain has {pytracik.get_num_joints(solver)} joints",
            }
        }
    # TRAC-IK takes a joint's <safety_controller> soft limits where there is one (the Panda's
    # file gives no soft_lower_limit: it read 0 for every lower limit, and solved nothing); every
    # solver here works within the URDF's <limit>.
    pytracik.set_joint_limits(
        solver, [float(v) for v in chain.lower], [float(v) for v in chain.upper]
    )
    mid = chain.mid_pose()
    qs, times = [], []
    for t in targets:
        qx, qy, qz, qw = rotation_to_quaternion(t[:3, :3])
        x, y, z = (float(v) for v in t[:3, 3])
        start = time.perf_counter()
        r = pytracik.ik(solver, mid, x, y, z, qx, qy, qz, qw)
        times.append(time.perf_counter() - start)
        qs.append(np.asarray(r[1:], dtype=float) if r[0] >= 0 else mid)
    result = summarise(
        chain, targets, np.stack(qs), times, {"installed": True, "version": "pytracik 0.0.3"}
    )
    log(f"  trac-ik: {result['solve_rate']:.4%}, median {result['median_ms']:.3f} ms")
    return {"trac-ik": result}


def bench_arm(urdf: Path, tip: str | None, args, log) -> dict:
    from services.kinematics.urdf_arm import parse_urdf_arm
    from services.kinematics.urdf_files import parse_xacro_args, read_urdf_text

    text = read_urdf_text(urdf, parse_xacro_args(args.xacro_args))
    arm = parse_urdf_arm(text, tip, base_dir=urdf.parent, name=urdf.name.split(".")[0])
    chain = arm.chain
    log(f"== {chain.name}: {chain.dof} joints, {chain.root} -> {chain.tip}")
    rng = np.random.default_rng(args.seed)
    configurations = rng.uniform(chain.lower, chain.upper, (args.n, chain.dof))
    targets = chain.fk(configurations)
    model, metrics, bootstrap_s = bootstrap_model(text, chain.tip, args.train_budget, log)
    solvers = ik_spatial.run_ours(model, targets, configurations, args.seed + 1, log)
    only = model.position_only
    if not args.no_compare:
        if not only:
            solvers.update(run_tracik(text, chain, targets[: args.peer_n], log))
        # Meshes and packages do not change kinematics: the peers get the file with them stripped.
        with tempfile.TemporaryDirectory() as tmp:
            bare = Path(tmp) / urdf.name.replace(".xacro", "")
            bare.write_text(text)
            for name, run, n in (
                ("rtb ik_LM", ik_spatial.run_rtb, args.peer_n),
                ("ikpy", ik_spatial.run_ikpy, args.ikpy_n),
            ):
                try:
                    solvers.update(
                        run(bare, chain, targets[:n], args.benchdeps, log, position_only=only)
                    )
                except Exception as exc:  # noqa: BLE001 - a peer that fails on this arm is reported, not fatal
                    log(f"  {name}: failed on this arm: {exc!r}")
                    solvers[name] = {"installed": True, "error": f"failed on this arm: {exc!r}"}
    return {
        "urdf": str(urdf),
        "tip": chain.tip,
        "dof": chain.dof,
        "position_only": only,
        "bootstrap_s": bootstrap_s,
        "seed_model": {"architecture": model.architecture(), "metrics": metrics},
        "solvers": solvers,
        "checks": goal_checks(solvers, bootstrap_s, chain.dof),
    }


def goal_checks(solvers: dict, bootstrap_s: float, dof: int) -> list[dict]:
    """The issue's goals for one arm: (goal, met or None when not measurable, the numbers)."""
    ours, mid = solvers["pinn+dls"], solvers["dls (mid seed)"]
    peers = {
        k: v
        for k, v in solvers.items()
        if k in ("trac-ik", "rtb ik_LM", "ikpy") and v.get("median_ms")
    }
    checks = [
        ("solved ≥ 99.9 %, none outside the limits", ours["solve_rate"] >= GOALS["solve_rate"] and ours["within_limits"] == 1.0,
         f"{ours['solve_rate']:.2%}, within limits {ours['within_limits']:.2%}"),
        ("median ≤ 0.7 × dls (mid seed)", ours["median_ms"] <= GOALS["vs_mid_seed_median"] * mid["median_ms"],
         f"{ours['median_ms']:.3f} vs {mid['median_ms']:.3f} ms (×{ours['median_ms'] / mid['median_ms']:.2f})"),
        ("p99 ≤ 0.5 × dls (mid seed)", ours["p99_ms"] <= GOALS["vs_mid_seed_p99"] * mid["p99_ms"],
         f"{ours['p99_ms']:.3f} vs {mid['p99_ms']:.3f} ms (×{ours['p99_ms'] / mid['p99_ms']:.2f})"),
        ("solved no lower than dls (mid seed)", ours["solve_rate"] >= mid["solve_rate"], f"{ours['solve_rate']:.2%} vs {mid['solve_rate']:.2%}"),
        ("default model within 120 s", bootstrap_s <= GOALS["bootstrap_s"], f"{bootstrap_s:.0f} s"),
    ]  # fmt: skip
    if dof >= 6 and peers:
        name, fastest = min(peers.items(), key=lambda kv: kv[1]["median_ms"])
        best_rate = max(p["solve_rate"] for p in peers.values())
        checks.append(("median ≤ 0.8 × the fastest peer's, solved ≥ the best peer's",
                       ours["median_ms"] <= GOALS["vs_fastest_peer"] * fastest["median_ms"] and ours["solve_rate"] >= best_rate,
                       (f"{ours['median_ms']:.3f} vs {name} {fastest['median_ms']:.3f} ms (×{ours['median_ms'] / fastest['median_ms']:.2f}); "
                        f"{ours['solve_rate']:.2%} vs best peer {best_rate:.2%}")))  # fmt: skip
    return [{"goal": g, "met": met, "numbers": n} for g, met, n in checks]


def markdown(report: dict) -> str:
    env = report["environment"]
    lines = [
        "# IK for any arm from its URDF (`python -m bench.ik_urdf`)",
        "",
        (
            f"{report['n']:,} reachable targets per arm (FK of configurations uniform within the limits, seed {report['seed']}); "
            f"full poses at six joints or more, positions below. Solved = within the limits and {TOL:g} m ({TOL:g} rad). "
            f"Machine: {env['cpu']}, {env['cores']} cores (load {env['load_before']} before, {env['load_after']} after); "
            "times are per target, wall clock, one thread, every solver in the same run."
        ),
        "",
    ]
    for r in report["arms"]:
        lines += [
            f"## {Path(r['urdf']).name} (tip {r['tip']}, {r['dof']} joints{', positions' if r['position_only'] else ''})",
            "",
            f"Default model (the fleet bootstrap's config) trained in {r['bootstrap_s']:.0f} s.",
            "",
            *ik_spatial.table(r["solvers"]),
            "",
        ]
        for c in r["checks"]:
            mark = "not measured" if c["met"] is None else ("met" if c["met"] else "**missed**")
            lines.append(f"- {c['goal']}: {mark} ({c['numbers']})")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--urdf", type=Path, action="append", default=[], help="an arm's URDF (repeatable)"
    )
    parser.add_argument(
        "--tip", action="append", default=[], help="its tip link (one per --urdf, in order)"
    )
    parser.add_argument(
        "--project-arms", action="store_true", help="every arm the project ships or generates"
    )
    parser.add_argument(
        "--xacro-args", default="", help='with .xacro files: their arguments, "a:=1 b:=2"'
    )
    parser.add_argument("--n", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--train-budget",
        type=float,
        default=60.0,
        help="the default model's budget (s); the bootstrap's is 60",
    )
    parser.add_argument(
        "--peer-n", type=int, default=None, help="targets for TRAC-IK and ik_LM (default: all)"
    )
    parser.add_argument(
        "--ikpy-n", type=int, default=500, help="targets for ikpy (tens of ms each)"
    )
    parser.add_argument("--benchdeps", type=Path, default=Path("/tmp/benchdeps"))
    parser.add_argument("--no-compare", action="store_true")
    parser.add_argument("--json", type=Path, default=RESULTS / "ik_urdf.json")
    parser.add_argument("--md", type=Path, default=RESULTS / "ik_urdf.md")
    args = parser.parse_args(argv)
    arms = [(p, args.tip[i] if i < len(args.tip) else None) for i, p in enumerate(args.urdf)]
    if args.project_arms:
        arms += project_arms(Path("out/bench/arms"))
    if not arms:
        parser.error("give --urdf PATH (and --tip LINK) or --project-arms")

    import torch

    def log(msg: str) -> None:
        print(msg, flush=True)

    report = {
        "n": args.n,
        "seed": args.seed,
        "goals": GOALS,
        "environment": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "load_before": [round(v, 2) for v in os.getloadavg()],
        },
        "arms": [],
    }
    for urdf, tip in arms:
        report["arms"].append(bench_arm(urdf, tip, args, log))
    ik_spatial.write_report(report, args.json, args.md, markdown, log)
    return 0


if __name__ == "__main__":
    ik_spatial.exit_quietly(main())
