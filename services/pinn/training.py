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
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from services.common.messages import TrainConfig
from services.kinematics.planar2r import Planar2R
from services.pinn import datasets, losses
from services.pinn.model import PinnIK

# Accuracy (the paper does not define its own): the share of evaluation points whose predicted
# angles put the end effector within 1 % of the arm's reach (9 mm for the default 0.5 + 0.4 m arm)
# of the target.
ACCURACY_TOL_FRACTION = 0.01
LBFGS_ITERATIONS = 200
LM_ITERATIONS = 100
"""Default polish iterations after Adam (each one counts as an epoch in the progress)."""


@dataclass
class TrainProgress:
    epoch: int
    epochs: int
    loss: float
    data_loss: float
    physics_loss: float


class TrainingCancelled(Exception):
    """The progress callback answered False."""


@dataclass
class TrainResult:
    model: PinnIK
    metrics: dict[str, float]
    loss_history: list[float]
    plots: dict[str, bytes] = field(default_factory=dict)
    """PNG bytes by file name: "loss.png", "predicted_vs_actual.png"."""
    data_loss_history: list[float] = field(default_factory=list)
    physics_loss_history: list[float] = field(default_factory=list)
    dataset: datasets.IKDataset | None = None
    polish: str = "none"
    """The polish that followed Adam: "lm", "lbfgs" or "none"."""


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


class _Problem:
    """The training set as tensors, and the loss and residuals of the model on it."""

    def __init__(self, model: PinnIK, data: datasets.IKDataset, physics_weight: float) -> None:
        t = data.tensors()
        self.model = model
        self.arm = model.arm
        self.lam = float(physics_weight)
        self.use_collocation = self.lam > 0 and t["collocation_targets"].shape[0] > 0
        # labelled and collocation points go through the network in one forward
        if self.use_collocation:
            self.x = torch.cat([t["train_targets"], t["collocation_targets"]])
            elbow = torch.cat([t["train_elbow"], t["collocation_elbow"]])
        else:
            self.x, elbow = t["train_targets"], t["train_elbow"]
        self.n_lab = t["train_targets"].shape[0]
        self.q_true = t["train_q"]
        self.features = model.features(self.x, elbow)

    @property
    def n_physics(self) -> int:
        return self.x.shape[0]

    @property
    def n_residuals(self) -> int:
        return 2 * self.n_lab + (2 * self.n_physics if self.lam > 0 else 0)

    def loss(self) -> losses.LossTerms:
        n = self.n_lab
        q = self.model.angles_from_heads(self.model.net(self.features), self.x)
        return losses.pinn_loss(
            self.arm,
            q[:n],
            self.q_true,
            self.x[:n],
            self.lam,
            q[n:] if self.use_collocation else None,
            self.x[n:] if self.use_collocation else None,
        )

    def residuals_and_jacobian(
        self, with_jacobian: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """r with Σ r² = `loss().total`, and ∂r/∂θ (M × P, θ in `named_parameters` order).

        The network's part of the Jacobian is back-propagated by hand, per sample (an MLP makes
        that a few outer products); the head's part (atan2, FK) comes from autograd, one
        backward per residual component. `torch.func` would do the same but imports
        torch._dynamo on first use — seconds of start-up on this box.
        """
        model, arm, n, lam = self.model, self.arm, self.n_lab, self.lam
        w_data = math.sqrt(1.0 / (2 * n))
        w_phys = math.sqrt(lam / (self.n_physics * losses.physics_scale(arm))) if lam > 0 else 0.0
        linears = model.linear_layers()
        with torch.no_grad():
            a = self.features
            acts, pre = [a], []
            for lin in linears[:-1]:
                z = a @ lin.weight.T + lin.bias
                a = model.activation_fn(z)
                acts.append(a)
                pre.append(z)
            out = a @ linears[-1].weight.T + linears[-1].bias
        out = out.detach().requires_grad_(with_jacobian)
        q = model.angles_from_heads(out, self.x)
        components = [
            losses.wrapped_difference(q[:n], self.q_true)[:, c] * w_data for c in range(2)
        ]
        if lam > 0:
            phys = losses.physics_residual(arm, q, self.x) * w_phys
            components += [phys[:, 0], phys[:, 1]]
        r = torch.cat([c.detach() for c in components])
        if not with_jacobian:
            return r, None
        blocks = []
        for k, comp in enumerate(components):
            (d_out,) = torch.autograd.grad(comp.sum(), out, retain_graph=k < len(components) - 1)
            rows = slice(0, n) if comp.shape[0] == n else slice(0, self.n_physics)
            with torch.no_grad():
                blocks.append(
                    _mlp_param_jacobian(
                        model, linears, [t[rows] for t in acts], [t[rows] for t in pre], d_out[rows]
                    )
                )
        return r, torch.cat(blocks)


def _mlp_param_jacobian(
    model: PinnIK, linears: list, acts: list, pre: list, d_out: torch.Tensor
) -> torch.Tensor:
    """Per-sample ∂(d_out · heads)/∂θ, (N, P): back-propagation kept per sample.

    `acts` are the layer inputs (features, then each hidden activation), `pre` the hidden
    pre-activations."""
    n = d_out.shape[0]
    delta = d_out
    pieces: list[tuple[torch.Tensor, torch.Tensor]] = []
    for i in range(len(linears) - 1, -1, -1):
        pieces.append(((delta[:, :, None] * acts[i][:, None, :]).reshape(n, -1), delta))
        if i > 0:
            delta = (delta @ linears[i].weight) * model.activation_grad(pre[i - 1], acts[i])
    return torch.cat([t for pair in reversed(pieces) for t in pair], 1)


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
    problem = _Problem(model, data, config.physics_weight)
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

    opt = _Adam(list(model.parameters()))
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
        _polish_lm(
            problem,
            polish_iterations,
            lambda k, t: (record(t), (epochs + k) % every == 0 and report(epochs + k, t)),
        )
    elif polish == "lbfgs" and polish_iterations:
        _polish_lbfgs(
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
        from services.pinn import plots

        result.plots = plots.training_plots(result, config)
    return result


class _Adam:
    """Adam (Kingma & Ba), β = (0.9, 0.999), ε = 1e-8: the same update as `torch.optim.Adam`,
    written out because constructing any `torch.optim` optimizer imports torch._dynamo, which
    costs seconds of start-up per training process on this box — more than a whole short run."""

    def __init__(
        self,
        params: list[torch.Tensor],
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = params
        self.b1, self.b2 = betas
        self.eps = eps
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]
        self.t = 0

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, lr: float) -> None:
        self.t += 1
        c1 = 1.0 - self.b1**self.t
        c2 = 1.0 - self.b2**self.t
        for p, m, v in zip(self.params, self.m, self.v):
            if p.grad is None:
                continue
            m.mul_(self.b1).add_(p.grad, alpha=1.0 - self.b1)
            v.mul_(self.b2).addcmul_(p.grad, p.grad, value=1.0 - self.b2)
            p.addcdiv_(m, v.div(c2).sqrt_().add_(self.eps), value=-lr / c1)


def _polish_lbfgs(problem: _Problem, iterations: int, step: Callable) -> None:
    params = list(problem.model.parameters())
    lbfgs = torch.optim.LBFGS(
        params,
        lr=1.0,
        max_iter=iterations,
        max_eval=iterations,
        history_size=50,
        tolerance_grad=1e-14,
        tolerance_change=1e-16,
        line_search_fn="strong_wolfe",
    )
    count = {"n": 0}

    def closure() -> torch.Tensor:
        lbfgs.zero_grad(set_to_none=True)
        terms = problem.loss()
        terms.total.backward()
        count["n"] += 1
        if count["n"] <= iterations:
            step(count["n"], terms)
        return terms.total

    lbfgs.step(closure)
    for k in range(count["n"] + 1, iterations + 1):  # stopped early: keep the step count honest
        with torch.no_grad():
            step(k, problem.loss())


def _polish_lm(problem: _Problem, iterations: int, step: Callable) -> None:
    """Levenberg–Marquardt on the residuals of the loss: min |r(θ + δ)|² ≈ |r + J δ|² + μ |δ|².

    Solved in whichever of the primal (P × P) or dual (M × M) form is smaller. Each iteration is
    one step; a rejected trial raises μ and counts too.
    """
    params = list(problem.model.parameters())

    def get() -> torch.Tensor:
        return torch.cat([p.detach().reshape(-1) for p in params])

    def put(v: torch.Tensor) -> None:
        with torch.no_grad():
            i = 0
            for p in params:
                p.copy_(v[i : i + p.numel()].view_as(p))
                i += p.numel()

    theta = get()
    r, j = problem.residuals_and_jacobian()
    cost = float(r @ r)
    mu = 1e-3
    for k in range(1, iterations + 1):
        with torch.no_grad():
            m, n = j.shape
            if m < n:
                a = j @ j.T
                a.diagonal().add_(mu)
                chol, info = torch.linalg.cholesky_ex(a)
                delta = (
                    -(j.T @ torch.cholesky_solve(r[:, None], chol)[:, 0])
                    if int(info) == 0
                    else None
                )
            else:
                a = j.T @ j
                a.diagonal().add_(mu)
                chol, info = torch.linalg.cholesky_ex(a)
                delta = (
                    -torch.cholesky_solve((j.T @ r)[:, None], chol)[:, 0]
                    if int(info) == 0
                    else None
                )
        accepted = False
        if delta is not None and bool(torch.isfinite(delta).all()):
            put(theta + delta)
            r_new, _ = problem.residuals_and_jacobian(with_jacobian=False)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                theta, cost, accepted = theta + delta, cost_new, True
                r, j = problem.residuals_and_jacobian()
            else:
                put(theta)
        mu = max(mu / 3.0, 1e-12) if accepted else mu * 4.0
        with torch.no_grad():
            terms = problem.loss()
        step(k, terms)
        if mu > 1e10 or cost < 1e-28:
            # converged (no step lowers the cost any more): the remaining steps are no-ops
            for rest in range(k + 1, iterations + 1):
                step(rest, terms)
            break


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
