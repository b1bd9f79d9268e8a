"""The compiled DLS attempt (`ik_kernel`) against the numpy oracle (`dls_oracle`): the same
algorithm must give the same answers."""

from __future__ import annotations

import numpy as np
import pytest

from services.kinematics import ik_kernel
from services.kinematics.kernel_layout import chain_arrays, flat_targets
from services.kinematics.spatial_ik import DLSOptions, SpatialIK, pose_error_norms, pose_flat
from services.kinematics.urdf import bundled_chain
from tests.kinematics import dls_oracle

ARMS = ["kuka_iiwa", "franka_panda"]


def problems(chain, n: int, seed: int, spread: float):
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, (n, chain.dof))
    q0 = np.clip(q + rng.normal(0.0, spread, q.shape), chain.lower, chain.upper)
    return chain.fk(q), q0


@pytest.mark.parametrize("arm", ARMS)
@pytest.mark.parametrize("position_only", [False, True])
def test_the_compiled_attempt_takes_the_steps_of_the_numpy_oracle(arm, position_only):
    chain = bundled_chain(arm)
    ik = SpatialIK(chain, DLSOptions(position_only=position_only))
    targets, q0 = problems(chain, 150, seed=3, spread=0.5)
    q_np, ok_np, _ep, _er, it_np = dls_oracle.batch_refine(ik, targets, q0)
    same = 0
    for t, s, q_o, ok_o, it_o in zip(targets, q0, q_np, ok_np, it_np):
        q, ok, _ep, _er, it = ik._refine(pose_flat(t), s)
        same += ok == ok_o and it == it_o and np.allclose(q, q_o, atol=1e-9)
    # floating-point order differs (scalar loops here, numpy's vectorised passes there):
    # identical on nearly all
    assert same >= 147


@pytest.mark.parametrize("arm", ARMS)
def test_many_attempts_in_one_call_agree_with_one_by_one_and_reach_the_poses(arm):
    chain = bundled_chain(arm)
    ik = SpatialIK(chain)
    targets, q0 = problems(chain, 200, seed=5, spread=0.3)
    q, ok, _ep, _er, total = ik._batch_refine(targets, q0)
    single = [ik.refine(t, s) for t, s in zip(targets, q0)]
    assert np.array_equal(ok, [s.ok for s in single])
    assert np.allclose(q, [s.q for s in single], atol=1e-12)
    assert total == sum(s.iterations for s in single)
    assert ok.mean() > 0.9
    pos, rot = pose_error_norms(targets[ok], chain.fk(q[ok]))  # the reference FK
    assert pos.max() <= 1e-5 and rot.max() <= 1e-5 and chain.within_limits(q).all()


def test_the_kernel_fk_is_the_reference_fk():
    chain = bundled_chain("kuka_iiwa")
    q = np.random.default_rng(0).uniform(chain.lower, chain.upper, (50, chain.dof))
    poses = np.empty((50, 12))
    ik_kernel.fk_many(*chain_arrays(SpatialIK(chain).zchain), q, poses)
    ref = chain.fk(q)
    assert np.abs(poses[:, :3] - ref[:, :3, 3]).max() < 1e-12
    assert np.abs(poses[:, 3:] - ref[:, :3, :3].reshape(-1, 9)).max() < 1e-12


def test_the_threaded_batch_attempts_give_the_one_thread_answers():
    chain = bundled_chain("kuka_iiwa")
    targets, q0 = problems(chain, 600, seed=13, spread=0.3)  # above the threads' 256-row floor
    ik = SpatialIK(chain)
    one = ik._batch_refine(targets, q0)
    ik.batch_threads = 2
    two = ik._batch_refine(targets, q0)
    for a, b in zip(one, two):
        assert np.array_equal(a, b)  # each row's attempt is independent: the same arithmetic
    assert one[1].mean() > 0.9


def test_the_aims_error_in_numpy_is_the_kernels():
    """The aim (rows = 5) has its error twice: compiled in the attempt, and in numpy where the
    seeds are ranked (`_batch_error`, `flat_cost`); both must be the same quantity."""
    chain = bundled_chain("kuka_iiwa")
    ik = SpatialIK(chain, DLSOptions(aim=True))
    assert ik.rows == 5
    targets, q0 = problems(chain, 40, seed=5, spread=0.7)
    o, p, t = ik._arrays
    e, ep, er = ik._batch_error(targets, ik.fk_batch(q0))
    for i in range(len(targets)):
        cost, k_ep, k_er = ik_kernel.errors_at(
            o, p, t, ik.lower, ik.upper, flat_targets(targets[i : i + 1])[0], q0[i], 5
        )
        assert e[i] @ e[i] == pytest.approx(cost, rel=1e-9, abs=1e-15)
        assert (ep[i], er[i]) == pytest.approx((k_ep, k_er), rel=1e-9, abs=1e-12)
        assert ik.flat_cost(pose_flat(targets[i]), q0[i].tolist()) == pytest.approx(
            cost, rel=1e-9, abs=1e-15
        )
    assert np.all(er > 0.01)  # the perturbed joints turn the tool axis: the check is not vacuous
