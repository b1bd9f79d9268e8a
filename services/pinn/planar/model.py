"""The PINN: an MLP that maps a target to joint angles, wrapped in the arm's geometry.

As in the paper, the forward pass takes what the camera sees — a target relative to the end
effector — and the current joint angles, converts it to the world frame itself (eq. 9–10), and
only then asks the network. Angles come out wrap-safe: the last layer gives (cos, sin) pairs that
`atan2` turns into angles, so θ = π and θ = −π are the same output and no angle is ever clipped.

The network's input is the world target scaled by the arm's reach (so one architecture fits any
link lengths) and the elbow branch to answer on (+1 or −1), taken from the current pose: a
workspace model learns both branches, a line model the one its labels came from.

It is served by `solver.HybridSolver`, which `services.pinn.serving.solver_for` builds for it.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor, nn

from services.kinematics.planar2r import Planar2R
from services.pinn import family


class Tanh(nn.Module):
    """tanh as 2·σ(2x) − 1: the same function, about 3× faster than torch.tanh on this CPU
    (torch's tanh kernel is slow here; its sigmoid is not), backward included."""

    def forward(self, x: Tensor) -> Tensor:
        return 2.0 * torch.sigmoid(2.0 * x) - 1.0


ACTIVATIONS = {"tanh": Tanh, "silu": nn.SiLU}
FEATURES = ("polar", "cartesian")
N_OUTPUTS = 4


def elbow_of(q: Tensor) -> Tensor:
    """+1 for θ2 in [0, π), −1 for θ2 in [−π, 0) (angles wrapped first)."""
    t2 = torch.remainder(q[..., 1] + math.pi, 2 * math.pi) - math.pi
    return torch.where(t2 >= 0, 1.0, -1.0).to(q.dtype)


class PinnIK(nn.Module):
    """Joint angles (N, 2) for targets (N, 2); see the module docstring."""

    kind = family.PLANAR
    arm: Planar2R

    def __init__(
        self,
        arm: Planar2R | None = None,
        hidden: int = 64,
        layers: int = 3,
        activation: str = "tanh",
        branches: tuple[int, ...] = (1, -1),
        features: str = "polar",
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        if not branches or any(b not in (1, -1) for b in branches):
            raise ValueError(f"branches must be a non-empty subset of (1, -1), got {branches!r}")
        if features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {features!r}")
        self.arm = arm if arm is not None else Planar2R()
        self.input_features = features
        self.hidden = int(hidden)
        self.layers = int(layers)
        self.activation = activation
        self.branches = tuple(int(b) for b in branches)
        dims = [self.n_inputs] + [self.hidden] * self.layers
        blocks: list[nn.Module] = []
        for d_in, d_out in itertools.pairwise(dims):
            blocks += [nn.Linear(d_in, d_out), ACTIVATIONS[activation]()]
        blocks.append(nn.Linear(dims[-1], N_OUTPUTS))
        self.net = nn.Sequential(*blocks)
        self.double()

    # ------------------------------------------------------------ description (for the registry)

    @property
    def n_inputs(self) -> int:
        return 2 if self.input_features == "polar" else 3

    @property
    def reach(self) -> float:
        return self.arm.r_max

    def architecture(self) -> dict:
        return {
            "kind": "pinn_ik_mlp",
            "features": self.input_features,
            "inputs": self.n_inputs,
            "outputs": N_OUTPUTS,
            "hidden": self.hidden,
            "layers": self.layers,
            "activation": self.activation,
            "branches": list(self.branches),
            "dtype": "float64",
        }

    def activation_fn(self, z: Tensor) -> Tensor:
        return self.net[1](z)

    def activation_grad(self, z: Tensor, a: Tensor) -> Tensor:
        """d act/dz at pre-activation z, whose activation is a."""
        if self.activation == "tanh":
            return 1.0 - a * a
        sig = torch.sigmoid(z)
        return sig * (1.0 + z * (1.0 - sig))

    def linear_layers(self) -> list[nn.Linear]:
        return [m for m in self.net if isinstance(m, nn.Linear)]

    # ------------------------------------------------------------ forward

    def elbow_input(self, current_q: Tensor | None, n: int, like: Tensor) -> Tensor:
        """The branch each target is answered on: the current pose's, if this model learned it."""
        if current_q is None or len(self.branches) == 1:
            return torch.full((n,), float(self.branches[0]), dtype=like.dtype, device=like.device)
        current_q = (
            current_q.to(like.dtype).expand(n, 2)
            if current_q.dim() == 1
            else current_q.to(like.dtype)
        )
        return elbow_of(current_q)

    def features(self, world: Tensor, elbow: Tensor) -> Tensor:
        if self.input_features == "polar":
            # r from [r_min, r_max] onto [−1, 1]: tanh units see a centred, unit-range input.
            r = torch.sqrt(world[..., 0] ** 2 + world[..., 1] ** 2)
            lo, hi = self.arm.r_min, self.arm.r_max
            return torch.stack([(2.0 * r - lo - hi) / (hi - lo), elbow], dim=-1)
        return torch.cat([world / self.reach, elbow[..., None]], dim=-1)

    def heads(self, world: Tensor, elbow: Tensor) -> Tensor:
        """The raw (cos, sin) pairs, unnormalised, (N, 4): of (β, θ2) for polar features, where
        β = θ1 − atan2(y, x) is link 1's angle from the base–target ray; of (θ1, θ2) otherwise."""
        return self.net(self.features(world, elbow))

    def angles_from_heads(self, h: Tensor, world: Tensor) -> Tensor:
        a1 = torch.atan2(h[..., 1], h[..., 0])
        a2 = torch.atan2(h[..., 3], h[..., 2])
        if self.input_features == "polar":
            a1 = a1 + torch.atan2(world[..., 1], world[..., 0])
            a1 = torch.remainder(a1 + math.pi, 2 * math.pi) - math.pi
        return torch.stack([a1, a2], dim=-1)

    def predict_world(self, world: Tensor, current_q: Tensor | None = None) -> Tensor:
        """Joint angles (N, 2) in [−π, π] for world targets (N, 2)."""
        world = world.to(self.dtype)
        elbow = self.elbow_input(current_q, world.shape[0], world)
        return self.angles_from_heads(self.heads(world, elbow), world)

    def forward(self, relative: Tensor, current_q: Tensor) -> Tensor:
        """Joint angles (N, 2) for targets seen at `relative` (N, 2) from the camera at `current_q`."""
        relative = relative.to(self.dtype)
        current_q = current_q.to(self.dtype)
        if current_q.dim() == 1:
            current_q = current_q.expand(relative.shape[0], 2)
        world = self.arm.camera_to_world(relative, current_q)
        return self.predict_world(world, current_q)

    @property
    def dtype(self) -> torch.dtype:
        return self.net[0].weight.dtype
