"""The spatial PINN's local mode: current joints + a nearby target pose → joints.

What the control loop and `/infer` with `joint_positions` ask: from the configuration the arm
has now, reach a tool pose a few centimetres away (`LOCAL_MOVE_M`, `LOCAL_TURN_RAD`). Near the
current configuration the redundant family of solutions is one smooth branch, so a single head
suffices, unlike the global mode's several.

Inputs: the current joints (scaled into [−1, 1] by the limits, and their sin/cos), the pose error
e = (p* − p, log(R* Rᵀ)) from the current tip pose, scaled by the domain's size, and — the
physics the network builds on — one damped least-squares step dq₀ = Jᵀ(J Jᵀ + λI)⁻¹ e from the
current joints (the chain's analytic Jacobian, batched in torch), scaled by `STEP_INPUT_SCALE`.
The network outputs the correction: q = clamp(q₀ + dq₀ + s · MLP(·)), s = `CORRECTION_SCALE`
(3 mrad: what is left after the step is the step's second-order error, a few mrad; an output
scale of 0.1 rad made each Adam step move the answer by about that much, and the network
barely improved on the step). Trained self-supervised with the FK physics loss (pose error of
FK(q) against the target, autograd through the chain), no joint labels. Measured on the Panda,
120 s of training each (shared 2-core box): the step alone 1.7 mm median; with the step input and
s = 0.1 (the earlier setting) 1.5 mm; s = 0.003 with the step scaled ×5 and learning rate 4e-3
0.64 mm; a plain MLP without the step 19.6 mm: learning J⁺ over the whole joint space to a few
per cent is much of what the step does exactly.

Training samples: q₀ uniform within the limits, then a target by moving the joints a small random
amount (scaled so that the tool moves at most `LOCAL_MOVE_M` and turns at most `LOCAL_TURN_RAD`).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor, nn

from services.kinematics.spatial_ik import pose_error_norms
from services.kinematics.urdf import SerialChain, ZChain

LOCAL_MOVE_M = 0.05
LOCAL_TURN_RAD = 0.2
CORRECTION_SCALE = 0.003
STEP_INPUT_SCALE = 5.0
STEP_DAMPING = 1e-3  # λ of the feature step (m², rad²): small, the moves are well inside reach
ARCH_KIND = "spatial_local_mlp"


def rotvec_torch(r: Tensor) -> Tensor:
    """log map of rotation matrices (..., 3, 3) → (..., 3); angles well below π (local moves)."""
    v = torch.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    cos_t = ((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0) * 0.5).clamp(-1.0, 1.0)
    sin_t = 0.5 * v.norm(dim=-1)
    theta = torch.atan2(sin_t, cos_t)
    k = torch.where(
        theta < 1e-4, 0.5 + theta * theta / 12.0, theta / (2.0 * sin_t.clamp_min(1e-12))
    )
    return k[..., None] * v


def pose_error_torch(zchain: ZChain, q: Tensor, pos: Tensor, rot: Tensor) -> tuple[Tensor, Tensor]:
    """World-frame pose error (N, 6) of q against (pos, rot), and the Jacobian (N, 6, dof) at q."""
    p, r = zchain.fk_parts(q)
    e = torch.cat([pos - p, rotvec_torch(rot @ r.transpose(-1, -2))], -1)
    return e, zchain.jacobian(q)


class LocalPinn(nn.Module):
    """q (N, dof) near q0 (N, dof) reaching target poses (pos (N, 3), rot (N, 3, 3))."""

    def __init__(
        self,
        chain: SerialChain,
        hidden: int = 256,
        layers: int = 3,
        use_step: bool = True,
        correction_scale: float | None = None,
        step_scale: float = STEP_INPUT_SCALE,
    ) -> None:
        super().__init__()
        self.chain = chain
        self.zchain = ZChain.of(chain)
        self.hidden, self.layers, self.dof = int(hidden), int(layers), chain.dof
        self.use_step = bool(use_step)
        n_in = 3 * self.dof + 6 + (self.dof if self.use_step else 0)
        dims = [n_in] + [self.hidden] * self.layers
        blocks: list[nn.Module] = []
        for d_in, d_out in itertools.pairwise(dims):
            blocks += [nn.Linear(d_in, d_out), nn.SiLU()]
        self.trunk = nn.Sequential(*blocks)
        self.out = nn.Linear(self.hidden, self.dof)
        nn.init.zeros_(self.out.weight)  # start as the plain damped step
        nn.init.zeros_(self.out.bias)
        lo = torch.tensor(chain.lower, dtype=torch.float32)
        hi = torch.tensor(chain.upper, dtype=torch.float32)
        self.register_buffer("lower", lo, persistent=False)
        self.register_buffer("upper", hi, persistent=False)
        self.register_buffer("mid", 0.5 * (lo + hi), persistent=False)
        self.register_buffer("half_range", 0.5 * (hi - lo), persistent=False)
        self.register_buffer(
            "e_scale",
            torch.tensor([1 / LOCAL_MOVE_M] * 3 + [1 / LOCAL_TURN_RAD] * 3),
            persistent=False,
        )
        # rad: with the step the correction is small next to it; without, the whole move
        if correction_scale is None:
            correction_scale = CORRECTION_SCALE if self.use_step else 0.5
        self.correction_scale = float(correction_scale)
        self.step_scale = float(step_scale)  # the step's input scale (1/rad)

    def architecture(self) -> dict:
        return {"kind": ARCH_KIND, "hidden": self.hidden, "layers": self.layers, "activation": "silu",
                "move_m": LOCAL_MOVE_M, "turn_rad": LOCAL_TURN_RAD, "use_step": self.use_step, "dtype": "float32",
                "correction_scale": self.correction_scale, "step_scale": self.step_scale}  # fmt: skip

    def step(self, q0: Tensor, pos: Tensor, rot: Tensor) -> tuple[Tensor, Tensor]:
        """Pose error at q0 (N, 6) and the damped least-squares step from q0 (N, dof)."""
        e, jac = pose_error_torch(self.zchain, q0, pos, rot)
        a = jac @ jac.transpose(-1, -2) + STEP_DAMPING * torch.eye(6, dtype=q0.dtype)
        dq = (jac.transpose(-1, -2) @ torch.linalg.solve(a, e[..., None]))[..., 0]
        return e, dq

    def forward(self, q0: Tensor, pos: Tensor, rot: Tensor) -> Tensor:
        if self.use_step:
            e, dq = self.step(q0, pos, rot)
            extra = [dq * self.step_scale]
        else:
            p, r = self.zchain.fk_parts(q0)
            e = torch.cat([pos - p, rotvec_torch(rot @ r.transpose(-1, -2))], -1)
            dq, extra = 0.0, []
        x = torch.cat(
            [
                (q0 - self.mid) / self.half_range,
                torch.sin(q0),
                torch.cos(q0),
                e * self.e_scale,
                *extra,
            ],
            -1,
        )
        q = q0 + dq + self.correction_scale * self.out(self.trunk(x))
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    @torch.no_grad()
    def predict(self, q0, targets) -> np.ndarray:
        """numpy in and out: joints (N, dof) float64 for current joints (N, dof), poses (N, 4, 4)."""
        t = torch.as_tensor(np.asarray(targets), dtype=torch.float32)
        q0 = torch.as_tensor(np.asarray(q0), dtype=torch.float32)
        q = self(q0, t[..., :3, 3], t[..., :3, :3]).double().numpy()
        # clamped in float32 above: a limit rounded to float32 can lie just outside the float64 one
        return np.clip(q, self.chain.lower, self.chain.upper)


def in_local_domain(pos_err, rot_err) -> np.ndarray:
    """The moves the local mode was trained for (tool moves ≤ 5 cm and turns ≤ 0.2 rad)."""
    return (np.asarray(pos_err) <= LOCAL_MOVE_M) & (np.asarray(rot_err) <= LOCAL_TURN_RAD)


def sample_local(chain: SerialChain, zchain: ZChain, n: int, gen: torch.Generator):
    """(q0, pos, rot): current joints uniform within the limits and targets a small move away.

    A joint-space move of random direction and size, scaled down where the tool would leave the
    domain; its length drawn so that moves of every size up to the domain's edge are common."""
    lo = torch.as_tensor(chain.lower, dtype=torch.float32)
    hi = torch.as_tensor(chain.upper, dtype=torch.float32)
    q0 = lo + (hi - lo) * torch.rand(n, len(lo), generator=gen)
    with torch.no_grad():
        d = torch.randn(n, len(lo), generator=gen)
        d = d / d.norm(dim=-1, keepdim=True) * 0.4 * torch.rand(n, 1, generator=gen)
        q1 = torch.maximum(torch.minimum(q0 + d, hi), lo)
        p0, r0 = zchain.fk_parts(q0)
        for _ in range(3):  # nearly linear at this scale: each pass brings the move back inside
            p1, r1 = zchain.fk_parts(q1)
            move = (p1 - p0).norm(dim=-1) / LOCAL_MOVE_M
            turn = rotvec_torch(r1 @ r0.transpose(-1, -2)).norm(dim=-1) / LOCAL_TURN_RAD
            over = torch.maximum(move, turn)
            q1 = q0 + (q1 - q0) / (over * 1.01).clamp_min(1.0)[:, None]  # 1 % margin: float32
        p1, r1 = zchain.fk_parts(q1)
    return q0, p1, r1, q1


@dataclass
class LocalTrainConfig:
    hidden: int = 256
    layers: int = 3
    steps: int = 20_000
    batch: int = 512
    # Panda, 120 s each (the correction scale 0.003): 1e-3 1.4 mm raw, 2e-3 0.83 mm, 4e-3 0.64 mm
    learning_rate: float = 4e-3
    final_learning_rate: float = 1e-5
    orientation_weight: float = 0.5
    seed: int = 0
    time_budget_s: float | None = None
    threads: int = 1
    use_step: bool = True
    correction_scale: float | None = None
    step_scale: float = STEP_INPUT_SCALE


@dataclass
class LocalTrainResult:
    model: LocalPinn
    config: LocalTrainConfig
    metrics: dict[str, float]
    loss_history: list[float] = field(default_factory=list)


def train_local(
    config: LocalTrainConfig,
    chain: SerialChain,
    progress: Callable[[int, int, float], bool | None] | None = None,
    progress_every: int = 100,
) -> LocalTrainResult:
    """Self-supervised: minimise the pose error of FK(network(q0, target)) against the target."""
    previous = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        torch.manual_seed(config.seed)
        gen = torch.Generator().manual_seed(config.seed)
        model = LocalPinn(
            chain,
            config.hidden,
            config.layers,
            config.use_step,
            config.correction_scale,
            config.step_scale,
        )
        opt = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
        history: list[float] = []
        started = time.perf_counter()
        step = 0
        while step < config.steps:
            frac = step / config.steps
            if config.time_budget_s:
                frac = max(frac, (time.perf_counter() - started) / config.time_budget_s)
                if frac >= 1.0:
                    break
            lr0, lr1 = config.learning_rate, config.final_learning_rate
            for g in opt.param_groups:
                g["lr"] = lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * frac))
            q0, pos, rot, _ = sample_local(chain, model.zchain, config.batch, gen)
            q = model(q0, pos, rot)
            p, r = model.zchain.fk_parts(q)
            per = (p - pos).pow(2).sum(-1) + config.orientation_weight * (r - rot).pow(2).sum(
                (-1, -2)
            )
            # the mean of √loss: small errors keep a gradient as large as big ones (a median target)
            loss = (per + 1e-12).sqrt().mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            history.append(float(loss.detach()))
            step += 1
            if (
                progress is not None
                and step % progress_every == 0
                and progress(step, config.steps, history[-1]) is False
            ):
                break
        model.eval()
        metrics = evaluate_local(model, n=2000, seed=config.seed + 1)
        metrics.update(
            {"local_train_time_s": time.perf_counter() - started, "local_steps": float(step)}
        )
        return LocalTrainResult(model, config, metrics, history)
    finally:
        torch.set_num_threads(previous)


def local_problems(chain: SerialChain, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(q0 (n, dof), targets (n, 4, 4)): the local mode's evaluation problems, as trained."""
    gen = torch.Generator().manual_seed(seed)
    q0, _, _, q1 = sample_local(chain, ZChain.of(chain), n, gen)
    # the targets in float64 from the reference FK, so that they are exactly reachable
    return q0.double().numpy(), chain.fk(q1.double().numpy())


def evaluate_local(model: LocalPinn, n: int = 2000, seed: int = 1) -> dict[str, float]:
    """Raw (unrefined) local-mode error on fresh problems (m, rad), and that of the plain step."""
    q0, targets = local_problems(model.chain, n, seed)
    q = model.predict(q0, targets)
    pos, rot = pose_error_norms(targets, model.zchain.fk(q))
    t = torch.as_tensor(targets)
    with torch.no_grad():
        _, dq = model.step(torch.as_tensor(q0), t[..., :3, 3], t[..., :3, :3])
    qs = np.clip(q0 + dq.numpy(), model.chain.lower, model.chain.upper)
    sp, sr = pose_error_norms(targets, model.zchain.fk(qs))
    return {
        "local_raw_position_error_median_m": float(np.median(pos)),
        "local_raw_orientation_error_median_rad": float(np.median(rot)),
        "local_raw_position_error_p90_m": float(np.percentile(pos, 90)),
        "local_step_only_position_error_median_m": float(np.median(sp)),
        "local_step_only_orientation_error_median_rad": float(np.median(sr)),
    }
