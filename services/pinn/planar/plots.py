"""The paper's figures 7 and 8 as PNG bytes: the loss curve and predicted vs actual angles."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from services.pinn.figures import LOSS_PNG, figure_class, png_bytes

if TYPE_CHECKING:  # pragma: no cover
    from services.common.messages import TrainConfig
    from services.pinn.planar.results import TrainResult

PREDICTED_PNG = "predicted_vs_actual.png"


def loss_png(result: TrainResult, config: TrainConfig) -> bytes:
    Figure = figure_class()
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.add_subplot()
    steps = np.arange(1, len(result.loss_history) + 1)
    ax.semilogy(steps, result.loss_history, label="total", lw=1.2)
    if result.data_loss_history:
        ax.semilogy(steps, result.data_loss_history, label="data (rad²)", lw=0.8)
    if result.physics_loss_history and config.physics_weight > 0:
        ax.semilogy(steps, result.physics_loss_history, label="physics (|FK − x|² / l1·l2)", lw=0.8)
    epochs = int(config.epochs)
    if len(steps) > epochs:
        ax.axvline(epochs, color="grey", ls=":", lw=0.8)
        label = {"lm": "Levenberg–Marquardt", "lbfgs": "L-BFGS"}.get(
            getattr(result, "polish", ""), "polish"
        )
        ax.text(epochs, ax.get_ylim()[1], f" {label}", va="top", fontsize=8, color="grey")
    ax.set_xlabel("epoch (then polish iterations)")
    ax.set_ylabel("loss")
    ax.set_title(
        f"training loss, λ = {config.physics_weight:g}, final {result.loss_history[-1]:.3g}"
    )
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return png_bytes(fig)


def predicted_png(result: TrainResult, config: TrainConfig) -> bytes:
    import torch

    data = result.dataset
    Figure = figure_class()
    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    with torch.no_grad():
        tt = torch.as_tensor(data.eval_targets)
        q = result.model.angles_from_heads(
            result.model.heads(tt, torch.as_tensor(data.eval_elbow)), tt
        ).numpy()
    if data.kind == "line":
        ax = fig.add_subplot()
        x = data.eval_x
        for j, color in ((0, "C0"), (1, "C1")):
            ax.plot(x, np.degrees(data.eval_q[:, j]), color=color, lw=1.5, label=f"θ{j + 1} actual")
            ax.plot(
                x,
                np.degrees(q[:, j]),
                color=color,
                ls="none",
                marker=".",
                ms=4,
                label=f"θ{j + 1} predicted",
            )
        if np.any(data.eval_untrained):
            ax.axvspan(
                x[data.eval_untrained].min(),
                x.max(),
                color="grey",
                alpha=0.12,
                label="untrained part",
            )
        ax.set_xlabel("target x on the line (m)")
        ax.set_ylabel("joint angle (deg)")
        ax.set_title(
            f"predicted vs actual, RMSE on the untrained part {result.metrics.get('rmse_deg', math.nan):.3g}°"
        )
        ax.legend(fontsize=8, ncol=2)
        ax.grid(True, alpha=0.3)
    else:
        for j in range(2):
            ax = fig.add_subplot(1, 2, j + 1)
            ax.plot(np.degrees(data.eval_q[:, j]), np.degrees(q[:, j]), ".", ms=2)
            ax.plot([-180, 180], [-180, 180], "k-", lw=0.5)
            ax.set_xlabel(f"θ{j + 1} actual (deg)")
            ax.set_ylabel(f"θ{j + 1} predicted (deg)")
            ax.set_aspect("equal")
            ax.grid(True, alpha=0.3)
        fig.suptitle(
            f"predicted vs actual, random workspace targets, RMSE {result.metrics.get('rmse_deg', math.nan):.3g}°"
        )
    return png_bytes(fig)


def training_plots(result: TrainResult, config: TrainConfig) -> dict[str, bytes]:
    return {LOSS_PNG: loss_png(result, config), PREDICTED_PNG: predicted_png(result, config)}
