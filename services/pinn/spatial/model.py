"""The spatial PINN: full-pose (or position-only) IK seeds for a URDF arm.

The global mode maps a target pose — tip position scaled by the arm's reach, the nine entries of
its rotation matrix, the last joint's position (which does not move with the last joint) and,
since the arm-frame inputs, that point seen from the shoulder and the orientation seen from the
arm's vertical plane (`arm_frame_inputs`) — to K candidate joint configurations (K heads), each
mapped inside the joint limits by q = mid + span · ½(upper − lower) · tanh(·) (`span` < 1 keeps the
seeds off the limits), and to a score per head (its predicted log physics loss). A
redundant arm has a whole family of solutions per pose; a single regression head would average
them into none, so training is winner-takes-all over the heads (`training`). The local mode
(`local.LocalPinn`, attribute `local`, optional) answers from the current joints.

The hybrid solve that serves it is `solver.SpatialSolver`; saving and loading, `storage`. The
single-pose path runs the network compiled (`NumpySeeder` → `net_kernel`, float32); the batch
path runs it in torch.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from torch import Tensor, nn

from services.kinematics.kernel_layout import flat_targets
from services.kinematics.urdf import SerialChain, ZChain
from services.pinn import family
from services.pinn.spatial import net_kernel
from services.pinn.spatial.local import LocalPinn

ARCH_KIND = "spatial_pinn_mlp"


def chain_reach(chain: SerialChain) -> float:
    """An upper bound on |tip − base| (m): the sum of the constant offsets along the chain."""
    return float(
        sum(np.linalg.norm(j.origin[:3, 3]) for j in chain.joints)
        + np.linalg.norm(chain.tip_offset[:3, 3])
    )


ARM_FRAME_INPUTS = 19


def arm_frame_inputs(wrist: Tensor, rot: Tensor, shoulder: Tensor, reach: float) -> Tensor:
    """The target seen the way the arm is built (..., 19): the wrist point w (the last joint's
    position) about the shoulder s (the second joint's position), v = w − s, as the azimuth φ
    (cos, sin), horizontal radius, distance |v|, (2|v|/reach − 1)², elevation (angle, sin, cos),
    height and acos(|v|/reach); then the target orientation seen from the arm's vertical plane
    through w, Rz(−φ)·R (9, row-major).

    Why: the first joint turns the whole arm about the base's z axis, so in that plane's frame
    the other joints' answer hardly depends on φ, and the elbow's bend is a function of |v| alone;
    from raw coordinates the MLP had to build both itself. Measured on the Panda (192×3, 12 heads,
    240 s each, orientation weight 0.1): raw picked-head error 17.5 mm / 0.042 rad without these,
    13.0 mm / 0.036 rad with the scalars only, 8.9 mm / 0.023 rad with all 19; with only φ's
    cos, sin, radius, height, distance and the plane-frame orientation 11.7 mm / 0.028 rad.
    `net_kernel.pose_inputs` computes the same for one pose."""
    v = wrist - shoulder
    rho = (v[..., 0] ** 2 + v[..., 1] ** 2 + 1e-9).sqrt()
    dist = v.norm(dim=-1)
    c, s = v[..., 0] / rho, v[..., 1] / rho
    elev = torch.atan2(v[..., 2], rho)
    r0, r1, r2 = rot[..., 0, :], rot[..., 1, :], rot[..., 2, :]
    plane = torch.cat(
        [c[..., None] * r0 + s[..., None] * r1, c[..., None] * r1 - s[..., None] * r0, r2], -1
    )
    scalars = [c, s, rho / reach, dist / reach, (2.0 * dist / reach - 1.0) ** 2, elev, torch.sin(elev),
               torch.cos(elev), v[..., 2] / reach, torch.acos((dist / reach).clamp(-1.0, 1.0))]  # fmt: skip
    return torch.cat([torch.stack(scalars, -1), plane], -1)


def shoulder_point(zchain: ZChain) -> np.ndarray:
    """The second joint's position at the zero configuration (m): on the first joint's axis
    for both bundled arms, so it does not move with any joint."""
    _, _, joint_pos, _ = zchain.frames(np.zeros((1, zchain.dof)))
    return np.asarray(joint_pos[min(1, zchain.dof - 1)][0], dtype=float)


class _Tanh(nn.Module):
    """tanh as 2·σ(2x) − 1: the same function, faster than torch.tanh on this CPU."""

    def forward(self, x: Tensor) -> Tensor:
        return 2.0 * torch.sigmoid(2.0 * x) - 1.0


# ---------------------------------------------------------------------------- the network


class SpatialPinn(nn.Module):
    """Joint seeds (N, K, dof) and head scores (N, K) for target poses (N, 4, 4)."""

    kind = family.SPATIAL

    def __init__(
        self,
        chain: SerialChain,
        hidden: int = 256,
        layers: int = 3,
        heads: int = 8,
        position_only: bool = False,
        wrist: bool = True,
        arm_frame: bool = True,
        span: float = 0.97,
    ) -> None:
        super().__init__()
        if not 0.0 < span <= 1.0:
            raise ValueError(f"span must be in (0, 1], got {span!r}")
        if hidden < 1 or layers < 1 or heads < 1:
            raise ValueError(
                f"hidden, layers and heads must be ≥ 1, got {hidden}, {layers}, {heads}"
            )
        self.chain = chain
        self.zchain = ZChain.of(chain)
        self.hidden, self.layers, self.n_heads = int(hidden), int(layers), int(heads)
        self.position_only = bool(position_only)
        # A further input, the last joint's position p − R·c (c constant in the tip frame): it
        # does not move with the last joint, so the first joints' answer depends on it alone.
        self.wrist = bool(wrist) and not self.position_only
        # and that point and the orientation in the arm's own frame (`arm_frame_inputs`)
        self.arm_frame = bool(arm_frame) and self.wrist
        tip = self.zchain_tip = ZChain.of(chain).tip
        self.wrist_offset = tip[:3, :3].T @ tip[:3, 3]
        self.reach = chain_reach(chain)
        self.shoulder = shoulder_point(self.zchain)
        self.dof = chain.dof
        dims = [self.n_inputs] + [self.hidden] * self.layers
        blocks: list[nn.Module] = []
        for d_in, d_out in itertools.pairwise(dims):
            blocks += [nn.Linear(d_in, d_out), nn.SiLU()]
        self.trunk = nn.Sequential(*blocks)
        self.joints = nn.Linear(self.hidden, self.n_heads * self.dof)
        self.score = nn.Linear(self.hidden, self.n_heads)
        self.register_buffer(
            "mid", torch.tensor(chain.mid_pose(), dtype=torch.float32), persistent=False
        )
        # The heads reach `span` of each joint's range about its middle, never the limits: with
        # the whole range (span 1) the trained Panda parked joints at their limits (its third
        # joint in over half of the seeds), where the refinement within the limits has no room:
        # the first seed solved 90.7 % of poses; with 0.97 94.3 %, and the raw error fell too
        # (600 s each: 6.1 → 4.7 mm)
        self.span = float(span)
        self.seed_half_range = self.span * 0.5 * (chain.upper - chain.lower)  # float64, numpy paths
        self.register_buffer(
            "half_range", torch.tensor(self.seed_half_range, dtype=torch.float32), persistent=False
        )
        self.squash = _Tanh()
        self.model_id: str | None = None
        # the local mode (current joints + nearby pose → joints), when trained: saved with it
        self.local: LocalPinn | None = None

    @property
    def n_inputs(self) -> int:
        if self.position_only:
            return 3
        return 12 + (3 if self.wrist else 0) + (ARM_FRAME_INPUTS if self.arm_frame else 0)

    def architecture(self) -> dict:
        return {
            "kind": ARCH_KIND,
            "hidden": self.hidden,
            "layers": self.layers,
            "heads": self.n_heads,
            "position_only": self.position_only,
            "activation": "silu",
            "inputs": self.n_inputs,
            "wrist": self.wrist,
            "arm_frame": self.arm_frame,
            "span": self.span,
            "dtype": "float32",
            "local": self.local.architecture() if self.local is not None else None,
        }

    def features(self, pos: Tensor, rot: Tensor | None) -> Tensor:
        x = pos / self.reach
        if self.position_only:
            return x
        parts = [x, rot.reshape(*rot.shape[:-2], 9)]
        if self.wrist:
            c = torch.as_tensor(self.wrist_offset, dtype=pos.dtype)
            wrist = pos - rot @ c
            parts.append(wrist / self.reach)
            if self.arm_frame:
                shoulder = torch.as_tensor(self.shoulder, dtype=pos.dtype)
                parts.append(arm_frame_inputs(wrist, rot, shoulder, self.reach))
        return torch.cat(parts, dim=-1)

    def forward(self, pos: Tensor, rot: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """q (N, K, dof) within the limits and predicted log loss (N, K), from tip position (N, 3)
        and rotation (N, 3, 3)."""
        h = self.trunk(self.features(pos, rot))
        raw = self.joints(h).reshape(*h.shape[:-1], self.n_heads, self.dof)
        return self.mid + self.half_range * self.squash(raw), self.score(h)

    @torch.no_grad()
    def seeds(self, targets) -> tuple[np.ndarray, np.ndarray]:
        """numpy in and out: seeds (N, K, dof) float64 and scores (N, K) for poses (N, 4, 4)."""
        t = torch.as_tensor(np.asarray(targets), dtype=torch.float32)
        q, score = self(t[..., :3, 3], t[..., :3, :3])
        return q.double().numpy(), score.double().numpy()

    @torch.no_grad()
    def two_stage(self, targets) -> np.ndarray:
        """The two-stage raw answer (N, dof) for poses (N, 4, 4): the head the score ranks first,
        then the local mode once from it (its input includes one damped least-squares step from
        that head: Jacobian-based, not iterative). The head alone without a local mode."""
        seeds, score = self.seeds(targets)
        picked = seeds[np.arange(len(seeds)), np.argmin(score, axis=1)]
        return picked if self.local is None else self.local.predict(picked, targets)

    def numpy_seeder(self) -> NumpySeeder:
        return NumpySeeder(self)


class NumpySeeder:
    """The network's forward pass for ONE pose, compiled (`net_kernel`: the lean single-pose path).

    float32 (the weights' own precision): a 256×256 matrix-vector product is memory bound here,
    and half the bytes is nearly half the time; the seeds' last digits do not matter."""

    def __init__(self, model: SpatialPinn) -> None:
        linears = [m for m in model.trunk if isinstance(m, nn.Linear)]
        f32 = np.float32
        self.weights = [
            (m.weight.detach().numpy().astype(f32), m.bias.detach().numpy().astype(f32))
            for m in linears
        ]
        # joints and score heads as one product
        self.w_out = np.concatenate(
            [model.joints.weight.detach().numpy(), model.score.weight.detach().numpy()]
        ).astype(f32)
        self.b_out = np.concatenate(
            [model.joints.bias.detach().numpy(), model.score.bias.detach().numpy()]
        ).astype(f32)
        self.mid = model.chain.mid_pose().astype(float)
        self.half = model.seed_half_range
        self.lower, self.upper = model.chain.lower.astype(float), model.chain.upper.astype(float)
        self.reach = model.reach
        self.wrist, self.wrist_offset = model.wrist, model.wrist_offset.astype(float)
        self.arm_frame, self.shoulder = model.arm_frame, model.shoulder.astype(float)
        self.position_only = model.position_only
        self.heads, self.dof = model.n_heads, model.dof
        self._x = np.empty(model.n_inputs, dtype=f32)
        self._out = np.empty(len(self.b_out), dtype=f32)
        # the trunk packed for the compiled pass: first layer, then the square ones stacked
        self._packed = net_kernel.pack_mlp(self.weights, self.w_out, self.b_out)

    def __call__(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Seeds (K, dof) float64 and scores (K,) for one pose (4, 4)."""
        x = self._x
        net_kernel.pose_inputs(
            flat_targets(target[None])[0], self.reach, self.position_only, self.wrist, self.wrist_offset, self.arm_frame,
            self.shoulder, x,
        )  # fmt: skip
        out = self._out
        net_kernel.mlp_silu(x, *self._packed, out)
        q = np.empty((self.heads, self.dof))
        net_kernel.squash_heads(out, self.heads, self.mid, self.half, self.lower, self.upper, q)
        return q, out[self.heads * self.dof :].astype(float)
