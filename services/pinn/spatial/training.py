"""Training the spatial PINN: self-supervised, the FK physics loss, no joint labels.

Each step samples configurations uniformly within the limits, takes their poses by forward
kinematics (`ZChain`) as targets, and minimises the pose error of FK(network(pose)) against the
pose, with autograd through the same FK. Winner-takes-all over the heads (relaxed: the others
keep a small weight), so each head settles on its own branch of the redundant arm's solutions;
the score head learns each head's log loss. Then, for a full-pose model, the local mode
(`local`) in the rest of the budget.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from services.common.messages import SpatialTraining, TrainConfig
from services.kinematics.spatial_ik import pose_error_norms
from services.kinematics.urdf import SerialChain, ZChain, bundled_chain
from services.pinn.spatial.local import (
    CORRECTION_SCALE,
    STEP_INPUT_SCALE,
    LocalTrainConfig,
    train_local,
)
from services.pinn.spatial.model import SpatialPinn


def pose_loss(
    zchain: ZChain, q: Tensor, pos: Tensor, rot: Tensor | None, orientation_weight: float = 0.5
) -> Tensor:
    """Physics loss per candidate: |FK_p(q) − p*|² + w · |FK_R(q) − R*|²_F  (m², ~rad²).

    q (N, K, dof), pos (N, 3), rot (N, 3, 3) → (N, K). |ΔR|²_F = 4(1 − cos θ) ≈ 2θ², so the
    default weight ½ makes one radian of orientation cost about what one metre of position does.
    Autograd runs through the chain's forward kinematics."""
    p, r = zchain.fk_parts(q)
    loss = (p - pos[:, None, :]).pow(2).sum(-1)
    if rot is not None:
        loss = loss + orientation_weight * (r - rot[:, None, :, :]).pow(2).sum((-1, -2))
    return loss


def wta_loss(per_head: Tensor, others_weight: float, root: bool = False) -> Tensor:
    """Relaxed winner-takes-all: the best head's loss, plus `others_weight` × the mean of all;
    with `root` of √loss (a pose error's norm, not its square: the median counts, not the tail)."""
    if root:
        per_head = (per_head + 1e-12).sqrt()
    best = per_head.min(dim=-1).values
    return best.mean() + others_weight * per_head.mean()


# ---------------------------------------------------------------------------- training


_BUS_DEFAULTS = SpatialTraining()
"""The defaults a training job over the bus gets (`TrainConfig.spatial`): the same here."""


@dataclass
class SpatialTrainConfig:
    arm: str = "kuka_iiwa"
    position_only: bool = False
    hidden: int = _BUS_DEFAULTS.hidden
    layers: int = _BUS_DEFAULTS.layers
    heads: int = _BUS_DEFAULTS.heads
    steps: int = _BUS_DEFAULTS.steps
    batch: int = _BUS_DEFAULTS.batch
    # Tried on the iiwa with the squared loss (raw error after training, same steps): lr 2e-3 →
    # 4e-3 → 8e-3 lowered it (9.5 → 5.4 → 4.9 cm); 1.6e-2 raised it again (5.8 cm); 128-wide
    # layers were cheaper but worse (6.5 cm). With the root loss (Panda, 240 s each, 192×3, 12
    # heads): 8e-3 33.1 mm, 4e-3 28.2 mm; batch 2048 at 8e-3 31.1 mm (half the steps).
    learning_rate: float = _BUS_DEFAULTS.learning_rate
    final_learning_rate: float = 2e-5
    others_weight: float = 0.05
    # metres per radian the loss trades (`pose_loss`): the raw error's targets are 10 mm and
    # 0.05 rad, so position matters more per unit. Panda, 240 s each, arm-frame inputs: 0.2 →
    # 11.6 mm / 0.022 rad, 0.1 → 8.9 mm / 0.023 rad, 0.05 → 7.2 mm / 0.029 rad (without the
    # arm-frame inputs 0.5 → 29.0 mm / 0.029 rad, 0.1 → 17.5 mm / 0.042 rad)
    orientation_weight: float = 0.05
    score_weight: float = 0.1
    # the winner's loss as the pose error's norm, not its square (`wta_loss`): Panda, 240 s
    # (14,000 steps) each, raw error of the picked head 38.9 mm / 0.045 rad → 33.1 mm / 0.033 rad
    root_loss: bool = True
    seed: int = 0
    time_budget_s: float | None = None  # stop early (cosine schedule shortened accordingly)
    threads: int = 1
    # The local mode, trained after the global one (full-pose models only): its share of
    # time_budget_s when that is set, else local_steps steps (default: as many as `steps`).
    wrist: bool = True
    arm_frame: bool = True  # `model.arm_frame_inputs` (with `wrist`)
    span: float = 0.97  # of each joint's range the heads reach (`SpatialPinn`): off the limits
    local: bool = True
    local_hidden: int = 256
    local_layers: int = 3
    local_steps: int | None = None
    local_share: float = 0.25
    # the local mode's output scale (rad) and its damped step's input scale (1/rad); measured on
    # the Panda, 120 s each: 0.1 and 1 (the earlier values) 1.5 mm raw, 0.01 and 5 1.0 mm, 0.003
    # and 5 0.83 mm, 0.001 and 5 1.1 mm (the step alone 1.7 mm): the correction is a few mrad
    local_correction_scale: float = CORRECTION_SCALE
    local_step_scale: float = STEP_INPUT_SCALE

    def __post_init__(self) -> None:
        for name in ("hidden", "layers", "heads", "steps", "batch", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)!r}")
        for name in ("learning_rate", "final_learning_rate"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")


def spatial_training_config(config: TrainConfig, threads: int = 1) -> SpatialTrainConfig:
    """The `SpatialTrainConfig` of a job's `TrainConfig` for a URDF arm (the training worker's,
    and the CLI's `train --urdf`: both train the same model)."""
    options = config.spatial
    return SpatialTrainConfig(
        arm=config.robot.name,
        position_only=config.robot.position_only,
        hidden=options.hidden,
        layers=options.layers,
        heads=options.heads,
        steps=options.steps,
        batch=options.batch,
        learning_rate=options.learning_rate,
        seed=config.seed,
        time_budget_s=options.time_budget_s,
        threads=max(1, threads),
    )


@dataclass
class SpatialTrainResult:
    model: SpatialPinn
    config: SpatialTrainConfig
    metrics: dict[str, float]
    loss_history: list[float] = field(default_factory=list)


def sample_poses(
    zchain: ZChain, lower: np.ndarray, upper: np.ndarray, n: int, gen: torch.Generator
) -> tuple[Tensor, Tensor, Tensor]:
    """Configurations uniform within the limits and their tip poses (float32): q, pos, rot."""
    lo = torch.as_tensor(lower, dtype=torch.float32)
    hi = torch.as_tensor(upper, dtype=torch.float32)
    q = lo + (hi - lo) * torch.rand(n, len(lower), generator=gen)
    with torch.no_grad():
        pos, rot = zchain.fk_parts(q)
    return q, pos, rot


def train_spatial(
    config: SpatialTrainConfig,
    chain: SerialChain | None = None,
    progress: Callable[[int, int, float], bool | None] | None = None,
    progress_every: int = 100,
) -> SpatialTrainResult:
    """Self-supervised training on poses sampled from the joint space (see the module docstring),
    then, for a full-pose model with `config.local`, the local mode (`local.train_local`).

    `progress(step, steps, loss)` is called every `progress_every` steps (of each phase);
    returning False stops (the local mode is then not trained)."""
    chain = chain or bundled_chain(config.arm)
    with_local = config.local and not config.position_only
    budget = config.time_budget_s
    global_budget = budget * (1.0 - config.local_share) if budget and with_local else budget
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        torch.manual_seed(config.seed)
        model = SpatialPinn(
            chain,
            config.hidden,
            config.layers,
            config.heads,
            config.position_only,
            config.wrist,
            config.arm_frame,
            config.span,
        )
        started = time.perf_counter()
        local_steps = config.local_steps if config.local_steps is not None else config.steps
        # one progress scale over both phases (a job's progress never goes back)
        total = config.steps + (local_steps if with_local else 0)
        global_progress = local_progress = None
        if progress is not None:
            global_progress = lambda s, _n, loss: progress(s, total, loss)
            local_progress = lambda s, _n, loss: progress(config.steps + s, total, loss)
        history, stopped = _train_global(
            model, config, global_budget, global_progress, progress_every
        )
        model.eval()
        train_time = time.perf_counter() - started
        metrics = evaluate_seeds(model, n=2000, seed=config.seed + 1)
        metrics.update(
            {
                "train_time_s": train_time,
                "steps": float(len(history)),
                "final_physics_loss": float(np.mean(history[-50:])),
            }
        )
        if with_local and not stopped:
            local_config = LocalTrainConfig(
                hidden=config.local_hidden, layers=config.local_layers, steps=local_steps,
                seed=config.seed, threads=config.threads,
                correction_scale=config.local_correction_scale, step_scale=config.local_step_scale,
                time_budget_s=budget * config.local_share if budget else None,
            )  # fmt: skip
            local = train_local(local_config, chain, local_progress, progress_every)
            model.local = local.model
            metrics.update(local.metrics)
            metrics.update(evaluate_two_stage(model, n=2000, seed=config.seed + 1))
        return SpatialTrainResult(model, config, metrics, history)
    finally:
        torch.set_num_threads(previous_threads)


def _train_global(model: SpatialPinn, config: SpatialTrainConfig, budget, progress, every):
    """The global mode's steps: (loss history, whether `progress` stopped them)."""
    chain, zchain = model.chain, model.zchain
    gen = torch.Generator().manual_seed(config.seed)
    opt = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    history: list[float] = []
    started = time.perf_counter()
    lr0, lr1 = config.learning_rate, config.final_learning_rate
    rot_of = (lambda r: None) if config.position_only else (lambda r: r)
    while len(history) < config.steps:
        frac = len(history) / config.steps
        if budget:
            frac = max(frac, (time.perf_counter() - started) / budget)
            if frac >= 1.0:
                break
        for g in opt.param_groups:
            g["lr"] = lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * frac))
        _, pos, rot = sample_poses(zchain, chain.lower, chain.upper, config.batch, gen)
        q, score = model(pos, rot_of(rot))
        per_head = pose_loss(zchain, q, pos, rot_of(rot), config.orientation_weight)
        physics = wta_loss(per_head, config.others_weight, config.root_loss)
        score_loss = (score - torch.log(per_head.detach() + 1e-8)).pow(2).mean()
        loss = physics + config.score_weight * score_loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        history.append(float(physics.detach()))
        step = len(history)
        if (
            progress is not None
            and step % every == 0
            and progress(step, config.steps, history[-1]) is False
        ):
            return history, True
    return history, False


def evaluation_poses(model: SpatialPinn, n: int, seed: int) -> np.ndarray:
    """Fresh target poses (n, 4, 4): FK of configurations uniform within the limits."""
    chain = model.chain
    return model.zchain.fk(
        np.random.default_rng(seed).uniform(chain.lower, chain.upper, (n, chain.dof))
    )


def evaluate_seeds(model: SpatialPinn, n: int = 2000, seed: int = 1) -> dict[str, float]:
    """Raw (unrefined) network error on fresh poses from the joint space: of the head the score
    ranks first, and of the best head in hindsight (m, rad)."""
    targets = evaluation_poses(model, n, seed)
    seeds, score = model.seeds(targets)
    pos_err, rot_err = pose_error_norms(targets[:, None], model.zchain.fk(seeds))
    cost = pos_err**2 + (0.0 if model.position_only else 1.0) * rot_err**2
    ranked = np.argmax(-score, axis=1)
    best = np.argmin(cost, axis=1)
    rows = np.arange(n)
    out = {
        "raw_position_error_median_m": float(np.median(pos_err[rows, ranked])),
        "raw_position_error_mean_m": float(np.mean(pos_err[rows, ranked])),
        "raw_best_head_position_error_median_m": float(np.median(pos_err[rows, best])),
        "score_picks_best_head": float(np.mean(ranked == best)),
    }
    if not model.position_only:
        out["raw_orientation_error_median_rad"] = float(np.median(rot_err[rows, ranked]))
        out["raw_orientation_error_mean_rad"] = float(np.mean(rot_err[rows, ranked]))
        out["raw_best_head_orientation_error_median_rad"] = float(np.median(rot_err[rows, best]))
    return out


def evaluate_two_stage(model: SpatialPinn, n: int = 2000, seed: int = 1) -> dict[str, float]:
    """Raw error of `SpatialPinn.two_stage` (the picked head, then the local mode once) on the
    poses `evaluate_seeds` uses (m, rad)."""
    targets = evaluation_poses(model, n, seed)
    pos, rot = pose_error_norms(targets, model.zchain.fk(model.two_stage(targets)))
    return {
        "two_stage_position_error_median_m": float(np.median(pos)),
        "two_stage_orientation_error_median_rad": float(np.median(rot)),
    }
