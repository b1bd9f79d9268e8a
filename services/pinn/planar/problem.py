"""The training problem: the set as tensors, and the PINN loss and its residuals on it.

`TrainingProblem.loss` is what every optimiser step minimises (`losses.pinn_loss` over the
labelled and collocation points, in one forward); `residuals_and_jacobian` gives the same loss as
a sum of squares with its Jacobian, which the Levenberg–Marquardt polish (`optimizers.polish_lm`)
solves on.
"""

from __future__ import annotations

import math

import torch

from services.pinn.planar import datasets, losses
from services.pinn.planar.model import PinnIK


class TrainingProblem:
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
