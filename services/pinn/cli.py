"""`python -m services.pinn train ...` and `python -m services.pinn infer ...`.

    train  trains a model from a few inputs (the paper's "assistant": link lengths, line, epochs),
           with a progress bar, stores it in the registry (`<data dir>/models`), prints its metrics
           and model id, and deploys it for a robot if asked. With `--urdf PATH [--tip LINK]` the
           spatial PINN of any arm instead, the same model a training job over the bus gives.
    infer  answers IK for world targets (`--target x y`, repeatable) or for targets seen by the
           end-effector camera (`--relative x y --joints q1 q2`), as JSON on stdout.

The data dir defaults to $PINNBOT_DATA_DIR, else out/data (read here, at the edge, only).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from pydantic import ValidationError

from services.common.messages import (
    LineDataset,
    Planar2RSpec,
    SpatialTraining,
    TrainConfig,
    UrdfSpec,
    WorkspaceDataset,
)


def _data_dir_default() -> str:
    return os.environ.get("PINNBOT_DATA_DIR", "out/data")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m services.pinn",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="command", required=True)

    line, ws = LineDataset(), WorkspaceDataset()
    cfg = TrainConfig()
    t = sub.add_parser("train", help="train a model and store it in the registry")
    t.add_argument(
        "--link-lengths",
        nargs=2,
        type=float,
        metavar=("L1", "L2"),
        default=list(Planar2RSpec().link_lengths),
        help="metres (default %(default)s)",
    )
    t.add_argument(
        "--dataset",
        choices=["line", "workspace"],
        default="line",
        help="default %(default)s (the paper's)",
    )
    g = t.add_argument_group("line dataset (y = slope·x + intercept)")
    g.add_argument("--slope", type=float, default=line.slope)
    g.add_argument("--intercept", type=float, default=line.intercept, help="metres")
    g.add_argument("--x-min", type=float, default=line.x_min, help="metres")
    g.add_argument("--x-max", type=float, default=line.x_max, help="metres")
    g.add_argument(
        "--train-fraction",
        type=float,
        default=line.train_fraction,
        help="labelled share of the line, by x",
    )
    g.add_argument(
        "--band",
        type=float,
        default=line.collocation_band,
        help="collocation band half-width across the line (m)",
    )
    g2 = t.add_argument_group("both datasets")
    g2.add_argument(
        "--n-train",
        type=int,
        default=None,
        help=f"labelled points (line {line.n_train}, workspace {ws.n_train})",
    )
    g2.add_argument(
        "--n-eval",
        type=int,
        default=None,
        help=f"evaluation points (line {line.n_eval}, workspace {ws.n_eval})",
    )
    g2.add_argument(
        "--n-collocation",
        type=int,
        default=None,
        help=f"unlabelled physics points (line {line.n_collocation}, workspace {ws.n_collocation})",
    )
    t.add_argument("--epochs", type=int, default=cfg.epochs)
    t.add_argument(
        "--lambda",
        dest="physics_weight",
        type=float,
        default=cfg.physics_weight,
        help="physics-loss weight λ (default %(default)s, the paper's)",
    )
    t.add_argument("--lr", type=float, default=cfg.learning_rate)
    t.add_argument("--seed", type=int, default=cfg.seed)
    t.add_argument("--hidden", type=int, default=cfg.hidden)
    t.add_argument("--layers", type=int, default=cfg.layers)
    u = t.add_argument_group("a spatial arm from its URDF (instead of the planar arm)")
    spatial = SpatialTraining()
    u.add_argument("--urdf", type=Path, default=None, help="the arm's URDF or xacro file")
    u.add_argument(
        "--tip", default="", help="its end-effector link (default: the chain's single leaf)"
    )
    u.add_argument(
        "--xacro-args", default="", help="a xacro's arguments, name:=value separated by spaces"
    )
    u.add_argument(
        "--position-only",
        action="store_true",
        help="positions only (default for fewer than 6 joints)",
    )
    u.add_argument("--steps", type=int, default=spatial.steps)
    u.add_argument("--heads", type=int, default=spatial.heads)
    u.add_argument(
        "--seconds", type=float, default=None, help="time budget (the schedule shortened to fit)"
    )
    t.add_argument(
        "--out",
        "--data-dir",
        dest="data_dir",
        default=None,
        help="data dir; the registry is <dir>/models (default $PINNBOT_DATA_DIR or out/data)",
    )
    t.add_argument(
        "--deploy", metavar="ROBOT", default=None, help="deploy the model for this robot id"
    )
    t.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    t.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1: fastest for these small nets)",
    )

    i = sub.add_parser("infer", help="IK with a stored model, JSON on stdout")
    i.add_argument(
        "--model",
        default="deployed",
        help="model id, or 'deployed' (default) for the robot's deployed model",
    )
    i.add_argument("--robot", default="arm0")
    i.add_argument(
        "--target",
        nargs=2,
        type=float,
        action="append",
        metavar=("X", "Y"),
        help="world target (m), repeatable",
    )
    i.add_argument(
        "--relative",
        nargs=2,
        type=float,
        action="append",
        metavar=("X", "Y"),
        help="target in the camera frame (m), repeatable; needs --joints",
    )
    i.add_argument(
        "--joints",
        nargs=2,
        type=float,
        metavar=("Q1", "Q2"),
        help="current joint angles (rad): the camera pose and the branch to stay near",
    )
    i.add_argument("--out", "--data-dir", dest="data_dir", default=None)
    return ap


def _train_config(a: argparse.Namespace) -> TrainConfig:
    extra = {
        k: v
        for k, v in (
            ("n_train", a.n_train),
            ("n_eval", a.n_eval),
            ("n_collocation", a.n_collocation),
        )
        if v is not None
    }
    if a.dataset == "line":
        dataset: LineDataset | WorkspaceDataset = LineDataset(
            slope=a.slope,
            intercept=a.intercept,
            x_min=a.x_min,
            x_max=a.x_max,
            train_fraction=a.train_fraction,
            collocation_band=a.band,
            **extra,
        )
    else:
        dataset = WorkspaceDataset(**extra)
    return TrainConfig(
        robot=Planar2RSpec(link_lengths=a.link_lengths),
        dataset=dataset,
        physics_weight=a.physics_weight,
        epochs=a.epochs,
        learning_rate=a.lr,
        seed=a.seed,
        hidden=a.hidden,
        layers=a.layers,
    )


def _urdf_config(a: argparse.Namespace) -> TrainConfig:
    """The job config for `--urdf`: the file read and checked (UrdfError naming what is wrong)."""
    from services.common.robots import spec_chain
    from services.kinematics.urdf_files import parse_xacro_args, read_urdf_text

    text = read_urdf_text(a.urdf, parse_xacro_args(a.xacro_args) if a.xacro_args else None)
    spec = UrdfSpec(urdf=text, name=a.urdf.name.split(".")[0] or "arm", tip_link=a.tip)
    chain = spec_chain(spec)
    spec = spec.model_copy(
        update={"tip_link": chain.tip, "position_only": a.position_only or chain.dof < 6}
    )
    hidden = a.hidden if a.hidden != TrainConfig().hidden else SpatialTraining().hidden
    layers = a.layers if a.layers != TrainConfig().layers else SpatialTraining().layers
    spatial = SpatialTraining(
        hidden=hidden, layers=layers, heads=a.heads, steps=a.steps, time_budget_s=a.seconds
    )
    return TrainConfig(robot=spec, spatial=spatial, seed=a.seed)


def cmd_train_urdf(a: argparse.Namespace) -> int:
    config = _urdf_config(a)  # the file checked before paying for the torch import

    from tqdm import tqdm

    from services.common.robots import spec_chain
    from services.pinn.registry import Registry
    from services.pinn.spatial import plots, spatial_training_config, train_spatial

    registry = Registry(Path(a.data_dir or _data_dir_default()) / "models")
    spatial = spatial_training_config(config, a.threads)
    chain = spec_chain(config.robot)
    bar = tqdm(
        total=spatial.steps, unit="step", file=sys.stderr, dynamic_ncols=True, mininterval=0.2
    )

    def progress(step: int, steps: int, loss: float) -> bool:
        bar.total, bar.n = steps, step
        bar.set_postfix(loss=f"{loss:.3g}", refresh=False)
        bar.refresh()
        return True

    try:
        result = train_spatial(spatial, chain=chain, progress=progress, progress_every=10)
    finally:
        bar.close()
    figures = (
        {}
        if a.no_plots
        else plots.training_plots(result.loss_history, chain.name, spatial.position_only)
    )
    model_id = registry.save_spatial(result, config, figures)
    if a.deploy:
        registry.deploy(a.deploy, model_id)
    _print_metrics(result.metrics)
    print(f"chain     {chain.name}: {chain.dof} joints, {chain.root} -> {chain.tip}")
    print(f"model_id  {model_id}" + (f"  (deployed for {a.deploy})" if a.deploy else ""))
    return 0


def _print_metrics(metrics: dict) -> None:
    width = max((len(k) for k in metrics), default=1)
    for k, v in sorted(metrics.items()):
        print(f"{k:<{width}}  {v:.6g}")


def cmd_train(a: argparse.Namespace) -> int:
    if a.urdf is not None:
        return cmd_train_urdf(a)
    config = _train_config(a)  # validate before paying for the torch import

    import torch
    from tqdm import tqdm

    from services.pinn.planar import TrainProgress, train
    from services.pinn.registry import Registry

    torch.set_num_threads(max(1, a.threads))
    registry = Registry(Path(a.data_dir or _data_dir_default()) / "models")
    bar = tqdm(total=1, unit="epoch", file=sys.stderr, dynamic_ncols=True, mininterval=0.2)

    def progress(p: TrainProgress) -> None:
        if bar.total != p.epochs:
            bar.total = p.epochs
        bar.n = p.epoch
        bar.set_postfix(
            loss=f"{p.loss:.3g}",
            data=f"{p.data_loss:.2g}",
            phys=f"{p.physics_loss:.2g}",
            refresh=False,
        )
        bar.refresh()

    try:
        result = train(
            config, progress, progress_every=max(1, config.epochs // 200), make_plots=not a.no_plots
        )
    finally:
        bar.close()
    model_id = registry.save(result, config, result.metrics, result.plots)
    if a.deploy:
        registry.deploy(a.deploy, model_id)
    _print_metrics(result.metrics)
    print(f"model_id  {model_id}" + (f"  (deployed for {a.deploy})" if a.deploy else ""))
    return 0


def cmd_infer(a: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from services.pinn.planar import HybridSolver
    from services.pinn.registry import Registry

    # One intra-op thread: inference on a tiny MLP gains nothing from more, and the box is shared.
    torch.set_num_threads(1)
    if bool(a.target) == bool(a.relative):
        raise SystemExit(
            "infer: give --target x y (repeatable) or --relative x y with --joints, not both"
        )
    if a.relative and a.joints is None:
        raise SystemExit("infer: --relative needs --joints q1 q2 (the pose the camera saw it from)")
    registry = Registry(Path(a.data_dir or _data_dir_default()) / "models")
    model_id = registry.deployed(a.robot) if a.model == "deployed" else a.model
    if model_id is None:
        raise SystemExit(f"infer: no model deployed for robot {a.robot!r}")
    try:
        solver = HybridSolver(registry.load(model_id))
    except KeyError:
        raise SystemExit(f"infer: unknown model {model_id!r}") from None
    except ValueError as exc:
        raise SystemExit(f"infer: {exc}") from None
    solver.model_id = model_id
    started = time.perf_counter()
    if a.relative:
        result = solver.solve_relative(np.array(a.relative), np.array(a.joints))
    else:
        result = solver.solve(np.array(a.target), None if a.joints is None else np.array(a.joints))
    elapsed_ms = (time.perf_counter() - started) * 1e3
    print(
        json.dumps(
            {
                "model_id": model_id,
                "joint_positions": result.joint_positions.tolist(),
                "reachable": result.reachable.tolist(),
                "position_error_m": result.position_error_m.tolist(),
                "raw_position_error_m": result.raw_position_error_m.tolist(),
                "world_targets": result.world_targets.tolist(),
                "elapsed_ms": elapsed_ms,
            },
            indent=2,
        )
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        if a.command == "train":
            return cmd_train(a)
        return cmd_infer(a)
    except ValidationError as exc:
        err = exc.errors(include_input=False)[0]
        print(f"error: {'.'.join(str(p) for p in err['loc'])}: {err['msg']}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
