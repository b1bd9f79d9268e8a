"""What planar training reports and returns: `TrainProgress` (each report to the progress
callback), `TrainingCancelled` (the callback answered False) and `TrainResult` (the model, its
metrics, loss curves and plots).

A module of its own, below both `training` (which makes them) and `plots` (which draws a
`TrainResult`), so that neither of those imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from services.pinn.planar import datasets
from services.pinn.planar.model import PinnIK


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
