"""The optimisers of planar training: Adam for the epochs, then the second-order polish
(L-BFGS, or Levenberg–Marquardt on the loss's residuals) that brings the last digits.

Each polish calls `step(k, terms)` once per iteration k (1-based) with the loss terms after it, so
that the trainer records the curve and reports progress; a polish that converges early still calls
it for the remaining iterations (the step count stays what was asked).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from services.pinn.planar.problem import TrainingProblem


class Adam:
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


def polish_lbfgs(problem: TrainingProblem, iterations: int, step: Callable) -> None:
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


def polish_lm(problem: TrainingProblem, iterations: int, step: Callable) -> None:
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
