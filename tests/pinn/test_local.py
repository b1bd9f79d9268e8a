"""The spatial PINN's local mode: current joints + a nearby pose → joints, served first when the
request gives the current joints, saved and loaded with the global network."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from services.kinematics.spatial_ik import pose_error_norms
from services.pinn.spatial import (
    SpatialSolver,
    SpatialTrainConfig,
    load_spatial,
    save_spatial,
    train_spatial,
)
from services.pinn.spatial.local import (
    LOCAL_MOVE_M,
    LOCAL_TURN_RAD,
    in_local_domain,
    local_problems,
)


@functools.lru_cache(maxsize=1)
def trained():
    # a few seconds: a tiny global network, the local one for 300 steps
    return train_spatial(
        SpatialTrainConfig(
            arm="franka_panda", hidden=32, layers=2, heads=2, steps=60, batch=256, local_steps=300
        )
    )


def test_local_problems_stay_within_the_trained_domain():
    chain = trained().model.chain
    q0, targets = local_problems(chain, 500, seed=3)
    move, turn = pose_error_norms(targets, chain.fk(q0))
    assert in_local_domain(move, turn).all()
    assert move.max() > 0.5 * LOCAL_MOVE_M or turn.max() > 0.5 * LOCAL_TURN_RAD  # not all tiny


def test_the_local_network_alone_lands_within_millimetres_of_the_target():
    result = trained()
    m = result.metrics
    # zero-initialised correction: at worst the damped step it is given; training must not undo it
    assert m["local_raw_position_error_median_m"] < 5e-3
    assert (
        m["local_raw_position_error_median_m"] <= 1.1 * m["local_step_only_position_error_median_m"]
    )
    model = result.model
    q0, targets = local_problems(model.chain, 300, seed=11)
    q = model.local.predict(q0, targets)
    pos, _ = pose_error_norms(targets, model.chain.fk(q))
    assert np.median(pos) < 5e-3 and model.chain.within_limits(q).all()


def test_the_compiled_single_pose_pass_is_the_torch_network():
    solver = SpatialSolver(trained().model, library_size=0)
    q0, targets = local_problems(solver.model.chain, 20, seed=4)
    batch = solver.model.local.predict(q0, targets)
    single = np.array([solver.local_seed(t, q) for t, q in zip(targets, q0)])
    assert np.abs(single - batch).max() < 1e-5  # float32 network, float64 step


def test_solve_near_reaches_the_pose_with_a_small_joint_move_and_stays_where_it_already_is():
    solver = SpatialSolver(trained().model, library_size=500)
    chain = solver.model.chain
    q0, targets = local_problems(chain, 40, seed=8)
    for t, q in zip(targets, q0):
        s = solver.solve_near(t, q, rng=np.random.default_rng(0))
        assert s.ok and chain.within_limits(s.q)
        pos, rot = pose_error_norms(t, chain.fk(s.q))
        assert pos <= 1e-5 and rot <= 1e-5
        assert np.abs(s.q - q).max() < 0.6  # the training moves are ≤ 0.4 rad in joint space
    here = chain.fk(q0[0])
    s = solver.solve_near(here, q0[0])
    assert np.array_equal(s.q, q0[0]) and s.attempts == 1


def test_solve_near_asks_the_local_mode_only_for_a_move_within_its_domain():
    solver = SpatialSolver(trained().model, library_size=500)
    chain = solver.model.chain
    asked = []
    local = solver.local
    solver.local = lambda t12, q: asked.append(q) or local(t12, q)
    q0, near = local_problems(chain, 5, seed=21)
    for t, q in zip(near, q0):
        assert solver.solve_near(t, q, rng=np.random.default_rng(0)).ok
    assert len(asked) == 5
    rng = np.random.default_rng(22)
    far_q = rng.uniform(chain.lower, chain.upper, (5, chain.dof))
    far = chain.fk(rng.uniform(chain.lower, chain.upper, (5, chain.dof)))
    move, turn = pose_error_norms(far, chain.fk(far_q))
    assert not in_local_domain(move, turn).any()
    for t, q in zip(far, far_q):
        s = solver.solve_near(t, q, rng=np.random.default_rng(0))
        pos, rot = pose_error_norms(t, chain.fk(s.q))
        assert s.ok and pos <= 1e-5 and rot <= 1e-5
    assert len(asked) == 5  # not once more


def test_the_batch_with_current_joints_tries_the_local_answer_first():
    solver = SpatialSolver(trained().model, library_size=500)
    q0, targets = local_problems(solver.model.chain, 200, seed=12)
    batch = solver.solve_batch(targets, q0, rng=np.random.default_rng(0))
    assert batch.ok.all()
    assert batch.stats["solved_by_round"]["seed0"] >= 190  # the local answer, refined


def test_save_and_load_keep_the_local_mode_and_refuse_a_mismatched_one(tmp_path):
    result = trained()
    folder = save_spatial(result.model, tmp_path / "m", result.config, result.metrics)
    model, meta = load_spatial(folder)
    assert meta["architecture"]["local"]["kind"] == "spatial_local_mlp"
    q0, targets = local_problems(model.chain, 10, seed=2)
    assert np.allclose(model.local.predict(q0, targets), result.model.local.predict(q0, targets))
    meta["architecture"]["local"]["hidden"] = 64  # the JSON no longer describes the weights
    (folder / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="local"):
        load_spatial(folder)


def test_progress_runs_once_over_both_phases_and_a_stop_skips_the_local_mode():
    seen = []
    config = SpatialTrainConfig(
        arm="kuka_iiwa", hidden=16, layers=1, heads=2, steps=30, batch=64, local_steps=20
    )
    result = train_spatial(
        config, progress=lambda s, n, _loss: seen.append(s / n), progress_every=1
    )
    assert len(seen) == 50 and seen == sorted(seen) and seen[-1] == 1.0
    assert result.model.local is not None
    stopped = train_spatial(config, progress=lambda s, _n, _loss: s < 10, progress_every=1)
    assert stopped.model.local is None and stopped.metrics["steps"] == 10


def test_two_stage_is_the_local_network_once_from_the_picked_head():
    model = trained().model
    rng = np.random.default_rng(5)
    targets = model.chain.fk(rng.uniform(model.chain.lower, model.chain.upper, (50, model.dof)))
    seeds, score = model.seeds(targets)
    picked = seeds[np.arange(50), np.argmin(score, axis=1)]
    assert np.array_equal(model.two_stage(targets), model.local.predict(picked, targets))
    assert "two_stage_position_error_median_m" in trained().metrics


def test_a_local_mode_saved_before_its_scales_were_settings_loads_with_the_old_ones(tmp_path):
    from services.pinn.spatial.local import LocalPinn

    result = trained()
    model = result.model
    old = LocalPinn(model.chain, model.local.hidden, model.local.layers, True, 0.1, 1.0)
    old.load_state_dict(model.local.state_dict())
    model.local, kept = old, model.local
    try:
        folder = save_spatial(model, tmp_path / "m", result.config, result.metrics)
    finally:
        model.local = kept
    meta = json.loads((folder / "model.json").read_text())
    del (
        meta["architecture"]["local"]["correction_scale"],
        meta["architecture"]["local"]["step_scale"],
    )
    (folder / "model.json").write_text(json.dumps(meta))
    loaded, _ = load_spatial(folder)
    assert (loaded.local.correction_scale, loaded.local.step_scale) == (0.1, 1.0)
    q0, targets = local_problems(model.chain, 10, seed=2)
    assert np.allclose(loaded.local.predict(q0, targets), old.predict(q0, targets))
    assert not np.allclose(kept.predict(q0, targets), old.predict(q0, targets))  # the scales matter
