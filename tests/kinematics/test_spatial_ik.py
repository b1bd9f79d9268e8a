"""Spatial IK (damped least squares within joint limits) and the URDF chains' FK against PyBullet.

PyBullet runs in DIRECT mode, one BulletClient per arm. Every solution is checked with the
reference FK (`SerialChain.fk`, 4×4 products), not with the solver's own compiled kernel.
"""

import math

import numpy as np
import pybullet
import pytest
import torch
from pybullet_utils.bullet_client import BulletClient

from services.kinematics import ik_kernel
from services.kinematics.kernel_layout import flat_targets
from services.kinematics.spatial_ik import (
    DLSOptions,
    SeedLibrary,
    SpatialIK,
    pose_error,
    pose_error_norms,
    rotation_log,
)
from services.kinematics.urdf import bundled_chain, bundled_urdf_path, rpy_matrix

ARMS = ["kuka_iiwa", "franka_panda"]


def kernel_jacobian(ik: SpatialIK, q) -> np.ndarray:
    """The compiled kernel's geometric Jacobian (6, dof) at q."""
    pose12, jac = np.empty(12), np.empty((6, ik.dof))
    ik_kernel.fk_jac(*ik._arrays, np.asarray(q, dtype=float), pose12, jac, 6)
    return jac


def axis_angle(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def pose(rot, pos):
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = pos
    return t


@pytest.fixture(scope="module", params=ARMS)
def solver(request):
    return SpatialIK(bundled_chain(request.param))


# ---------------------------------------------------------------------------- FK against PyBullet


@pytest.mark.parametrize("name", ARMS)
def test_fk_agrees_with_pybullet_to_1e9(name):
    """Reference FK, z-form FK (numpy and torch) and the solver's compiled FK against PyBullet's
    double-precision link state: the inertial frame (getLinkState 0, 1) composed with the inverse
    local inertial frame (2, 3). PyBullet's own composed link frame (4, 5) is single precision."""
    chain = bundled_chain(name)
    zchain = chain.zform()
    ik = SpatialIK(chain)
    bc = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        body = bc.loadURDF(str(bundled_urdf_path(name)), useFixedBase=True)
        info = [bc.getJointInfo(body, j) for j in range(bc.getNumJoints(body))]
        joint_index = {i[1].decode(): i[0] for i in info}
        link_index = {i[12].decode(): i[0] for i in info}
        worst = worst_single = 0.0
        qs = np.random.default_rng(11).uniform(chain.lower, chain.upper, (30, chain.dof))
        for q in qs:
            for joint, value in zip(chain.joint_names, q):
                bc.resetJointState(body, joint_index[joint], float(value))
            state = bc.getLinkState(body, link_index[chain.tip], computeForwardKinematics=True)
            r_com = np.array(bc.getMatrixFromQuaternion(state[1])).reshape(3, 3)
            r_inertial = np.array(bc.getMatrixFromQuaternion(state[3])).reshape(3, 3)
            rot = r_com @ r_inertial.T
            reference = pose(rot, np.array(state[0]) - rot @ np.array(state[2]))
            for ours in (chain.fk(q), zchain.fk(q), ik.fk(q), zchain.fk(torch.tensor(q)).numpy()):
                worst = max(worst, float(np.abs(ours - reference).max()))
            worst_single = max(
                worst_single, float(np.abs(chain.fk(q)[:3, 3] - np.array(state[4])).max())
            )
        assert worst < 1e-9
        # the note in urdf.py: index 4 is PyBullet's single-precision composition
        assert 1e-9 < worst_single < 1e-6
    finally:
        bc.disconnect()


@pytest.mark.parametrize("name", ARMS)
def test_zform_matches_reference_fk_and_jacobian_batched(name):
    chain = bundled_chain(name)
    z = chain.zform()
    q = np.random.default_rng(12).uniform(chain.lower, chain.upper, (50, chain.dof))
    assert np.abs(z.fk(q) - chain.fk(q)).max() < 1e-13
    assert np.abs(z.jacobian(q) - chain.jacobian(q)).max() < 1e-13
    ik = SpatialIK(chain)
    assert np.abs(ik.fk_batch(q) - chain.fk(q)).max() < 1e-13
    assert np.abs(kernel_jacobian(ik, q[0]) - chain.jacobian(q[0])).max() < 1e-13
    qt = torch.tensor(q, requires_grad=True)
    pos, rot = z.fk_parts(qt)
    (pos.sum() + rot.sum()).backward()
    assert qt.grad is not None and torch.isfinite(qt.grad).all() and qt.grad.abs().sum() > 0


# ---------------------------------------------------------------------------- pose error


def test_rotation_log_gives_axis_times_angle():
    for axis, angle in [
        ([1, 0, 0], 0.3),
        ([0, 1, 1], 2.0),
        ([1, -2, 0.5], math.pi - 1e-3),
        ([0, 0, 1], 1e-9),
    ]:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        assert np.allclose(rotation_log(axis_angle(a, angle)), a * angle, atol=1e-9)
    # at π the sign of the axis is arbitrary; the angle is not
    w = rotation_log(axis_angle([0, 1, 0], math.pi))
    assert abs(np.linalg.norm(w) - math.pi) < 1e-9 and abs(abs(w[1]) - math.pi) < 1e-9
    assert np.allclose(rotation_log(np.eye(3)), 0.0)


def test_pose_error_is_world_frame_translation_and_rotation_vector():
    rot = rpy_matrix(0.2, -0.4, 1.1)
    current = pose(rot, [0.3, -0.2, 0.5])
    delta = axis_angle([0.3, 0.4, -0.5], 0.25)
    target = pose(delta @ rot, [0.31, -0.2, 0.47])
    e = pose_error(target, current)
    assert np.allclose(e[:3], [0.01, 0.0, -0.03], atol=1e-15)
    assert np.allclose(
        e[3:], np.array([0.3, 0.4, -0.5]) / np.linalg.norm([0.3, 0.4, -0.5]) * 0.25, atol=1e-12
    )
    p, r = pose_error_norms(np.stack([target, current]), current)
    assert np.allclose(p, [math.hypot(0.01, 0.03), 0.0]) and np.allclose(r, [0.25, 0.0], atol=1e-12)


def test_scalar_error_matches_vectorised(solver):
    chain = solver.chain
    q = np.random.default_rng(13).uniform(chain.lower, chain.upper, (20, chain.dof))
    targets = chain.fk(q[::-1])
    for t, qi in zip(targets, q):
        target12, pose12 = flat_targets(np.stack([t, solver.fk(qi)]))
        e = np.empty(6)
        ep, er = ik_kernel.pose_err(target12, pose12, 6, e)
        ref = pose_error(t, chain.fk(qi))
        assert np.allclose(e, ref, atol=1e-12)
        assert (
            abs(ep - np.linalg.norm(ref[:3])) < 1e-12 and abs(er - np.linalg.norm(ref[3:])) < 1e-12
        )


# ---------------------------------------------------------------------------- solving


def _check(chain, targets, q, ok, tol=1e-5):
    assert np.all(q >= chain.lower) and np.all(q <= chain.upper), (
        "a solution leaves the joint limits"
    )
    p, r = pose_error_norms(targets[ok], chain.fk(q[ok]))
    assert p.max() <= tol * 1.0001 and r.max() <= tol * 1.0001, (
        "ok is claimed for a pose off by more than tol"
    )


def test_dls_converges_within_limits_single_pose(solver):
    """200 random reachable poses, seeded at the mid-limit pose, random restarts within limits."""
    chain = solver.chain
    rng = np.random.default_rng(21)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (200, chain.dof)))
    mid = chain.mid_pose()
    sols = [solver.solve(t, [mid], mid, restarts=30, rng=rng) for t in targets]
    ok = np.array([s.ok for s in sols])
    q = np.stack([s.q for s in sols])
    assert ok.mean() >= 0.99
    _check(chain, targets, q, ok)
    errors = np.array([[s.position_error, s.orientation_error] for s in sols])
    p, r = pose_error_norms(targets, chain.fk(q))
    assert np.allclose(errors[:, 0], p, atol=1e-12) and np.allclose(errors[:, 1], r, atol=1e-12)


def test_dls_converges_within_limits_batch(solver):
    chain = solver.chain
    rng = np.random.default_rng(22)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (200, chain.dof)))
    result = solver.solve_batch(targets, rng=rng)
    assert result.solve_rate >= 0.99
    _check(chain, targets, result.q, result.ok)
    p, r = pose_error_norms(targets, chain.fk(result.q))
    assert np.allclose(result.position_error, p, atol=1e-12) and np.allclose(
        result.orientation_error, r, atol=1e-12
    )


def test_unreachable_pose_fails_inside_limits(solver):
    chain = solver.chain
    far = pose(np.eye(3), [3.0, 0.0, 0.5])  # beyond either arm's reach
    single = solver.solve(far, [chain.mid_pose()], restarts=2, rng=np.random.default_rng(0))
    batch = solver.solve_batch(far[None], restarts=2, rng=np.random.default_rng(0))
    assert not single.ok and not batch.ok[0]
    assert chain.within_limits(single.q) and chain.within_limits(batch.q[0])
    assert single.position_error > 1.0


def test_solution_nearest_the_current_pose_is_chosen():
    """A 7-joint arm reaches one pose with many configurations: collecting two solutions from
    seeds near two different ones returns the one nearest the current pose; collecting one
    returns the first seed's."""
    chain = bundled_chain("kuka_iiwa")
    ik = SpatialIK(chain)
    rng = np.random.default_rng(5)
    q_a = np.array([0.4, 0.6, -0.3, -1.2, 0.5, 0.9, 0.2])
    target = chain.fk(q_a)
    # another solution far from q_a: turn the elbow (self-motion) by starting far away
    q_b = None
    for _ in range(50):
        s = ik.solve(target, [], restarts=1, rng=rng)
        if s.ok and np.linalg.norm(s.q - q_a) > 1.0:
            q_b = s.q
            break
    assert q_b is not None
    near_a, near_b = q_a + 0.02, q_b - 0.02
    first = ik.solve(target, [near_b, near_a], q_current=q_a, solutions=1, restarts=0)
    nearest = ik.solve(target, [near_b, near_a], q_current=q_a, solutions=2, restarts=0)
    assert first.ok and nearest.ok
    assert np.linalg.norm(first.q - q_b) < 0.2
    assert np.linalg.norm(nearest.q - q_a) < 0.2
    assert nearest.attempts == 2


def test_one_solution_is_the_first_converged_of_the_seeds_then_the_restarts_in_order():
    """`solve` for one solution tries the seeds, then restarts drawn `RESTART_CHUNK` at a time
    from the generator, in that order, and answers the first that converges: what one attempt
    after another from the same configurations answers."""
    from services.kinematics.spatial_ik import RESTART_CHUNK

    chain = bundled_chain("kuka_iiwa")
    ik = SpatialIK(chain, DLSOptions(max_iterations=6))  # most attempts fail: restarts run
    target = chain.fk(np.array([2.5, 1.8, -2.5, -1.9, 2.6, 1.9, -2.8]))  # near the limits
    seeds = [chain.lower * 0.9, chain.upper * 0.9]
    solved = ik.solve(target, seeds, restarts=40, rng=np.random.default_rng(1))
    draws = np.random.default_rng(1)
    tried = list(seeds)
    for _ in range(40 // RESTART_CHUNK):
        tried += list(draws.uniform(ik.lower, ik.upper, (RESTART_CHUNK, ik.dof)))
    flat = flat_targets(target[None])[0]
    for k, q0 in enumerate(tried, start=1):
        q, ok, _, _, _ = ik._refine(flat, q0)
        if ok:
            break
    assert ok, "no attempt of the 42 converged: the target is too hard for this test"
    assert k > len(seeds) + RESTART_CHUNK  # restarts were drawn, more than one group
    assert solved.ok and solved.attempts == k
    np.testing.assert_array_equal(solved.q, q)
    # nothing converges: the lowest-error attempt, every attempt counted
    missed = ik.solve(target, seeds, restarts=3, rng=np.random.default_rng(1))
    assert not missed.ok and missed.attempts == 5
    errors = [ik._refine(flat, q0)[2] + ik._refine(flat, q0)[3] for q0 in tried[:5]]
    assert missed.position_error + missed.orientation_error == pytest.approx(min(errors))
    with pytest.raises(ValueError, match="seeds"):
        ik.solve(target, [], restarts=0)
    with pytest.raises(ValueError, match="seeds"):
        ik.solve(target, [np.zeros(3)], restarts=0)  # a seed of the wrong length


def test_position_only_reaches_position_and_leaves_orientation():
    chain = bundled_chain("franka_panda")
    ik = SpatialIK(chain, DLSOptions(position_only=True))
    rng = np.random.default_rng(8)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (50, chain.dof)))
    mid = chain.mid_pose()
    sols = [ik.solve(t, [mid], restarts=10, rng=rng) for t in targets]
    assert np.mean([s.ok for s in sols]) >= 0.98
    q = np.stack([s.q for s in sols])
    p, r = pose_error_norms(targets, chain.fk(q))
    ok = np.array([s.ok for s in sols])
    assert p[ok].max() <= 1e-5
    assert np.median(r) > 1e-3  # orientation was not asked for, and is not met by accident
    assert np.allclose([s.orientation_error for s in sols], r, atol=1e-12)
    batch = ik.solve_batch(targets, rng=rng)
    assert batch.solve_rate >= 0.98 and np.all(batch.position_error[batch.ok] <= 1e-5)


def test_bad_input_names_the_field(solver):
    with pytest.raises(ValueError, match="target"):
        solver.solve(np.eye(3), [solver.chain.mid_pose()])
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="target"):
        solver.solve(bad, [solver.chain.mid_pose()])
    with pytest.raises(ValueError, match="targets"):
        solver.solve_batch(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="seeds"):
        solver.solve_batch(np.broadcast_to(np.eye(4), (2, 4, 4)), np.zeros((3, 1, solver.dof)))
    with pytest.raises(ValueError, match="tol_position"):
        DLSOptions(tol_position=0.0)


def test_seed_library_returns_the_nearest_configurations_first():
    chain = bundled_chain("franka_panda")
    ik = SpatialIK(chain)
    library = SeedLibrary(ik, size=2000, seed=3)
    target = chain.fk(library.q[17])
    near = library.nearest(target[None], 3)
    assert near.shape == (1, 3, chain.dof) and np.array_equal(near[0, 0], library.q[17])
    p, r = pose_error_norms(target, chain.fk(near[0]))
    cost = p**2 + 2 * 0.5 * (2 - 2 * np.cos(r))  # |Δp|² + ½|ΔR|²_F, the library's metric
    assert np.all(np.diff(cost) >= -1e-12)
    assert np.all(chain.within_limits(library.q))
    # its default stream is not the one evaluations draw their targets from first
    default = SeedLibrary(ik, size=50)
    assert not np.allclose(
        default.q[0], np.random.default_rng(0).uniform(chain.lower, chain.upper, chain.dof)
    )


def test_seed_library_looks_up_one_target_as_it_looks_up_many():
    # Up to ONE_BY_ONE targets go through the compiled single-target pass, more through matrix
    # products: the same configurations, in the same order.
    chain = bundled_chain("kuka_iiwa")
    library = SeedLibrary(SpatialIK(chain), size=5000, seed=4)
    rng = np.random.default_rng(2)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (40, chain.dof)))
    assert len(targets) > library.ONE_BY_ONE
    many = library.nearest(targets, 16, rows=3000)
    one_by_one = np.stack([library.nearest(t[None], 16, rows=3000)[0] for t in targets])
    np.testing.assert_array_equal(one_by_one, many)
    assert library.nearest(targets[:1], 50_000).shape == (1, 5000, chain.dof)  # k capped


def test_seed_library_scans_only_its_first_rows_when_asked():
    # One pose's lookup scans a prefix of the library (a uniform library of its own, smaller).
    chain = bundled_chain("franka_panda")
    library = SeedLibrary(SpatialIK(chain), size=2000, seed=3)
    target = chain.fk(library.q[1500])  # its own configuration: beyond the prefix
    full = library.nearest(target[None], 3)
    assert np.array_equal(full[0, 0], library.q[1500])
    prefix = library.nearest(target[None], 3, rows=500)
    assert prefix.shape == (1, 3, chain.dof)
    rows = [int(np.flatnonzero((library.q == q).all(axis=1))[0]) for q in prefix[0]]
    assert all(r < 500 for r in rows)
    # ... the nearest of those 500, in the library's metric
    p, r = pose_error_norms(target, chain.fk(library.q[:500]))
    cost = p**2 + 2 * 0.5 * (2 - 2 * np.cos(r))
    assert rows == [int(i) for i in np.argsort(cost)[:3]]


def test_more_seeds_are_asked_once_for_the_unsolved_poses_only():
    chain = bundled_chain("kuka_iiwa")
    ik = SpatialIK(
        chain, DLSOptions(max_iterations=1)
    )  # an attempt that cannot converge unless it starts there
    ik.restart_options = ik.options
    rng = np.random.default_rng(9)
    q_true = rng.uniform(chain.lower, chain.upper, (6, chain.dof))
    targets = chain.fk(q_true)
    seeds = rng.uniform(chain.lower, chain.upper, (6, 2, chain.dof))
    seeds[:3, 0] = q_true[:3]  # the first three are solved by their first seed
    calls = []

    def more(indices):
        calls.append(indices.copy())
        return q_true[indices][:, None, :]

    result = ik.solve_batch(targets, seeds, restarts=0, rng=rng, more_seeds=more, more_seeds_at=1)
    assert result.ok.all()
    assert len(calls) == 1 and list(calls[0]) == [3, 4, 5]
    assert list(result.attempts) == [
        1,
        1,
        1,
        2,
        2,
        2,
    ]  # the library seed came before the second seed


def test_zform_and_generated_code_handle_any_axis_and_prismatic_joints(tmp_path):
    """The bundled arms turn about z only; a chain with x, −y, −z, oblique and prismatic axes and
    rpy offsets must come out the same from the z-form and the generated single-pose code."""
    joints = [
        ("revolute", "1 0 0", "0.1 0 0.2", "0.3 -0.2 0.1"),
        ("revolute", "0 -1 0", "0 0.15 0", "1.5707963267949 0 0"),
        ("prismatic", "0 0 1", "0.05 0 0.1", "0 0 0"),
        ("revolute", "0 0 -1", "0 0 0.3", "0 3.14159265358979 0"),
        ("revolute", "0.3 0.4 0.5", "0.1 0.1 0.1", "0.2 0.1 -0.4"),
    ]
    parts = ['<robot name="odd"><link name="l0"/>']
    for i, (kind, axis, xyz, rpy) in enumerate(joints):
        parts.append(f'<link name="l{i + 1}"/>')
        parts.append(
            f'<joint name="j{i}" type="{kind}"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/><limit lower="-1" upper="1"/></joint>'
        )
    parts.append(
        '<link name="tip"/><joint name="fixed_tip" type="fixed"><parent link="l5"/><child link="tip"/>'
        '<origin xyz="0 0 0.12" rpy="0.1 0.2 0.3"/></joint></robot>'
    )
    path = tmp_path / "odd.urdf"
    path.write_text("".join(parts))
    from services.kinematics.urdf import load_chain

    chain = load_chain(path, "tip")
    z = chain.zform()
    ik = SpatialIK(chain)
    q = np.random.default_rng(14).uniform(chain.lower, chain.upper, (20, chain.dof))
    assert np.abs(z.fk(q) - chain.fk(q)).max() < 1e-13
    assert np.abs(z.jacobian(q) - chain.jacobian(q)).max() < 1e-13
    for qi in q[:5]:
        assert np.abs(ik.fk(qi) - chain.fk(qi)).max() < 1e-13
        assert np.abs(kernel_jacobian(ik, qi) - chain.jacobian(qi)).max() < 1e-13
    # and it solves: a 5-joint chain reaches the position of reachable poses
    pos_ik = SpatialIK(chain, DLSOptions(position_only=True))
    rng = np.random.default_rng(15)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (20, chain.dof)))
    assert np.mean([pos_ik.solve(t, [chain.mid_pose()], rng=rng).ok for t in targets]) >= 0.95
