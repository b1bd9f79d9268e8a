"""The PINN's loss (paper eq. 15–17): data MSE on joint angles + λ · physics loss.

The physics loss is the squared distance between the end effector at the predicted angles —
forward kinematics in torch, the same function the numpy side runs — and the target, so its
gradient comes through autograd. It is divided by l1·l2, the scale of the arm's Jacobian
(|det J| = l1·l2·|sin θ2|, so |δx|² ≈ l1·l2·|δθ|² on average): a joint error of δ rad then costs
about δ² in both terms, the loss is dimensionless, and λ means the same for a 0.9 m arm and a
9 m arm. The squared distance (not the distance) keeps the gradient smooth at zero error.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from services.kinematics.planar2r import Planar2R


def wrapped_difference(a: Tensor, b: Tensor) -> Tensor:
    """a − b as an angle in (−π, π], so that π and −π are no error apart."""
    d = a - b
    return torch.atan2(torch.sin(d), torch.cos(d))


def data_loss(q_pred: Tensor, q_true: Tensor) -> Tensor:
    """Mean squared joint-angle error (rad²), wrap-safe."""
    return wrapped_difference(q_pred, q_true).pow(2).mean()


def physics_residual(arm: Planar2R, q_pred: Tensor, targets: Tensor) -> Tensor:
    """FK(q̂) − target (N, 2), metres."""
    return arm.fk(q_pred) - targets


def physics_scale(arm: Planar2R) -> float:
    """The squared length the physics loss is measured in: l1·l2 (m²)."""
    return arm.l1 * arm.l2


def physics_loss(arm: Planar2R, q_pred: Tensor, targets: Tensor) -> Tensor:
    """Mean squared end-effector distance to the target over l1·l2 (dimensionless)."""
    return physics_residual(arm, q_pred, targets).pow(2).sum(-1).mean() / physics_scale(arm)


@dataclass
class LossTerms:
    total: Tensor
    data: Tensor
    physics: Tensor


def pinn_loss(
    arm: Planar2R,
    q_labelled: Tensor,
    q_true: Tensor,
    labelled_targets: Tensor,
    physics_weight: float,
    q_collocation: Tensor | None = None,
    collocation_targets: Tensor | None = None,
) -> LossTerms:
    """Data loss on the labelled points + λ · physics loss on labelled and collocation points."""
    data = data_loss(q_labelled, q_true)
    if q_collocation is not None and q_collocation.shape[0] > 0:
        q_phys = torch.cat([q_labelled, q_collocation])
        t_phys = torch.cat([labelled_targets, collocation_targets])
    else:
        q_phys, t_phys = q_labelled, labelled_targets
    physics = physics_loss(arm, q_phys, t_phys)
    total = data + physics_weight * physics if physics_weight else data + 0.0 * physics
    return LossTerms(total=total, data=data, physics=physics)
