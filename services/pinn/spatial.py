"""The spatial PINN: full-pose (or position-only) IK seeds for a URDF arm, and the hybrid solve.

The network maps a target pose — tip position scaled by the arm's reach and the nine entries of
its rotation matrix — to K candidate joint configurations (K heads), each mapped into the joint
limits by q = mid + half_range · tanh(·), and to a score per head (its predicted log physics loss).

Training is self-supervised, the PINN way: no joint labels. Each step samples configurations
uniformly within the limits, takes their poses by forward kinematics (`ZChain`, the URDF chain's
elementwise form) as targets, and minimises the physics loss — the pose error of FK(network(pose))
against the pose, with autograd through the same FK. A redundant arm has a whole family of
solutions per pose; a single regression head would average them into none. So the loss is
winner-takes-all over the heads (relaxed: the others keep a small weight so none is left
untrained), letting each head settle on its own branch. The score head learns each head's loss,
so the solver can try the most promising heads first without running FK on all of them.

The hybrid solve (`SpatialSolver`) is the PINN's seeds refined by damped least squares within
the joint limits (`services.kinematics.spatial_ik`): the head its score ranks first (the current
pose before it when the current pose's error is already below the head's predicted one, else
after all heads); when that fails — a hard pose, near limits or singularities: 9 % of Panda
poses, 1.5 % of iiwa ones — the configurations of the nearest poses in a `SeedLibrary` (20,000
configurations sampled from the joint space, the training distribution; its first seed solved
59 % of those Panda poses, where the second head solved 37 %); then the other heads; then
uniformly random configurations. As a first seed the library is worse than the network (first
attempt solved 78 % / 92 % of Panda / iiwa poses, the network's head 91 % / 98 %). The single-pose path runs the network in
numpy (`NumpySeeder`, float32: measured at about a fifth of torch's per-call time for one pose);
the batch path runs it in torch.

Saving: `save_spatial` / `load_spatial` write and read one folder with `model.safetensors` and
`model.json` (chain description, architecture, training config, metrics, the weights' sha256,
names, shapes and dtypes); loading refuses weights that do not match the JSON or a chain that
differs from the one the model was trained on. The planar registry (`registry.py`) is untouched.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from services.common.messages import SpatialTraining
from services.kinematics import ik_kernel
from services.pinn import checkpoint
from services.pinn.local import ARCH_KIND as LOCAL_KIND
from services.pinn.local import STEP_DAMPING, LocalPinn, LocalTrainConfig, train_local
from services.kinematics.spatial_ik import (
    BatchIKSolution,
    DLSOptions,
    IKSolution,
    SeedLibrary,
    SpatialIK,
    as_pose,
    pose_error_norms,
    pose_flat,
)
from services.kinematics.urdf import SerialChain, ZChain, bundled_chain

FORMAT = "pinnbot-spatial-pinn/1"
ARCH_KIND = "spatial_pinn_mlp"
WEIGHTS = checkpoint.WEIGHTS
META = checkpoint.META


def chain_fingerprint(chain: SerialChain) -> str:
    """sha256 over what the model depends on: joint kinds, origins, axes, limits and the tip."""
    h = hashlib.sha256()
    for j in chain.joints:
        h.update(j.kind.encode())
        h.update(np.round(j.origin, 12).tobytes())
        h.update(np.round(j.axis, 12).tobytes())
        h.update(np.round([j.lower, j.upper], 12).tobytes())
    h.update(np.round(chain.tip_offset, 12).tobytes())
    return h.hexdigest()


def chain_reach(chain: SerialChain) -> float:
    """An upper bound on |tip − base| (m): the sum of the constant offsets along the chain."""
    return float(
        sum(np.linalg.norm(j.origin[:3, 3]) for j in chain.joints)
        + np.linalg.norm(chain.tip_offset[:3, 3])
    )


class _Tanh(nn.Module):
    """tanh as 2·σ(2x) − 1: the same function, faster than torch.tanh on this CPU."""

    def forward(self, x: Tensor) -> Tensor:
        return 2.0 * torch.sigmoid(2.0 * x) - 1.0


# ---------------------------------------------------------------------------- the network


class SpatialPinn(nn.Module):
    """Joint seeds (N, K, dof) and head scores (N, K) for target poses (N, 4, 4)."""

    kind = "spatial"  # services.pinn.models.SPATIAL

    def __init__(
        self,
        chain: SerialChain,
        hidden: int = 256,
        layers: int = 3,
        heads: int = 8,
        position_only: bool = False,
    ) -> None:
        super().__init__()
        if hidden < 1 or layers < 1 or heads < 1:
            raise ValueError(
                f"hidden, layers and heads must be ≥ 1, got {hidden}, {layers}, {heads}"
            )
        self.chain = chain
        self.zchain = ZChain.of(chain)
        self.hidden, self.layers, self.n_heads = int(hidden), int(layers), int(heads)
        self.position_only = bool(position_only)
        self.reach = chain_reach(chain)
        self.dof = chain.dof
        dims = [self.n_inputs] + [self.hidden] * self.layers
        blocks: list[nn.Module] = []
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            blocks += [nn.Linear(d_in, d_out), nn.SiLU()]
        self.trunk = nn.Sequential(*blocks)
        self.joints = nn.Linear(self.hidden, self.n_heads * self.dof)
        self.score = nn.Linear(self.hidden, self.n_heads)
        self.register_buffer(
            "mid", torch.tensor(chain.mid_pose(), dtype=torch.float32), persistent=False
        )
        self.register_buffer(
            "half_range",
            torch.tensor(0.5 * (chain.upper - chain.lower), dtype=torch.float32),
            persistent=False,
        )
        self.squash = _Tanh()
        self.model_id: str | None = None
        # the local mode (current joints + nearby pose → joints), when trained: saved with it
        self.local: LocalPinn | None = None

    @property
    def n_inputs(self) -> int:
        return 3 if self.position_only else 12

    def architecture(self) -> dict:
        return {
            "kind": ARCH_KIND,
            "hidden": self.hidden,
            "layers": self.layers,
            "heads": self.n_heads,
            "position_only": self.position_only,
            "activation": "silu",
            "inputs": self.n_inputs,
            "dtype": "float32",
            "local": self.local.architecture() if self.local is not None else None,
        }

    def features(self, pos: Tensor, rot: Tensor | None) -> Tensor:
        x = pos / self.reach
        if self.position_only:
            return x
        return torch.cat([x, rot.reshape(*rot.shape[:-2], 9)], dim=-1)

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

    def numpy_seeder(self) -> NumpySeeder:
        return NumpySeeder(self)

    def solver(self) -> SpatialSolver:
        """The solver serving this model (`services.pinn.models.ArmModel`)."""
        return SpatialSolver(self)


class NumpySeeder:
    """The network's forward pass for ONE pose in numpy (the lean single-pose path).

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
        self.half = 0.5 * (model.chain.upper - model.chain.lower)
        self.lower, self.upper = model.chain.lower.astype(float), model.chain.upper.astype(float)
        self.reach = model.reach
        self.position_only = model.position_only
        self.heads, self.dof = model.n_heads, model.dof
        self._x = np.empty(model.n_inputs, dtype=f32)
        self._out = np.empty(len(self.b_out), dtype=f32)
        # the trunk packed for the compiled pass: first layer, then the square ones stacked
        self.compiled = ik_kernel.AVAILABLE
        if self.compiled:
            self._packed = ik_kernel.pack_mlp(self.weights, self.w_out, self.b_out)

    def __call__(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Seeds (K, dof) float64 and scores (K,) for one pose (4, 4)."""
        x = self._x
        x[:3] = target[:3, 3]
        x[:3] /= self.reach
        if not self.position_only:
            x[3:] = target[:3, :3].ravel()
        if self.compiled:
            out = self._out
            ik_kernel.mlp_silu(x, *self._packed, out)
            q = np.empty((self.heads, self.dof))
            ik_kernel.squash_heads(out, self.heads, self.mid, self.half, self.lower, self.upper, q)
            return q, out[self.heads * self.dof :].astype(float)
        else:
            for w, b in self.weights:
                z = w @ x
                z += b
                x = z / (1.0 + np.exp(-z))
            out = self.w_out @ x
            out += self.b_out
        k = self.heads * self.dof
        raw = out[:k].reshape(self.heads, self.dof).astype(float)
        q = self.mid + self.half * np.tanh(raw)
        # tanh of a huge argument is exactly ±1: keep the seed inside the limits regardless
        return np.clip(q, self.lower, self.upper), out[k:].astype(float)


class LocalSeeder:
    """The local mode for ONE pose, compiled (`ik_kernel.local_seed`); torch without numba."""

    def __init__(self, local: LocalPinn) -> None:
        self.model = local
        ik_chain = local.chain
        self.arrays = ik_kernel.chain_arrays(local.zchain)
        self.lower, self.upper = ik_chain.lower.astype(float), ik_chain.upper.astype(float)
        self.mid = 0.5 * (self.lower + self.upper)
        self.half = 0.5 * (self.upper - self.lower)
        self.e_scale = local.e_scale.double().numpy()
        self.compiled = ik_kernel.AVAILABLE and local.use_step
        linears = [m for m in local.trunk if isinstance(m, nn.Linear)]
        self.packed = ik_kernel.pack_mlp(
            [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears],
            local.out.weight.detach().numpy(),
            local.out.bias.detach().numpy(),
        )

    def __call__(self, target12: np.ndarray, q0) -> np.ndarray:
        q0 = np.asarray(q0, dtype=float)
        if not self.compiled:
            return self.model.predict(q0[None], _pose12(target12)[None])[0]
        q = np.empty(len(q0))
        o, p, t = self.arrays
        ik_kernel.local_seed(
            o, p, t, self.lower, self.upper, self.mid, self.half, target12, q0, STEP_DAMPING,
            self.e_scale, self.model.correction_scale, *self.packed, q,
        )  # fmt: skip
        return q


def _pose12(t12: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = t12[:3]
    out[:3, :3] = np.reshape(t12[3:], (3, 3))
    return out


# ---------------------------------------------------------------------------- physics loss


def pose_loss(
    zchain: ZChain, q: Tensor, pos: Tensor, rot: Tensor | None, orientation_weight: float = 0.5
) -> Tensor:
    """Physics loss per candidate: |FK_p(q) − p*|² + w · |FK_R(q) − R*|²_F  (m², ~rad²).

    q (N, K, dof), pos (N, 3), rot (N, 3, 3) → (N, K). |ΔR|²_F = 4(1 − cos θ) ≈ 2θ², so the
    default weight ½ makes one radian of orientation cost about what one metre of position does.
    Autograd runs through the chain's forward kinematics."""
    p, r = zchain.fk_parts(q)
    loss = (p - pos[:, None, :]).pow(2).sum(-1)
    if rot is not None:
        loss = loss + orientation_weight * (r - rot[:, None, :, :]).pow(2).sum((-1, -2))
    return loss


def wta_loss(per_head: Tensor, others_weight: float) -> Tensor:
    """Relaxed winner-takes-all: the best head's loss, plus `others_weight` × the mean of all."""
    best = per_head.min(dim=-1).values
    return best.mean() + others_weight * per_head.mean()


# ---------------------------------------------------------------------------- training


_BUS_DEFAULTS = SpatialTraining()
"""The defaults a training job over the bus gets (`TrainConfig.spatial`): the same here."""


@dataclass
class SpatialTrainConfig:
    arm: str = "kuka_iiwa"
    position_only: bool = False
    hidden: int = _BUS_DEFAULTS.hidden
    layers: int = _BUS_DEFAULTS.layers
    heads: int = _BUS_DEFAULTS.heads
    steps: int = _BUS_DEFAULTS.steps
    batch: int = _BUS_DEFAULTS.batch
    # Tried on the iiwa (raw error after training, same steps): lr 2e-3 → 4e-3 → 8e-3 lowered it
    # (9.5 → 5.4 → 4.9 cm); 1.6e-2 raised it again (5.8 cm); batch 2048 lost more to fewer steps
    # than it gained; 128-wide layers were cheaper but worse (6.5 cm).
    learning_rate: float = _BUS_DEFAULTS.learning_rate
    final_learning_rate: float = 2e-5
    others_weight: float = 0.05
    orientation_weight: float = 0.5
    score_weight: float = 0.1
    seed: int = 0
    time_budget_s: float | None = None  # stop early (cosine schedule shortened accordingly)
    threads: int = 1
    # The local mode, trained after the global one (full-pose models only): its share of
    # time_budget_s when that is set, else local_steps steps (default: as many as `steps`).
    local: bool = True
    local_hidden: int = 256
    local_layers: int = 3
    local_steps: int | None = None
    local_share: float = 0.25

    def __post_init__(self) -> None:
        for name in ("hidden", "layers", "heads", "steps", "batch", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)!r}")
        for name in ("learning_rate", "final_learning_rate"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")


@dataclass
class SpatialTrainResult:
    model: SpatialPinn
    config: SpatialTrainConfig
    metrics: dict[str, float]
    loss_history: list[float] = field(default_factory=list)


def sample_poses(
    zchain: ZChain, lower: np.ndarray, upper: np.ndarray, n: int, gen: torch.Generator
) -> tuple[Tensor, Tensor, Tensor]:
    """Configurations uniform within the limits and their tip poses (float32): q, pos, rot."""
    lo = torch.as_tensor(lower, dtype=torch.float32)
    hi = torch.as_tensor(upper, dtype=torch.float32)
    q = lo + (hi - lo) * torch.rand(n, len(lower), generator=gen)
    with torch.no_grad():
        pos, rot = zchain.fk_parts(q)
    return q, pos, rot


def train_spatial(
    config: SpatialTrainConfig,
    chain: SerialChain | None = None,
    progress: Callable[[int, int, float], bool | None] | None = None,
    progress_every: int = 100,
) -> SpatialTrainResult:
    """Self-supervised training on poses sampled from the joint space (see the module docstring),
    then, for a full-pose model with `config.local`, the local mode (`services.pinn.local`).

    `progress(step, steps, loss)` is called every `progress_every` steps (of each phase);
    returning False stops (the local mode is then not trained)."""
    chain = chain or bundled_chain(config.arm)
    with_local = config.local and not config.position_only
    budget = config.time_budget_s
    global_budget = budget * (1.0 - config.local_share) if budget and with_local else budget
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        torch.manual_seed(config.seed)
        model = SpatialPinn(chain, config.hidden, config.layers, config.heads, config.position_only)
        started = time.perf_counter()
        history, stopped = _train_global(model, config, global_budget, progress, progress_every)
        model.eval()
        train_time = time.perf_counter() - started
        metrics = evaluate_seeds(model, n=2000, seed=config.seed + 1)
        metrics.update(
            {
                "train_time_s": train_time,
                "steps": float(len(history)),
                "final_physics_loss": float(np.mean(history[-50:])),
            }
        )
        if with_local and not stopped:
            local_config = LocalTrainConfig(
                hidden=config.local_hidden, layers=config.local_layers,
                steps=config.local_steps if config.local_steps is not None else config.steps,
                seed=config.seed, threads=config.threads,
                time_budget_s=budget * config.local_share if budget else None,
            )  # fmt: skip
            local = train_local(local_config, chain, progress, progress_every)
            model.local = local.model
            metrics.update(local.metrics)
        return SpatialTrainResult(model, config, metrics, history)
    finally:
        torch.set_num_threads(previous_threads)


def _train_global(model: SpatialPinn, config: SpatialTrainConfig, budget, progress, every):
    """The global mode's steps: (loss history, whether `progress` stopped them)."""
    chain, zchain = model.chain, model.zchain
    gen = torch.Generator().manual_seed(config.seed)
    opt = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    history: list[float] = []
    started = time.perf_counter()
    lr0, lr1 = config.learning_rate, config.final_learning_rate
    rot_of = (lambda r: None) if config.position_only else (lambda r: r)
    while len(history) < config.steps:
        frac = len(history) / config.steps
        if budget:
            frac = max(frac, (time.perf_counter() - started) / budget)
            if frac >= 1.0:
                break
        for g in opt.param_groups:
            g["lr"] = lr1 + 0.5 * (lr0 - lr1) * (1 + math.cos(math.pi * frac))
        _, pos, rot = sample_poses(zchain, chain.lower, chain.upper, config.batch, gen)
        q, score = model(pos, rot_of(rot))
        per_head = pose_loss(zchain, q, pos, rot_of(rot), config.orientation_weight)
        physics = wta_loss(per_head, config.others_weight)
        score_loss = (score - torch.log(per_head.detach() + 1e-8)).pow(2).mean()
        loss = physics + config.score_weight * score_loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        history.append(float(physics.detach()))
        step = len(history)
        if progress is not None and step % every == 0 and progress(step, config.steps, history[-1]) is False:
            return history, True
    return history, False


def evaluate_seeds(model: SpatialPinn, n: int = 2000, seed: int = 1) -> dict[str, float]:
    """Raw (unrefined) network error on fresh poses from the joint space: of the head the score
    ranks first, and of the best head in hindsight (m, rad)."""
    rng = np.random.default_rng(seed)
    chain = model.chain
    q = rng.uniform(chain.lower, chain.upper, (n, chain.dof))
    targets = model.zchain.fk(q)
    seeds, score = model.seeds(targets)
    pos_err, rot_err = pose_error_norms(targets[:, None], model.zchain.fk(seeds))
    cost = pos_err**2 + (0.0 if model.position_only else 1.0) * rot_err**2
    ranked = np.argmax(-score, axis=1)
    best = np.argmin(cost, axis=1)
    rows = np.arange(n)
    out = {
        "raw_position_error_median_m": float(np.median(pos_err[rows, ranked])),
        "raw_position_error_mean_m": float(np.mean(pos_err[rows, ranked])),
        "raw_best_head_position_error_median_m": float(np.median(pos_err[rows, best])),
        "score_picks_best_head": float(np.mean(ranked == best)),
    }
    if not model.position_only:
        out["raw_orientation_error_median_rad"] = float(np.median(rot_err[rows, ranked]))
        out["raw_orientation_error_mean_rad"] = float(np.mean(rot_err[rows, ranked]))
        out["raw_best_head_orientation_error_median_rad"] = float(np.median(rot_err[rows, best]))
    return out


# ---------------------------------------------------------------------------- save / load


def _chain_meta(chain: SerialChain) -> dict:
    return {
        "name": chain.name,
        "root": chain.root,
        "tip": chain.tip,
        "dof": chain.dof,
        "joint_names": chain.joint_names,
        "lower": [float(v) for v in chain.lower],
        "upper": [float(v) for v in chain.upper],
        "fingerprint": chain_fingerprint(chain),
    }


def save_spatial(
    model: SpatialPinn,
    directory: Path | str,
    config: SpatialTrainConfig | None = None,
    metrics: dict | None = None,
) -> Path:
    """Write `model.safetensors` + `model.json` into `directory` (created); the JSON last, so a
    folder with a JSON always has the weights it describes."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights, block = checkpoint.pack(model)
    meta = {
        "format": FORMAT,
        "created": time.time(),
        "chain": _chain_meta(model.chain),
        "architecture": model.architecture(),
        "config": asdict(config) if config is not None else None,
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
        "weights": block,
    }
    checkpoint.write_atomic(directory / WEIGHTS, weights)
    checkpoint.write_atomic(directory / META, json.dumps(meta, indent=2, sort_keys=True).encode())
    return directory


def load_spatial(
    directory: Path | str, chain: SerialChain | None = None
) -> tuple[SpatialPinn, dict]:
    """The model in `directory` and its JSON; ValueError when anything does not match (weights
    hash, tensor names, shapes, dtypes, non-finite values, or a chain other than the saved one)."""
    directory = Path(directory)
    try:
        meta = json.loads((directory / META).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{directory}: {META} unreadable ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{directory}: {META} is not a {FORMAT} file")
    data = checkpoint.read_weights(directory, str(directory))
    if checkpoint.sha256(data) != (meta.get("weights") or {}).get("sha256"):
        raise ValueError(f"{directory}: {WEIGHTS} does not match the sha256 in {META}")
    try:
        chain_meta, arch = meta["chain"], meta["architecture"]
        if arch.get("kind") != ARCH_KIND:
            raise ValueError(f"{directory}: architecture.kind {arch.get('kind')!r} unknown")
        chain = chain or bundled_chain(chain_meta["name"])
        if chain_fingerprint(chain) != chain_meta["fingerprint"]:
            raise ValueError(
                f"{directory}: the model was trained on another chain than {chain.name!r}"
            )
        model = SpatialPinn(
            chain,
            int(arch["hidden"]),
            int(arch["layers"]),
            int(arch["heads"]),
            bool(arch["position_only"]),
        )
        local = arch.get("local")
        if local:
            if local.get("kind") != LOCAL_KIND:
                raise ValueError(f"{directory}: architecture.local.kind {local.get('kind')!r} unknown")
            model.local = LocalPinn(chain, int(local["hidden"]), int(local["layers"]), bool(local["use_step"]))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{directory}: {META} malformed ({exc!r})") from exc
    checkpoint.unpack(data, meta.get("weights"), model, str(directory))
    return model, meta


# ---------------------------------------------------------------------------- the hybrid solve


class SpatialSolver:
    """PINN seeds refined by damped least squares within the joint limits."""

    kind = "spatial"  # services.pinn.models.SPATIAL

    def __init__(
        self,
        model: SpatialPinn,
        options: DLSOptions | None = None,
        library_size: int = 20_000,
        library_seeds: int = 4,
        library_after: int = 1,
    ) -> None:
        opts = options or DLSOptions(position_only=model.position_only)
        if opts.position_only != model.position_only:
            raise ValueError("options.position_only must match the model's position_only")
        self.model = model
        self.model_id: str = str(model.model_id or "")
        self.ik = SpatialIK(model.chain, opts)
        self.seeder = model.numpy_seeder()
        self.library = SeedLibrary(self.ik, library_size) if library_size else None
        self.library_seeds = library_seeds
        self.library_after = library_after
        self.local = LocalSeeder(model.local) if model.local is not None else None

    def local_seed(self, target: np.ndarray, q_current) -> np.ndarray | None:
        """The local mode's joints for one pose (4, 4) from the current joints, if it has one."""
        if self.local is None:
            return None
        return self.local(ik_kernel.flat_targets(np.asarray(target, dtype=float)[None])[0], q_current)

    def solve_near(self, target, q_current, *, restarts: int = 48, rng=None) -> IKSolution:
        """Joints for one pose from the current joints (the loop's and `/infer`'s question): the
        local mode's answer first, then the current joints themselves, each refined; only when
        both fail the global path (`solve`, without the current joints: tried already). Near
        the current configuration the answer stays on the arm's branch."""
        target = as_pose(target)
        q0 = self.ik.clamp(q_current)
        if q0.shape != (self.ik.dof,):
            raise ValueError(f"current: expected {self.ik.dof} joints, got shape {q0.shape}")
        t12 = ik_kernel.flat_targets(target[None])[0]
        seeds = [q0]
        if self.local is not None:
            # where the arm already is the pose, it stays (the network's answer would move it
            # by up to its own error, within tolerance but off the current joints)
            o, p, t = self.ik._arrays
            _, ep, er = ik_kernel.errors_at(o, p, t, self.ik.lower, self.ik.upper, t12, q0, 6)
            if not (ep <= self.ik.options.tol_position and er <= self.ik.options.tol_orientation):
                seeds = [self.local(t12, q0), q0]
        if self.ik.compiled:
            first = self.ik.first_converged(t12, np.stack(seeds))
        else:
            first = self.ik.solve_checked(target, pose_flat(target), seeds, None, restarts=0, solutions=1, rng=rng)
        if first.ok:
            return first
        more = self.solve(target, None, restarts=restarts, rng=rng)
        more.iterations += first.iterations
        more.attempts += first.attempts
        return more

    def candidates(
        self, target: np.ndarray, q_current=None, flat: tuple | None = None
    ) -> list[np.ndarray]:
        """The network's seeds in the order to try: heads by score (lowest predicted loss first);
        the current pose first when its actual loss is below the best head's predicted one, else
        last."""
        return self._candidates(target, q_current, flat)[0]

    def _candidates(self, target, q_current, flat) -> tuple[list[np.ndarray], bool]:
        seeds, score = self.seeder(target)
        order = np.argsort(score)
        out = [seeds[k] for k in order]
        current_first = False
        if q_current is not None:
            current = self.ik.clamp(q_current)
            cost = self.ik.flat_cost(
                flat if flat is not None else pose_flat(target), current.tolist()
            )
            current_first = math.log(cost + 1e-12) < score[order[0]]
            out.insert(0 if current_first else len(out), current)
        return out, current_first

    def solve(
        self,
        target,
        q_current=None,
        *,
        restarts: int = 48,
        solutions: int = 1,
        rng: np.random.Generator | None = None,
    ) -> IKSolution:
        """Joints for one pose (4, 4): the `candidates`, with the library's nearest-pose seeds
        after the first `library_after` network seeds (and after the current pose when it leads),
        then random restarts (`SpatialIK.solve`). With `solutions` > 1 the first that many
        converged solutions are collected and the one nearest `q_current` is returned."""
        target = as_pose(target)
        if solutions == 1 and self.ik.compiled:
            return self._solve_compiled(target, q_current, restarts, rng)
        flat = pose_flat(target)
        seeds, current_first = self._candidates(target, q_current, flat)
        after = self.library_after + int(current_first)

        def then_library():
            yield from seeds[:after]
            if self.library is not None:  # reached only when those seeds failed: a hard pose
                yield from self.library.nearest(target[None], self.library_seeds)[0]
            yield from seeds[after:]

        return self.ik.solve_checked(
            target, flat, then_library(), q_current, restarts=restarts, solutions=solutions, rng=rng
        )

    def _solve_compiled(self, target, q_current, restarts, rng) -> IKSolution:
        """`solve` for one solution with the compiled kernels: the first seeds (the current pose
        when it leads, the best-scored head) in one call; the rest only for a pose they miss."""
        ik = self.ik
        t12 = ik_kernel.flat_targets(target[None])[0]
        seeds, score = self.seeder(target)
        order = np.argsort(score)
        ordered = seeds[order]
        current_first = False
        if q_current is not None:
            current = ik.clamp(q_current)
            o, p, t = ik._arrays
            cost = ik_kernel.errors_at(o, p, t, ik.lower, ik.upper, t12, current, ik.rows)[0]
            current_first = math.log(cost + 1e-12) < score[order[0]]
            ordered = (
                np.concatenate([current[None], ordered])
                if current_first
                else np.concatenate([ordered, current[None]])
            )
        after = self.library_after + int(current_first)
        first = ik.first_converged(t12, ordered[:after])
        if first.ok or (self.library is None and after >= len(ordered) and not restarts):
            return first
        # a hard pose: the library's nearest-pose seeds, the other heads, then random restarts
        rest = list(ordered[after:])
        if self.library is not None:
            rest = list(self.library.nearest(target[None], self.library_seeds)[0]) + rest
        more = ik.solve_checked(
            target, pose_flat(target), rest, q_current, restarts=restarts, solutions=1, rng=rng
        )
        more.iterations += first.iterations
        more.attempts += first.attempts
        if not more.ok and first.position_error + first.orientation_error < (
            more.position_error + more.orientation_error
        ):
            first.iterations, first.attempts = more.iterations, more.attempts
            return first
        return more

    def _batch_seeds(self, targets: np.ndarray, q_current) -> tuple[np.ndarray, int]:
        """(seeds (N, K, dof) in order, how many come before the library's), as `solve_batch`
        tries them."""
        seeds, score = self.model.seeds(targets)
        order = np.argsort(score, axis=1)
        ordered = np.take_along_axis(seeds, order[:, :, None], axis=1)
        if q_current is None:
            return ordered, self.library_after
        n = len(targets)
        current = self.ik.clamp(np.broadcast_to(np.asarray(q_current, dtype=float), (n, self.ik.dof)))
        if self.model.local is not None:
            # current joints given: the local mode's answer, then the current joints, lead
            local = self.model.local.predict(current, targets)
            return np.concatenate([local[:, None], current[:, None], ordered], axis=1), self.library_after + 2
        e, _, _ = self.ik._batch_error(targets, self.ik.fk_batch(current))
        first = np.log(np.einsum("ni,ni->n", e, e) + 1e-12) < np.take_along_axis(score, order[:, :1], axis=1)[:, 0]
        ordered = np.where(
            first[:, None, None],
            np.concatenate([current[:, None], ordered], axis=1),
            np.concatenate([ordered, current[:, None]], axis=1),
        )
        return ordered, self.library_after + int(first.any())

    def solve_batch(
        self,
        targets,
        q_current=None,
        *,
        restarts: int = 128,
        rng: np.random.Generator | None = None,
    ) -> BatchIKSolution:
        """Joints for many poses (N, 4, 4): seeds ordered as in `solve` (the current pose, (dof,)
        or (N, dof), first where it is already closer, else last; the library's seeds computed
        only for the poses the first seeds left unsolved), then random restarts. The network runs
        in torch here: the caller sets torch's threads (the pinn service and the bench use 1)."""
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 3 or targets.shape[1:] != (4, 4):
            raise ValueError(f"targets: expected (N, 4, 4), got shape {targets.shape}")
        if not np.all(np.isfinite(targets)):
            raise ValueError("targets: poses hold non-finite values")
        ordered, after = self._batch_seeds(targets, q_current)
        library, k = self.library, self.library_seeds

        def library_seeds(indices):
            # as many as the batch will try in one round (see SpatialIK.solve_batch)
            return library.nearest(targets[indices], max(1, min(k, 1024 // len(indices))))

        return self.ik.solve_batch(
            targets,
            ordered,
            restarts=restarts,
            rng=rng,
            more_seeds=library_seeds if library is not None else None,
            more_seeds_at=after,
        )
