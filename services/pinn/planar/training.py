"""Training: full-batch Adam on the PINN loss, then a second-order polish; deterministic per seed.

The sets are small (the paper's line: 30 labelled points and a few hundred collocation points;
a workspace model: a few thousand), so every step sees the whole set: no minibatch noise, and the
same seed gives the same model. Adam runs the `epochs` (the paper's unit), its learning rate
decayed on a cosine to 1 % of `learning_rate`. Then a polish brings the last digits, which a
first-order method reaches only very slowly on an MLP (its Jacobian is badly conditioned: Adam
and L-BFGS both stall near 1e-6 of loss, ≈0.1–0.3° on the untrained part of the line):
Levenberg–Marquardt on the residuals of the very same loss when the problem is small enough
(residuals × parameters within `POLISH_FLOP_BUDGET` — the paper-sized line problems), L-BFGS
otherwise. Each polish iteration counts as one step of the progress.

`progress` is called every `progress_every` steps and at the end; returning False cancels
(`TrainingCancelled`), so a service can stop a job between steps.

Run it with one torch thread (`torch.set_num_threads(1)`; the CLI and the job worker do): these
nets are too small for intra-op parallelism to pay, and on the shared 2-core box a second thread
only spins — measured 1.5 s with one thread against 22 s with two for the same short line run
under load (bench/results/paper.md repeats the measurement).

Here: the run (`train`) and its measures (`evaluate`, `angle_metrics`); the loss it minimises is
`problem.TrainingProblem`, the optimisers `optimizers`, what it reports and returns `results`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import torch

from services.common.messages import TrainConfig
from services.kinematics.planar2r import Planar2R
from services.pinn.planar import datasets, losses, plots
from services.pinn.planar.model import PinnIK
from services.pinn.planar.optimizers import Adam, polish_lbfgs, polish_lm
from services.pinn.planar.problem import TrainingProblem
from services.pinn.planar.results import TrainingCancelled, TrainProgress, TrainResult

# Accuracy (the paper does not define its own): the share of evaluation points whose predicted
# angles put the end effector within 1 % of the arm's reach (9 mm for the default 0.5 + 0.4 m arm)
# of the target.
ACCURACY_TOL_FRACTION = 0.01
LBFGS_ITERATIONS = 200
LM_ITERATIONS = 100
"""Default polish iterations after Adam (each one counts as an epoch in the progress)."""


def arm_of(config: TrainConfig) -> Planar2R:
    if config.robot.kind != "planar2r":
        raise ValueError(
            f"robot.kind: train() is for the planar 2R arm; {config.robot.kind!r} arms train with spatial_training_config"
        )
    l1, l2 = config.robot.link_lengths
    return Planar2R(float(l1), float(l2))


def build_model(
    config: TrainConfig,
    arm: Planar2R,
    branches: tuple[int, ...],
    activation: str = "tanh",
    features: str = "polar",
) -> PinnIK:
    # The init draws from its own generator: the same seed gives the same weights whatever else
    # the process did with torch's global RNG before.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        return PinnIK(
            arm,
            hidden=config.hidden,
            layers=config.layers,
            activation=activation,
            branches=branches,
            features=features,
        )


POLISH_FLOP_BUDGET = 2e9
"""Levenberg–Marquardt polishes when one of its iterations costs at most this many flops
(2 · residuals · parameters · min(residuals, parameters), the normal-equation product: ≈ 0.1 s
here); bigger problems use L-BFGS."""


def train(
    config: TrainConfig,
    progress: Callable[[TrainProgress], bool | None] | None = None,
    progress_every: int = 100,
    make_plots: bool = True,
    polish_iterations: int | None = None,
    polish: str = "auto",
    activation: str = "tanh",
    features: str = "polar",
) -> TrainResult:
    """Train a PINN (or, with `physics_weight` 0, a plain FNN) as `config` says.

    `polish` is "lm" (Levenberg–Marquardt), "lbfgs", "none" or "auto" (LM when an iteration costs
    at most `POLISH_FLOP_BUDGET`, else L-BFGS); `polish_iterations` defaults to 100 for LM and
    200 for L-BFGS. Each polish iteration counts as one step of the progress, after the epochs.
    """
    started = time.perf_counter()
    arm = arm_of(config)
    data = datasets.build(config.dataset, arm, config.seed)
    branches = (1,) if config.dataset.kind == "line" else (1, -1)
    model = build_model(config, arm, branches, activation, features)
    problem = TrainingProblem(model, data, config.physics_weight)
    n_params = sum(p.numel() for p in model.parameters())
    if polish == "auto":
        m = problem.n_residuals
        polish = "lm" if 2 * m * n_params * min(m, n_params) <= POLISH_FLOP_BUDGET else "lbfgs"
    if polish not in ("lm", "lbfgs", "none"):
        raise ValueError(f"polish must be lm, lbfgs, none or auto, got {polish!r}")
    if polish_iterations is None:
        polish_iterations = {"lm": LM_ITERATIONS, "lbfgs": LBFGS_ITERATIONS, "none": 0}[polish]
    polish_iterations = 0 if polish == "none" else max(0, int(polish_iterations))

    history: list[float] = []
    data_hist: list[float] = []
    phys_hist: list[float] = []
    epochs = int(config.epochs)
    total_steps = epochs + polish_iterations
    every = max(1, int(progress_every))

    def record(terms: losses.LossTerms) -> None:
        history.append(float(terms.total.detach()))
        data_hist.append(float(terms.data.detach()))
        phys_hist.append(float(terms.physics.detach()))

    def report(step: int, terms: losses.LossTerms) -> None:
        if progress is None:
            return
        p = TrainProgress(
            min(step, total_steps),
            total_steps,
            history[-1] if history else float(terms.total.detach()),
            float(terms.data.detach()),
            float(terms.physics.detach()),
        )
        if progress(p) is False:
            raise TrainingCancelled(f"cancelled at epoch {step} of {total_steps}")

    opt = Adam(list(model.parameters()))
    lr0, lr_end = config.learning_rate, 0.01 * config.learning_rate
    for epoch in range(1, epochs + 1):
        opt.zero_grad()
        terms = problem.loss()
        terms.total.backward()
        opt.step(
            lr_end + 0.5 * (lr0 - lr_end) * (1 + math.cos(math.pi * (epoch - 1) / max(1, epochs)))
        )
        record(terms)
        if epoch % every == 0 or epoch == epochs:
            report(epoch, terms)

    if polish == "lm" and polish_iterations:
        polish_lm(
            problem,
            polish_iterations,
            lambda k, t: (record(t), (epochs + k) % every == 0 and report(epochs + k, t)),
        )
    elif polish == "lbfgs" and polish_iterations:
        polish_lbfgs(
            problem,
            polish_iterations,
            lambda k, t: (record(t), (epochs + k) % every == 0 and report(epochs + k, t)),
        )

    with torch.no_grad():
        terms = problem.loss()
    report(total_steps, terms)
    train_seconds = time.perf_counter() - started
    metrics = evaluate(model, data)
    metrics.update(
        loss=float(terms.total),
        data_loss=float(terms.data),
        physics_loss=float(terms.physics),
        epochs=float(epochs),
        polish_iterations=float(polish_iterations),
        train_seconds=train_seconds,
        n_train=float(len(data.train_targets)),
        n_collocation=float(len(data.collocation_targets) if problem.use_collocation else 0),
        n_eval=float(len(data.eval_targets)),
        n_parameters=float(n_params),
    )
    model.eval()
    result = TrainResult(model, metrics, history, {}, data_hist, phys_hist, data, polish)
    if make_plots:
        result.plots = plots.training_plots(result, config)
    return result


def evaluate(
    model: PinnIK, data: datasets.IKDataset, targets: np.ndarray | None = None
) -> dict[str, float]:
    """RMSE (deg), accuracy (%) and end-effector error (m) of the raw network on the eval set.

    `targets` replaces the network's inputs (e.g. noisy copies of the evaluation targets); the
    errors are still measured against the true angles and the true targets. For the line, the
    headline `rmse_deg`/`accuracy_pct` are over the untrained part; `_trained` and `_all` beside.
    """
    inputs = data.eval_targets if targets is None else targets
    with torch.no_grad():
        tt = torch.as_tensor(inputs, dtype=torch.float64)
        q = model.angles_from_heads(model.heads(tt, torch.as_tensor(data.eval_elbow)), tt).numpy()
    return angle_metrics(model.arm, q, data.eval_q, data.eval_targets, data.eval_untrained)


def angle_metrics(
    arm: Planar2R, q: np.ndarray, q_true: np.ndarray, targets: np.ndarray, untrained: np.ndarray
) -> dict[str, float]:
    """RMSE over both joints (deg, wrap-safe), accuracy and end-effector error, by region."""
    err = np.degrees(np.abs(np.remainder(q - q_true + math.pi, 2 * math.pi) - math.pi))
    pos = np.linalg.norm(arm.fk(q) - targets, axis=-1)
    tol = ACCURACY_TOL_FRACTION * arm.r_max

    def part(mask: np.ndarray, suffix: str) -> dict[str, float]:
        if not np.any(mask):
            return {}
        return {
            f"rmse_deg{suffix}": float(np.sqrt(np.mean(err[mask] ** 2))),
            f"accuracy_pct{suffix}": float(100.0 * np.mean(pos[mask] <= tol)),
            f"position_error_m_mean{suffix}": float(np.mean(pos[mask])),
            f"position_error_m_max{suffix}": float(np.max(pos[mask])),
        }

    out = part(untrained, "")
    if not np.all(untrained):
        out.update(part(~untrained, "_trained"))
        out.update(part(np.ones_like(untrained), "_all"))
    return out
