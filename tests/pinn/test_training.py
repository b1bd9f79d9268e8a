"""The PINN model, its loss, datasets and training (short runs, stated errors)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from services.common.messages import LineDataset, TrainConfig, WorkspaceDataset
from services.kinematics.planar2r import Planar2R
from services.pinn.planar import (
    LOSS_PNG,
    PREDICTED_PNG,
    PinnIK,
    TrainingCancelled,
    TrainProgress,
    datasets,
    losses,
    train,
)

# One intra-op thread, as the service runs it: on this shared 2-core box more threads only spin.
torch.set_num_threads(1)

# A short paper-line run: 32×2 network, 150 Adam epochs, 60 Levenberg–Marquardt iterations.
SHORT = TrainConfig(dataset=LineDataset(n_collocation=128), hidden=32, layers=2, epochs=150, seed=3)
SHORT_POLISH = 60


@pytest.fixture(scope="module")
def pinn_run():
    return train(SHORT, polish_iterations=SHORT_POLISH)


def test_physics_loss_gradient_autograd_matches_finite_differences() -> None:
    arm = Planar2R(0.5, 0.4)
    rng = np.random.default_rng(0)
    q = torch.tensor(
        rng.uniform(-math.pi, math.pi, (7, 2)), dtype=torch.float64, requires_grad=True
    )
    targets = torch.tensor(rng.uniform(-0.8, 0.8, (7, 2)), dtype=torch.float64)
    losses.physics_loss(arm, q, targets).backward()
    h = 1e-6
    fd = np.zeros((7, 2))
    with torch.no_grad():
        for i in range(7):
            for j in range(2):
                e = torch.zeros_like(q)
                e[i, j] = h
                fd[i, j] = (
                    losses.physics_loss(arm, q + e, targets)
                    - losses.physics_loss(arm, q - e, targets)
                ) / (2 * h)
    np.testing.assert_allclose(q.grad.numpy(), fd, atol=1e-8)


def test_physics_loss_gradient_through_the_network_matches_finite_differences() -> None:
    torch.manual_seed(0)
    model = PinnIK(Planar2R(), hidden=8, layers=2)
    world = torch.tensor([[0.5, 0.3], [-0.2, 0.6], [0.1, -0.7]], dtype=torch.float64)
    weight = model.net[2].weight

    def loss() -> torch.Tensor:
        return losses.physics_loss(model.arm, model.predict_world(world), world)

    loss().backward()
    grad = weight.grad[1, 3].item()
    h = 1e-6
    with torch.no_grad():
        weight[1, 3] += h
        up = loss().item()
        weight[1, 3] -= 2 * h
        down = loss().item()
        weight[1, 3] += h
    assert grad == pytest.approx((up - down) / (2 * h), rel=1e-5, abs=1e-10)


def test_data_loss_is_wrap_safe() -> None:
    eps = 1e-3
    pred = torch.tensor([[math.pi - eps, 0.0]], dtype=torch.float64)
    true = torch.tensor([[-math.pi + eps, 0.0]], dtype=torch.float64)
    assert losses.data_loss(pred, true).item() == pytest.approx((2 * eps) ** 2 / 2, rel=1e-6)


def test_forward_converts_camera_to_world_itself() -> None:
    torch.manual_seed(1)
    model = PinnIK(Planar2R(), hidden=16, layers=2)
    rng = np.random.default_rng(1)
    q = torch.tensor(rng.uniform(-3, 3, (20, 2)))
    rel = torch.tensor(rng.uniform(-0.1, 0.1, (20, 2)))
    world = model.arm.camera_to_world(rel, q)
    torch.testing.assert_close(model(rel, q), model.predict_world(world, q))
    angles = model(rel, q)
    assert angles.shape == (20, 2) and bool((angles.abs() <= math.pi + 1e-12).all())


def test_line_dataset_sets_are_apart_and_cover_what_they_claim() -> None:
    arm = Planar2R()
    spec = LineDataset()
    data = datasets.build(spec, arm, seed=0)
    x_split = spec.x_min + spec.train_fraction * (spec.x_max - spec.x_min)
    assert len(data.train_targets) == 30 and data.train_targets[:, 0].max() == pytest.approx(
        x_split
    )
    assert len(data.eval_targets) == 100 and data.eval_untrained.sum() == 40
    d = np.linalg.norm(data.collocation_targets[:, None] - data.eval_targets[None], axis=-1)
    assert d.min() >= datasets.MIN_DISTANCE_TO_EVAL
    # collocation covers the untrained part of the line, and a band across it
    assert (data.collocation_targets[:, 0] > x_split).mean() > 0.3
    normal = np.array([-spec.slope, 1.0]) / math.hypot(spec.slope, 1.0)
    offsets = (data.collocation_targets - [0.0, spec.intercept]) @ normal
    assert (
        np.abs(offsets).max() <= spec.collocation_band + 1e-12
        and np.abs(offsets).max() > 0.5 * spec.collocation_band
    )
    np.testing.assert_allclose(arm.fk(data.train_q), data.train_targets, atol=1e-12)
    assert set(data.regions) >= {"train", "collocation", "eval", "untrained"}
    with pytest.raises(ValueError, match="dataset"):
        datasets.build(LineDataset(intercept=5.0), arm, seed=0)


def test_workspace_dataset_covers_the_singular_regions_and_both_branches() -> None:
    arm = Planar2R(0.5, 0.4)
    data = datasets.build(
        WorkspaceDataset(n_train=4000, n_eval=500, n_collocation=100), arm, seed=0
    )
    r = arm.radius(data.train_targets)
    assert arm.reachable(data.train_targets).all() and arm.reachable(data.eval_targets).all()
    shell = datasets.BOUNDARY_SHELL * arm.r_max
    assert (r > arm.r_max - shell).mean() > 0.12 and (r < arm.r_min + shell).mean() > 0.12
    assert set(np.unique(data.train_elbow)) == {-1.0, 1.0}
    assert len(data.collocation_targets) == 100
    np.testing.assert_allclose(arm.fk(data.train_q), data.train_targets, atol=1e-12)


def test_short_training_beats_the_paper_on_the_untrained_part(pinn_run) -> None:
    m = pinn_run.metrics
    # paper: 0.85° RMSE; a 150-epoch + 60-iteration run stays under 0.3° where it saw no label
    assert m["rmse_deg"] < 0.3, m
    assert m["rmse_deg_trained"] < 0.1, m
    assert m["accuracy_pct"] == 100.0
    assert len(pinn_run.loss_history) == SHORT.epochs + SHORT_POLISH
    assert pinn_run.loss_history[-1] < 1e-3 * pinn_run.loss_history[0]


def test_without_the_physics_loss_the_untrained_part_is_much_worse(pinn_run) -> None:
    fnn = train(
        SHORT.model_copy(update={"physics_weight": 0.0}),
        polish_iterations=SHORT_POLISH,
        make_plots=False,
    )
    assert fnn.metrics["rmse_deg_trained"] < 0.1  # it fits what it saw
    assert fnn.metrics["rmse_deg"] > 5 * pinn_run.metrics["rmse_deg"]


def test_training_writes_the_paper_figures_as_png(pinn_run) -> None:
    assert set(pinn_run.plots) == {LOSS_PNG, PREDICTED_PNG}
    for png in pinn_run.plots.values():
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 5000


def test_training_is_deterministic_for_a_seed_and_reports_progress() -> None:
    cfg = TrainConfig(dataset=LineDataset(n_collocation=32), hidden=8, layers=1, epochs=30, seed=7)
    seen: list[TrainProgress] = []
    a = train(cfg, seen.append, progress_every=10, make_plots=False, polish_iterations=5)
    b = train(cfg, make_plots=False, polish_iterations=5)
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)
    epochs = [p.epoch for p in seen]
    assert (
        epochs == sorted(epochs) and epochs[0] == 10 and epochs[-1] == 35 and seen[-1].epochs == 35
    )
    assert all(math.isfinite(p.loss) and p.loss >= 0 for p in seen)
    c = train(cfg.model_copy(update={"seed": 8}), make_plots=False, polish_iterations=5)
    assert not torch.equal(c.model.net[0].weight, a.model.net[0].weight)


def test_progress_returning_false_cancels() -> None:
    cfg = TrainConfig(dataset=LineDataset(n_collocation=32), hidden=8, layers=1, epochs=1000)
    calls = []

    def stop_at_20(p: TrainProgress) -> bool:
        calls.append(p.epoch)
        return p.epoch < 20

    with pytest.raises(TrainingCancelled):
        train(cfg, stop_at_20, progress_every=5, make_plots=False)
    assert calls == [5, 10, 15, 20]


@pytest.mark.parametrize("activation", ["tanh", "silu"])
def test_the_levenberg_marquardt_jacobian_matches_finite_differences(activation: str) -> None:
    from services.pinn.planar import TrainingProblem, arm_of, build_model

    cfg = TrainConfig(dataset=LineDataset(n_collocation=8, n_train=5), hidden=5, layers=2)
    arm = arm_of(cfg)
    model = build_model(cfg, arm, (1,), activation)
    problem = TrainingProblem(model, datasets.build(cfg.dataset, arm, 0), cfg.physics_weight)
    r, jac = problem.residuals_and_jacobian()
    assert float(r @ r) == pytest.approx(float(problem.loss().total.detach()), rel=1e-12)
    h = 1e-6
    columns = []
    for p in model.parameters():
        for i in range(p.numel()):
            with torch.no_grad():
                p.view(-1)[i] += h
            up, _ = problem.residuals_and_jacobian(with_jacobian=False)
            with torch.no_grad():
                p.view(-1)[i] -= 2 * h
            down, _ = problem.residuals_and_jacobian(with_jacobian=False)
            with torch.no_grad():
                p.view(-1)[i] += h
            columns.append((up - down) / (2 * h))
    np.testing.assert_allclose(jac.numpy(), torch.stack(columns, 1).numpy(), atol=1e-8)
