"""The planar 2R family, the paper's: a PINN that maps a target in the plane to two joint angles.

- `model`: the network (`PinnIK`), wrapped in the arm's geometry (camera → world, wrap-safe angles);
- `losses`: the data loss and the FK physics loss (paper eq. 15–17);
- `datasets`: the paper's line and the whole workspace, labelled / collocation / evaluation points;
- `training`: `train` (full-batch Adam, then a second-order polish) and the accuracy measures,
  built on `problem` (the loss and its residuals on a set), `optimizers` (Adam, L-BFGS,
  Levenberg–Marquardt) and `results` (what a run reports and returns);
- `plots`: the paper's figures 7 and 8 of a run;
- `solver`: the serving path (`HybridSolver`: network seed → DLS steps → the nearer elbow branch),
  with the network on plain arrays (`numpy_mlp`).

Saved and loaded by `services.pinn.registry` (format `pinnbot-pinn-ik/1`).
"""

from services.pinn.planar.datasets import IKDataset, sample_workspace
from services.pinn.planar.losses import LossTerms, pinn_loss
from services.pinn.planar.model import PinnIK
from services.pinn.planar.numpy_mlp import NumpyMLP
from services.pinn.planar.plots import LOSS_PNG, PREDICTED_PNG, training_plots
from services.pinn.planar.problem import TrainingProblem
from services.pinn.planar.results import TrainingCancelled, TrainProgress, TrainResult
from services.pinn.planar.solver import HybridSolver, SolveResult
from services.pinn.planar.training import (
    ACCURACY_TOL_FRACTION,
    angle_metrics,
    arm_of,
    build_model,
    evaluate,
    train,
)

__all__ = [
    "ACCURACY_TOL_FRACTION",
    "LOSS_PNG",
    "PREDICTED_PNG",
    "HybridSolver",
    "IKDataset",
    "LossTerms",
    "NumpyMLP",
    "PinnIK",
    "SolveResult",
    "TrainProgress",
    "TrainResult",
    "TrainingCancelled",
    "TrainingProblem",
    "angle_metrics",
    "arm_of",
    "build_model",
    "evaluate",
    "pinn_loss",
    "sample_workspace",
    "train",
    "training_plots",
]
