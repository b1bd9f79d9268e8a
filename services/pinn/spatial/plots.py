"""The spatial PINN's training figure as PNG bytes: its physics loss per step."""

from __future__ import annotations

import numpy as np

from services.pinn.figures import LOSS_PNG, figure_class, png_bytes


def spatial_loss_png(history: list[float], name: str, position_only: bool) -> bytes:
    """The spatial PINN's physics loss (its winner-takes-all pose error) per training step."""
    Figure = figure_class()
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.add_subplot()
    ax.semilogy(np.arange(1, len(history) + 1), history, lw=1.0)
    ax.set_xlabel("step")
    ax.set_ylabel("physics loss (pose error of FK(network(pose)))")
    what = "position" if position_only else "full pose"
    ax.set_title(f"{name} {what} PINN, final {history[-1]:.3g}" if history else name)
    ax.grid(True, which="both", alpha=0.3)
    return png_bytes(fig)


def training_plots(history: list[float], name: str, position_only: bool) -> dict[str, bytes]:
    """The figures a spatial model is saved with, by file name (`Registry.save_spatial`)."""
    return {LOSS_PNG: spatial_loss_png(history, name, position_only)}
