"""Training and evaluation sets: the paper's line, and the whole workspace for a general model.

Three kinds of points, kept apart on purpose:
- labelled training points (target, elbow branch, true joint angles from analytic IK) feed the
  data loss;
- unlabelled collocation points (target and branch only) feed the physics loss, which needs no
  labels; they are drawn at random, never at an evaluation point;
- evaluation points measure the model and take part in no loss.
`IKDataset.regions` says in words which region of the plane each set covers, so that reports can
print it beside the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from services.common.messages import LineDataset, WorkspaceDataset
from services.kinematics.planar2r import Planar2R

# Collocation points run this share of the line's length beyond each end, so the physics loss
# also shapes the network just past the last evaluation point.
LINE_EXTENSION = 0.05
# A collocation point closer than this to an evaluation point is redrawn (metres).
MIN_DISTANCE_TO_EVAL = 1e-4
# Workspace sampling: this share of targets in thin shells at the outer and at the inner boundary
# (each), where the arm is near a singular configuration (θ2 ≈ 0 or ±π); the rest uniform in area.
BOUNDARY_SHARE = 0.15
BOUNDARY_SHELL = 0.03
"""Shell thickness as a share of the reach l1 + l2."""


@dataclass
class IKDataset:
    arm: Planar2R
    kind: str
    train_targets: np.ndarray
    train_elbow: np.ndarray
    train_q: np.ndarray
    collocation_targets: np.ndarray
    collocation_elbow: np.ndarray
    eval_targets: np.ndarray
    eval_elbow: np.ndarray
    eval_q: np.ndarray
    eval_untrained: np.ndarray
    """True for evaluation points outside the labelled region (line: the untrained part)."""
    eval_x: np.ndarray | None = None
    """Line only: the x of each evaluation point, for plots."""
    regions: dict[str, str] = field(default_factory=dict)

    def tensors(self) -> dict[str, torch.Tensor]:
        as_t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)
        return {
            "train_targets": as_t(self.train_targets),
            "train_elbow": as_t(self.train_elbow),
            "train_q": as_t(self.train_q),
            "collocation_targets": as_t(self.collocation_targets),
            "collocation_elbow": as_t(self.collocation_elbow),
        }


def build(spec: LineDataset | WorkspaceDataset, arm: Planar2R, seed: int) -> IKDataset:
    if isinstance(spec, LineDataset):
        return line_dataset(spec, arm, seed)
    if isinstance(spec, WorkspaceDataset):
        return workspace_dataset(spec, arm, seed)
    raise ValueError(f"dataset: unknown kind {getattr(spec, 'kind', spec)!r}")


def _streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    # Independent streams, so that changing one set's size never moves the other sets' points.
    train, colloc, ev = np.random.SeedSequence(seed).spawn(3)
    return np.random.default_rng(train), np.random.default_rng(colloc), np.random.default_rng(ev)


# ---------------------------------------------------------------- the paper's line


def line_points(spec: LineDataset, x: np.ndarray) -> np.ndarray:
    return np.stack([x, spec.slope * x + spec.intercept], -1)


def line_split_x(spec: LineDataset) -> float:
    """The x where the labelled part of the line ends."""
    return spec.x_min + spec.train_fraction * (spec.x_max - spec.x_min)


def line_dataset(spec: LineDataset, arm: Planar2R, seed: int) -> IKDataset:
    if not spec.x_max > spec.x_min:
        raise ValueError(
            f"dataset.x_max must exceed dataset.x_min, got {spec.x_min} .. {spec.x_max}"
        )
    x_split = line_split_x(spec)
    x_train = np.linspace(spec.x_min, x_split, spec.n_train)
    x_eval = np.linspace(spec.x_min, spec.x_max, spec.n_eval)
    train = line_points(spec, x_train)
    evals = line_points(spec, x_eval)
    for name, pts in (("train", train), ("eval", evals)):
        ok = arm.reachable(pts)
        if not np.all(ok):
            bad = pts[~ok][0]
            raise ValueError(
                f"dataset: the line leaves the workspace ({name} point ({bad[0]:.4g}, {bad[1]:.4g}) at "
                f"r = {math.hypot(*bad):.4g} m, reachable {arm.r_min:.4g} .. {arm.r_max:.4g} m)"
            )
    elbow = 1  # the paper's eq. 12 takes θ2 = +arccos(...)
    _, rng_c, _ = _streams(seed)
    colloc = _line_collocation(spec, arm, evals, rng_c)
    length = spec.x_max - spec.x_min
    return IKDataset(
        arm=arm,
        kind="line",
        train_targets=train,
        train_elbow=np.full(len(train), float(elbow)),
        train_q=arm.ik_analytic(train, elbow),
        collocation_targets=colloc,
        collocation_elbow=np.full(len(colloc), float(elbow)),
        eval_targets=evals,
        eval_elbow=np.full(len(evals), float(elbow)),
        eval_q=arm.ik_analytic(evals, elbow),
        eval_untrained=x_eval > x_split + 1e-12,
        eval_x=x_eval,
        regions={
            "line": f"y = {spec.slope:g}·x + {spec.intercept:g}, x in [{spec.x_min:g}, {spec.x_max:g}] m",
            "train": f"{spec.n_train} labelled points, equidistant, x in [{spec.x_min:g}, {x_split:.4g}] "
            f"(first {spec.train_fraction:.0%} of the line by x)",
            "collocation": f"{len(colloc)} unlabelled physics points, uniform random along x in "
            f"[{spec.x_min - LINE_EXTENSION * length:.4g}, {spec.x_max + LINE_EXTENSION * length:.4g}] "
            f"and ±{spec.collocation_band:g} m across the line, reachable, none within "
            f"{MIN_DISTANCE_TO_EVAL:g} m of an evaluation point",
            "eval": f"{spec.n_eval} points, equidistant over the whole line x in [{spec.x_min:g}, {spec.x_max:g}]",
            "untrained": f"evaluation points with x > {x_split:.4g} (the last {1 - spec.train_fraction:.0%})",
        },
    )


def _line_collocation(
    spec: LineDataset, arm: Planar2R, evals: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    n = spec.n_collocation
    if n == 0:
        return np.zeros((0, 2))
    length = spec.x_max - spec.x_min
    lo, hi = spec.x_min - LINE_EXTENSION * length, spec.x_max + LINE_EXTENSION * length
    normal = np.array([-spec.slope, 1.0]) / math.hypot(spec.slope, 1.0)
    out: list[np.ndarray] = []
    have = 0
    for _ in range(100):
        m = 2 * (n - have) + 16
        x = rng.uniform(lo, hi, m)
        offset = rng.uniform(-spec.collocation_band, spec.collocation_band, m)
        pts = line_points(spec, x) + offset[:, None] * normal
        r = arm.radius(pts)
        margin = 1e-6 * arm.r_max
        keep = (r >= arm.r_min + margin) & (r <= arm.r_max - margin)
        d_eval = np.min(np.linalg.norm(pts[:, None, :] - evals[None, :, :], axis=-1), axis=1)
        keep &= d_eval >= MIN_DISTANCE_TO_EVAL
        out.append(pts[keep][: n - have])
        have += len(out[-1])
        if have >= n:
            break
    return np.concatenate(out) if out else np.zeros((0, 2))


# ---------------------------------------------------------------- the whole workspace


def sample_workspace(
    arm: Planar2R, n: int, rng: np.random.Generator, boundary_share: float = BOUNDARY_SHARE
) -> np.ndarray:
    """Reachable targets: uniform in area, plus `boundary_share` in a thin shell at each boundary."""
    r_lo, r_hi = arm.r_min, arm.r_max
    shell = BOUNDARY_SHELL * arm.r_max
    kind = rng.uniform(size=n)
    u = rng.uniform(size=n)
    r_area = np.sqrt(r_lo**2 + u * (r_hi**2 - r_lo**2))
    r_outer = r_hi - shell * u
    r_inner = r_lo + shell * u
    r = np.where(
        kind < boundary_share, r_outer, np.where(kind < 2 * boundary_share, r_inner, r_area)
    )
    r = np.clip(r, r_lo, r_hi)
    phi = rng.uniform(-math.pi, math.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], -1)


def random_poses(arm: Planar2R, n: int, rng: np.random.Generator) -> np.ndarray:
    (a1, b1), (a2, b2) = arm.joint_limits
    return np.stack([rng.uniform(a1, b1, n), rng.uniform(a2, b2, n)], -1)


def elbow_of(q: np.ndarray) -> np.ndarray:
    t2 = np.remainder(q[..., 1] + math.pi, 2 * math.pi) - math.pi
    return np.where(t2 >= 0, 1.0, -1.0)


def workspace_dataset(spec: WorkspaceDataset, arm: Planar2R, seed: int) -> IKDataset:
    rng_t, rng_c, rng_e = _streams(seed)
    train = sample_workspace(arm, spec.n_train, rng_t)
    train_elbow = elbow_of(random_poses(arm, spec.n_train, rng_t))
    colloc = sample_workspace(arm, spec.n_collocation, rng_c)
    colloc_elbow = elbow_of(random_poses(arm, spec.n_collocation, rng_c))
    evals = sample_workspace(arm, spec.n_eval, rng_e, boundary_share=0.0)
    eval_elbow = elbow_of(random_poses(arm, spec.n_eval, rng_e))
    shells = f"{BOUNDARY_SHARE:.0%} each in shells {BOUNDARY_SHELL:.0%} of the reach thick at r_min and r_max"
    return IKDataset(
        arm=arm,
        kind="workspace",
        train_targets=train,
        train_elbow=train_elbow,
        train_q=arm.ik_analytic(train, train_elbow),
        collocation_targets=colloc,
        collocation_elbow=colloc_elbow,
        eval_targets=evals,
        eval_elbow=eval_elbow,
        eval_q=arm.ik_analytic(evals, eval_elbow),
        eval_untrained=np.ones(len(evals), dtype=bool),
        regions={
            "workspace": f"annulus {arm.r_min:.4g} m ≤ r ≤ {arm.r_max:.4g} m, both elbow branches",
            "train": f"{spec.n_train} labelled random targets: {shells}, the rest uniform in area; "
            "branch from a random current pose",
            "collocation": f"{spec.n_collocation} unlabelled random targets drawn like the training ones",
            "eval": f"{spec.n_eval} random targets uniform in area, drawn from their own stream",
            "untrained": "all evaluation points (random, none of them a training point)",
        },
    )
