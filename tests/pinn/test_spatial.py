"""The spatial PINN: physics loss through the URDF chain's FK, training, save/load, hybrid solve."""

import json

import numpy as np
import pytest
import torch

from services.kinematics.spatial_ik import DLSOptions, pose_error_norms
from services.kinematics.urdf import bundled_chain
from services.pinn.spatial import (
    SpatialPinn,
    SpatialSolver,
    SpatialTrainConfig,
    load_spatial,
    pose_loss,
    sample_poses,
    save_spatial,
    train_spatial,
    wta_loss,
)


@pytest.fixture(scope="module")
def iiwa():
    return bundled_chain("kuka_iiwa")


@pytest.fixture(scope="module")
def small_model(iiwa):
    torch.manual_seed(0)
    return SpatialPinn(iiwa, hidden=32, layers=2, heads=3)


def test_training_steps_lower_the_physics_loss(iiwa):
    """Autograd runs through the chain's FK: a few Adam steps on fixed poses lower the loss."""
    torch.manual_seed(1)
    model = SpatialPinn(iiwa, hidden=32, layers=2, heads=2)
    _, pos, rot = sample_poses(
        model.zchain, iiwa.lower, iiwa.upper, 256, torch.Generator().manual_seed(2)
    )
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)

    def loss():
        q, _ = model(pos, rot)
        return wta_loss(pose_loss(model.zchain, q, pos, rot), 0.05)

    before = loss().item()
    for _ in range(40):
        opt.zero_grad()
        value = loss()
        value.backward()
        opt.step()
    grads = [p.grad for p in model.trunk.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert loss().item() < 0.8 * before


def test_physics_loss_is_zero_at_the_true_configuration(iiwa):
    z = iiwa.zform()
    q, pos, rot = sample_poses(z, iiwa.lower, iiwa.upper, 16, torch.Generator().manual_seed(3))
    per_head = pose_loss(z, q[:, None, :], pos, rot)
    assert per_head.shape == (16, 1) and float(per_head.max()) < 1e-10
    assert float(pose_loss(z, (q + 0.1)[:, None, :], pos, rot).min()) > 1e-4


def test_outputs_stay_inside_joint_limits_and_numpy_matches_torch(iiwa, small_model):
    targets = iiwa.fk(np.random.default_rng(4).uniform(iiwa.lower, iiwa.upper, (20, iiwa.dof)))
    seeds, score = small_model.seeds(targets)
    assert seeds.shape == (20, 3, iiwa.dof) and score.shape == (20, 3)
    # inside the limits, and off them: within `span` of each joint's range about its middle
    half = 0.5 * (iiwa.upper - iiwa.lower)
    assert np.all(np.abs(seeds - iiwa.mid_pose()) <= small_model.span * half + 1e-6)
    saturated = SpatialPinn(iiwa, hidden=8, layers=1, heads=2)
    with torch.no_grad():
        saturated.joints.bias.fill_(50.0)  # every head pushed as far up as it goes
    q_up = saturated.seeds(targets[:2])[0]
    assert np.allclose(q_up, iiwa.mid_pose() + 0.97 * half, atol=1e-5)
    assert np.allclose(saturated.numpy_seeder()(targets[0])[0], q_up[0], atol=1e-5)
    seeder = small_model.numpy_seeder()
    for t, s, sc in zip(targets, seeds, score):
        ns, nsc = seeder(t)
        assert np.allclose(ns, s, atol=1e-4) and np.allclose(nsc, sc, atol=1e-4)


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


@pytest.mark.parametrize("arm", ["kuka_iiwa", "franka_panda"])
def test_arm_frame_inputs_turn_with_the_arm_and_match_the_kernel(arm):
    """Turning a target about the base's z axis (what the first joint does) changes only the
    azimuth's cos and sin among the arm-frame inputs, and the compiled single-pose inputs are
    the training's (torch) ones."""
    from services.kinematics.kernel_layout import flat_targets
    from services.pinn.spatial import net_kernel

    chain = bundled_chain(arm)
    model = SpatialPinn(chain, hidden=16, layers=1, heads=2)
    assert model.arm_frame and model.n_inputs == 34
    # the shoulder is on the first joint's axis: a turn about z leaves it where it is
    assert np.allclose(model.shoulder[:2], 0.0) and model.shoulder[2] > 0.1
    q = np.random.default_rng(5).uniform(chain.lower, chain.upper, (50, chain.dof))
    targets = chain.fk(q)
    turned = np.einsum("ij,njk->nik", _rz(0.7), targets)

    def inputs(poses):
        t = torch.as_tensor(poses, dtype=torch.float64)
        return model.features(t[:, :3, 3], t[:, :3, :3]).numpy()

    a, b = inputs(targets), inputs(turned)
    azimuth = [15, 16]
    rest = [i for i in range(15, 34) if i not in azimuth]
    assert np.allclose(a[:, rest], b[:, rest], atol=1e-9)
    assert not np.allclose(a[:, azimuth], b[:, azimuth], atol=1e-3)
    x = np.empty(model.n_inputs, dtype=np.float32)
    for t12, row in zip(flat_targets(targets), a):
        net_kernel.pose_inputs(
            t12, model.reach, False, True, model.wrist_offset, True, model.shoulder, x
        )
        assert np.allclose(x, row, atol=1e-5)


def test_models_saved_before_the_arm_frame_inputs_and_span_load_as_they_were(tmp_path, iiwa):
    # as models were before: no arm-frame inputs, the heads over the whole range
    old = SpatialPinn(iiwa, hidden=16, layers=1, heads=2, arm_frame=False, span=1.0)
    folder = save_spatial(old, tmp_path / "old")
    meta = json.loads((folder / "model.json").read_text())
    del meta["architecture"]["arm_frame"], meta["architecture"]["span"]
    (folder / "model.json").write_text(json.dumps(meta))
    loaded, _ = load_spatial(folder)
    assert not loaded.arm_frame and loaded.n_inputs == 15 and loaded.span == 1.0
    targets = iiwa.fk(np.random.default_rng(8).uniform(iiwa.lower, iiwa.upper, (4, 7)))
    assert np.array_equal(loaded.seeds(targets)[0], old.seeds(targets)[0])
    assert np.allclose(
        loaded.numpy_seeder()(targets[0])[0], old.seeds(targets[:1])[0][0], atol=1e-4
    )


def test_train_spatial_runs_and_reports_raw_error(iiwa):
    cfg = SpatialTrainConfig(
        arm="kuka_iiwa", hidden=32, layers=2, heads=2, steps=30, batch=128, seed=3
    )
    result = train_spatial(cfg)
    m = result.metrics
    assert m["steps"] == 30 and len(result.loss_history) == 30
    for key in ("raw_position_error_median_m", "raw_orientation_error_median_rad", "train_time_s"):
        assert np.isfinite(m[key])
    assert np.mean(result.loss_history[-5:]) < np.mean(result.loss_history[:5])
    assert torch.get_num_threads() >= 1
    stopped = train_spatial(cfg, progress=lambda step, steps, loss: step < 10, progress_every=5)
    assert stopped.metrics["steps"] == 10


def test_position_only_model_takes_positions(iiwa):
    model = SpatialPinn(iiwa, hidden=16, layers=1, heads=2, position_only=True)
    q, score = model(torch.zeros(4, 3))
    assert q.shape == (4, 2, 7) and score.shape == (4, 2)
    assert model.numpy_seeder()(np.eye(4))[0].shape == (2, 7)
    solver = SpatialSolver(model, library_size=500)
    rng = np.random.default_rng(10)
    targets = iiwa.fk(rng.uniform(iiwa.lower, iiwa.upper, (10, 7)))
    single = [solver.solve(t, rng=rng) for t in targets]
    batch = solver.solve_batch(targets, rng=rng)
    assert all(s.ok for s in single) and batch.ok.all()
    p, _ = pose_error_norms(targets, iiwa.fk(batch.q))
    assert p.max() <= 1e-5


def test_save_load_round_trip_and_tampering(tmp_path, iiwa, small_model):
    folder = save_spatial(
        small_model, tmp_path / "m", SpatialTrainConfig(hidden=32, layers=2, heads=3), {"x": 1.0}
    )
    loaded, meta = load_spatial(folder)
    assert meta["chain"]["name"] == "kuka_iiwa" and meta["metrics"] == {"x": 1.0}
    targets = iiwa.fk(np.random.default_rng(6).uniform(iiwa.lower, iiwa.upper, (5, 7)))
    assert np.array_equal(loaded.seeds(targets)[0], small_model.seeds(targets)[0])

    weights = folder / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0x01
    weights.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256"):
        load_spatial(folder)

    folder = save_spatial(small_model, tmp_path / "m2")
    meta = json.loads((folder / "model.json").read_text())
    meta["architecture"]["hidden"] = 64
    (folder / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="shape"):
        load_spatial(folder)

    for field, value in (("span", 2.0), ("span", "abc"), ("hidden", -1)):
        folder = save_spatial(small_model, tmp_path / f"bad-{field}-{value}")
        meta = json.loads((folder / "model.json").read_text())
        meta["architecture"][field] = value
        (folder / "model.json").write_text(json.dumps(meta))
        with pytest.raises(ValueError, match=f"bad-{field}-{value}: model.json malformed"):
            load_spatial(folder)

    folder = save_spatial(small_model, tmp_path / "m3")
    with pytest.raises(ValueError, match="another chain"):
        load_spatial(folder, chain=bundled_chain("franka_panda"))
    (folder / "model.json").write_text("{not json")
    with pytest.raises(ValueError, match="unreadable"):
        load_spatial(folder)


def test_hybrid_solve_refines_network_seeds_within_limits(iiwa, small_model):
    """Even an untrained network's seeds, refined by DLS with restarts, solve reachable poses."""
    solver = SpatialSolver(small_model)
    rng = np.random.default_rng(7)
    q_true = rng.uniform(iiwa.lower, iiwa.upper, (30, 7))
    targets = iiwa.fk(q_true)
    mid = iiwa.mid_pose()
    sols = [solver.solve(t, mid, rng=rng) for t in targets]
    ok = np.array([s.ok for s in sols])
    q = np.stack([s.q for s in sols])
    assert ok.mean() >= 0.95
    assert np.all(q >= iiwa.lower) and np.all(q <= iiwa.upper)
    p, r = pose_error_norms(targets[ok], iiwa.fk(q[ok]))
    assert p.max() <= 1e-5 and r.max() <= 1e-5
    batch = solver.solve_batch(targets, rng=rng)
    assert batch.solve_rate >= 0.95 and np.all(batch.position_error[batch.ok] <= 1e-5)
    # the untrained network's first seed rarely converges: the other heads, then the library's
    # nearest-pose seeds, solve the rest
    assert (
        set(batch.stats["solved_by_round"]) >= {"seed0"}
        and sum(batch.stats["solved_by_round"].values()) == batch.ok.sum()
    )
    # on two threads (torch's pass, numba's attempts): the same answers
    targets_600 = iiwa.fk(rng.uniform(iiwa.lower, iiwa.upper, (600, 7)))
    one = solver.solve_batch(targets_600, rng=np.random.default_rng(3))
    two = SpatialSolver(small_model, batch_threads=2).solve_batch(
        targets_600, rng=np.random.default_rng(3)
    )
    assert np.array_equal(one.q, two.q) and one.ok.mean() >= 0.95
    no_library = SpatialSolver(small_model, library_size=0)
    assert no_library.library is None
    assert no_library.solve(targets[0], mid, rng=rng).ok


def test_every_head_is_tried_in_the_compiled_call_before_the_library(iiwa, small_model):
    """A pose the best-scored head misses is solved by the next heads in the same compiled
    call: the library's nearest-pose lookup (~50 µs, Python's attempts after it) only when every
    head has missed."""
    solver = SpatialSolver(small_model)
    looked_up = []
    nearest = solver.library.nearest
    solver.library.nearest = lambda targets, k, rows=None: (
        looked_up.append(k) or nearest(targets, k, rows)
    )
    rng = np.random.default_rng(11)
    targets = iiwa.fk(rng.uniform(iiwa.lower, iiwa.upper, (60, 7)))
    by_heads = 0
    for target in targets:
        before = len(looked_up)
        s = solver.solve(target, None, rng=rng)
        if s.ok and s.attempts <= small_model.n_heads:
            by_heads += s.attempts > 1
            assert len(looked_up) == before, "the library was asked before the heads ran out"
        elif s.attempts > small_model.n_heads:
            assert len(looked_up) == before + 1
    assert by_heads >= 1  # the case this is about occurred: a later head solved a pose


def test_the_packed_compiled_call_answers_as_the_one_with_every_argument(iiwa, small_model):
    """`seed_and_solve_packed` (three buffers, views taken inside) gives bit for bit what
    `seed_and_solve` gives with its 28 arguments, and refuses a target that is not finite."""
    from services.kinematics.kernel_layout import checked_flat
    from services.pinn.spatial import net_kernel

    solver = SpatialSolver(small_model, library_after=2)  # the later heads only filled in
    sd = solver.seeder
    args = solver.kernel_arg_groups()
    packed = net_kernel.pack_seed_and_solve(*args)
    rng = np.random.default_rng(5)
    q_now = iiwa.mid_pose()
    for target in iiwa.fk(rng.uniform(iiwa.lower, iiwa.upper, (40, 7))):
        _, flat = checked_flat(target)
        ordered_a, q_a = np.empty((sd.heads + 1, 7)), np.empty(7)
        ordered_b, q_b, flat_b = np.empty((sd.heads + 1, 7)), np.empty(7), np.empty(12)
        a = net_kernel.seed_and_solve(
            *args[0], flat, *args[1], q_now, True, *args[2], ordered_a, q_a
        )
        b = net_kernel.seed_and_solve_packed(*packed, target, q_now, True, ordered_b, q_b, flat_b)
        assert a == b and np.array_equal(q_a, q_b) and np.array_equal(flat, flat_b)
        filled = a[0] if a[1] else a[5]  # rows tried, or all of them after a miss
        assert np.array_equal(ordered_a[:filled], ordered_b[:filled])
        # the rows are the seeder's heads best-scored first, the current joints before or after
        heads, scores = sd(target)
        by_score = list(heads[np.argsort(scores)])
        rows = [q_now, *by_score] if a[6] else [*by_score, q_now]
        assert np.allclose(ordered_b[:filled], np.stack(rows)[:filled], atol=1e-6)
    bad = iiwa.fk(q_now)
    bad[1, 3] = np.nan
    assert (
        net_kernel.seed_and_solve_packed(*packed, bad, q_now, True, ordered_b, q_b, flat_b)[0] < 0
    )
    with pytest.raises(ValueError, match="target"):
        solver.solve(bad, q_now)


def test_current_pose_first_when_it_already_reaches_the_target(iiwa, small_model):
    """The solution nearest the current pose: when the current pose (nearly) reaches the target,
    it is the first seed, and the answer stays next to it rather than at a network branch."""
    solver = SpatialSolver(small_model)
    q_now = np.array([0.3, -0.5, 0.8, 1.1, -0.4, 0.7, 0.1])
    target = iiwa.fk(q_now + 0.003)
    cands = solver.candidates(target, q_now)
    assert np.allclose(cands[0], q_now)
    s = solver.solve(target, q_now, restarts=0)
    assert s.ok and s.attempts == 1 and np.linalg.norm(s.q - q_now) < 0.05
    far = solver.candidates(iiwa.fk(-q_now), q_now)
    # its error exceeds the network's prediction: tried after every head
    assert (
        len(far) == small_model.n_heads + 1
        and np.allclose(far[-1], q_now)
        and not np.allclose(far[0], q_now)
    )
    batch = solver.solve_batch(
        np.stack([target, iiwa.fk(-q_now)]), q_now, restarts=4, rng=np.random.default_rng(0)
    )
    assert batch.ok[0] and batch.attempts[0] == 1 and np.linalg.norm(batch.q[0] - q_now) < 0.05


def test_a_five_joint_arm_reaches_positions_and_never_claims_an_orientation_it_misses():
    """An arm of fewer than six joints gets a position-only model; asked for a full pose it
    answers the position with the orientation's residual reported, `solved` only where that
    residual is within the tolerance (poses from its own FK: reachable in full)."""
    from pathlib import Path

    from services.common.messages import Pose
    from services.kinematics.rotations import matrix_quaternion
    from services.kinematics.urdf_files import load_urdf_arm
    from services.pinn.spatial.pose_ik import solve_poses

    chain = load_urdf_arm(
        Path(__file__).parents[1] / "data" / "arms" / "five_axis_gripper_arm.urdf", "tool0"
    ).chain
    assert chain.dof == 5
    torch.manual_seed(0)
    solver = SpatialSolver(
        SpatialPinn(chain, hidden=16, layers=1, heads=2, position_only=True), library_size=500
    )
    rng = np.random.default_rng(4)
    reached = chain.fk(rng.uniform(chain.lower, chain.upper, (6, 5)))
    turned = reached.copy()
    turned[:, :3, :3] = turned[:, :3, :3] @ np.array(
        [[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]
    )  # 90° about the tool x
    positions = solve_poses(solver, [Pose(position=t[:3, 3].tolist()) for t in turned])
    assert positions.solved.all() and positions.position_error_m.max() <= 1e-5
    turned_answer = solve_poses(
        solver,
        [
            Pose(position=t[:3, 3].tolist(), orientation=matrix_quaternion(t[:3, :3]))
            for t in turned
        ],
    )
    assert turned_answer.position_error_m.max() <= 1e-5
    missed = turned_answer.orientation_error_rad > 1e-5
    assert missed.any() and not turned_answer.solved[missed].any()
    assert np.all(
        turned_answer.orientation_error_rad[missed] > 0.1
    )  # the residual is reported, not hidden
    # One by one (the compiled single-pose path), the orientation's residual is the true one.
    for target in turned:
        single = solver.solve(target, rng=np.random.default_rng(0))
        assert single.position_error <= 1e-5
        assert single.orientation_error == pytest.approx(
            float(pose_error_norms(target, chain.fk(single.q))[1]), abs=1e-9
        )
        assert single.orientation_error > 0.1


def test_five_joint_arm_aims_its_tool_axis_with_the_turn_about_it_free():
    """An aim (`IKRequest.aim`) asks for the position and the tool's z axis only: a five-joint arm
    meets it exactly (here turned by random angles about the tool axis, which no five joints can
    also hold), by both the one-by-one and the batch path, within the limits; the reported error
    is the angle between the axes, and an aim needs its orientation."""
    from pathlib import Path

    from services.common.messages import Pose
    from services.kinematics.rotations import matrix_quaternion
    from services.kinematics.urdf_files import load_urdf_arm
    from services.pinn.spatial.pose_ik import PoseRequestError, solve_poses

    chain = load_urdf_arm(
        Path(__file__).parents[1] / "data" / "arms" / "five_axis_gripper_arm.urdf", "tool0"
    ).chain
    torch.manual_seed(0)
    solver = SpatialSolver(
        SpatialPinn(chain, hidden=16, layers=1, heads=2, position_only=True), library_size=500
    )
    rng = np.random.default_rng(5)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (12, 5)))
    for t in targets:
        a = rng.uniform(-np.pi, np.pi)
        t[:3, :3] = t[:3, :3] @ np.array(
            [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]]
        )
    poses = [
        Pose(position=t[:3, 3].tolist(), orientation=matrix_quaternion(t[:3, :3])) for t in targets
    ]

    def check(answer, targets):
        reached = chain.fk(answer.joint_positions)
        assert answer.solved.all()
        assert np.abs(reached[:, :3, 3] - targets[:, :3, 3]).max() <= 1e-5
        angles = np.arccos(
            np.clip(np.einsum("ni,ni->n", reached[:, :3, 2], targets[:, :3, 2]), -1, 1)
        )
        np.testing.assert_allclose(answer.orientation_error_rad, angles, atol=1e-6)
        assert np.all(angles <= 1e-5)
        assert np.all(answer.joint_positions >= chain.lower) and np.all(
            answer.joint_positions <= chain.upper
        )

    check(solve_poses(solver, poses[:4], aim=True), targets[:4])  # the one-by-one path
    check(solve_poses(solver, poses, aim=True), targets)  # the batch path
    # the full poses of the same targets are out of a five-joint arm's reach
    assert not solve_poses(solver, poses).solved.all()
    with pytest.raises(PoseRequestError) as missing:
        solve_poses(solver, [Pose(position=targets[0, :3, 3].tolist())], aim=True)
    assert missing.value.field == "poses.0.orientation"


@pytest.mark.parametrize("position_only", [True, False])
def test_a_tool_points_position_is_solved_with_the_chain_extended_to_it(position_only):
    """`tool_point` (`IKRequest.tool_point_m`) asks for the position of a point fixed in the tip
    frame, not the tip's: met within 1e-5 m from the current joints (the loop's question) and
    from none, by the one-by-one and the batch paths, whatever the model's kind; orientations
    given are not asked. Siblings are kept per point, at most `MAX_TOOL_POINTS`."""
    from pathlib import Path

    from services.common.messages import Pose
    from services.kinematics.urdf_files import load_urdf_arm
    from services.pinn.spatial import solver as solver_module
    from services.pinn.spatial.pose_ik import solve_poses

    chain = load_urdf_arm(
        Path(__file__).parents[1] / "data" / "arms" / "five_axis_gripper_arm.urdf", "tool0"
    ).chain
    torch.manual_seed(0)
    solver = SpatialSolver(
        SpatialPinn(chain, hidden=16, layers=1, heads=2, position_only=position_only),
        library_size=500,
    )
    point = np.array([0.0, 0.02, 0.25])  # a camera's view point, 25 cm out along the tool
    rng = np.random.default_rng(6)
    q_true = rng.uniform(chain.lower, chain.upper, (10, 5))
    tips = chain.fk(q_true)
    goals = tips[:, :3, :3] @ point + tips[:, :3, 3]
    poses = [Pose(position=g.tolist(), orientation=[0.0, 0.0, 0.0, 1.0]) for g in goals]

    def check(answer):
        reached = chain.fk(answer.joint_positions)
        at = reached[:, :3, :3] @ point + reached[:, :3, 3]
        assert answer.solved.all()
        assert np.abs(at - goals[: len(at)]).max() <= 1e-5
        assert np.abs(answer.position_error_m).max() <= 1e-5
        assert np.all(answer.joint_positions >= chain.lower - 1e-12)
        assert np.all(answer.joint_positions <= chain.upper + 1e-12)

    near = q_true[0] + 0.05
    check(solve_poses(solver, poses[:1], near.tolist(), tool_point=point.tolist()))
    check(solve_poses(solver, poses[:3], tool_point=point.tolist()))  # one by one
    check(solve_poses(solver, poses, tool_point=point.tolist()))  # the batch path
    # It is the point that is put there, not the tip (0.25 m from it along the tool).
    answer = solve_poses(solver, poses[:3], tool_point=point.tolist())
    tips_at = chain.fk(answer.joint_positions)[:, :3, 3]
    assert np.linalg.norm(tips_at - goals[:3], axis=1) == pytest.approx([0.2508] * 3, abs=1e-3)
    assert solver.pointing(point) is solver.pointing(point.tolist())
    for k in range(solver_module.MAX_TOOL_POINTS + 1):
        solver.pointing([0.0, 0.0, 0.1 + 0.01 * k])
    assert len(solver._pointing) <= solver_module.MAX_TOOL_POINTS


def test_a_requests_restarts_draw_as_a_fresh_seeded_generator_whatever_came_before():
    """Each request's random restarts start from seed 0 (`pose_ik.SeededOnFirstDraw`, made only
    when a restart is drawn): the same request gets the same joints after any other, and the
    joints a generator made up front would give."""
    from services.common.messages import Pose
    from services.kinematics.rotations import matrix_quaternion
    from services.pinn.spatial.pose_ik import _solve_near, pose_matrices, solve_poses

    chain = bundled_chain("kuka_iiwa")
    torch.manual_seed(0)
    # three iterations an attempt: the head's and the library's seeds miss, restarts are drawn
    solver = SpatialSolver(
        SpatialPinn(chain, hidden=8, layers=1, heads=1),
        DLSOptions(max_iterations=3),
        library_size=20,
    )
    rng = np.random.default_rng(6)
    targets = chain.fk(rng.uniform(chain.lower, chain.upper, (4, chain.dof)))
    poses = [
        Pose(position=t[:3, 3].tolist(), orientation=matrix_quaternion(t[:3, :3])) for t in targets
    ]
    first = solve_poses(solver, poses[:1])
    solve_poses(solver, poses[1:])  # another request in between
    again = solve_poses(solver, poses[:1])
    np.testing.assert_array_equal(first.joint_positions, again.joint_positions)
    target = pose_matrices(poses[:1], position_only=False)[0]  # as the request carries it
    eager = _solve_near(solver, target, None, np.random.default_rng(0))
    np.testing.assert_array_equal(first.joint_positions[0], eager.q)
    assert eager.attempts > solver.seeder.heads + solver.library_seeds  # restarts were drawn


def test_a_look_keeps_the_camera_looking_down_at_the_table():
    """A look (`IKRequest.look_down`: the point on the camera's axis put on a table point) leaves
    the four-joint chain one joint to spare: from many seeds the plain answer meets the point
    with the camera facing the horizon or under the table. With the view check every such answer
    is replaced by one whose camera looks down from above (`workspace.looks_down`), the point
    still met within 1e-5 m; a point the camera can look at only from under the table is not
    reachable, for `out_of_view`."""
    from services.common.messages import Pose
    from services.kinematics import arms, tool_camera
    from services.kinematics.random_arm import random_chain_urdf
    from services.kinematics.workspace import LOOK_EYE_ABOVE_M
    from services.pinn.spatial.pose_ik import camera_looks_down, solve_poses

    model = arms.register_urdf(
        random_chain_urdf(np.random.default_rng(104), 4, name="random_chain_4dof"), None
    )
    chain = model.chain
    torch.manual_seed(0)
    solver = SpatialSolver(
        SpatialPinn(chain, hidden=16, layers=1, heads=2, position_only=True), library_size=500
    )
    distance = 0.3
    point = tool_camera.look_point(model.camera_in_tip, distance)
    looks = camera_looks_down(solver, model.camera_in_tip)
    rng = np.random.default_rng(0)
    turned_away = 0
    for _ in range(40):
        seed = rng.uniform(chain.lower, chain.upper).tolist()
        radius, heading = rng.uniform(0.3, 0.5), rng.uniform(-np.pi, np.pi)
        pose = [Pose(position=[radius * np.cos(heading), radius * np.sin(heading), 0.0])]
        plain = solve_poses(solver, pose, seed, tool_point=point.tolist())
        if not plain.solved[0] or looks(plain.joint_positions)[0]:
            continue
        turned_away += 1
        kept = solve_poses(solver, pose, seed, tool_point=point.tolist(), looks=looks)
        assert kept.solved[0] and looks(kept.joint_positions)[0]
        tip = chain.fk(kept.joint_positions[0])
        assert np.linalg.norm(tip[:3, :3] @ point + tip[:3, 3] - pose[0].position) <= 1e-5
    assert turned_away >= 5  # the check had answers to mend

    # A point reached only with the camera below the table's top: the eye is `distance` above
    # it at most.
    q = rng.uniform(chain.lower, chain.upper, (4000, 4))
    tips = chain.fk(q)
    at = np.einsum("nij,j->ni", tips[:, :3, :3], point) + tips[:, :3, 3]
    low = at[at[:, 2] < LOOK_EYE_ABOVE_M - distance - 0.02]
    assert len(low)
    pose = [Pose(position=low[0].tolist())]
    assert solve_poses(solver, pose, tool_point=point.tolist()).solved[0]
    kept = solve_poses(solver, pose, tool_point=point.tolist(), looks=looks)
    assert not kept.solved[0] and kept.reasons == ["out_of_view"]

    # From the current joints the way there must keep the view too: two configurations that
    # both look down, with the straight way between them sweeping the camera past it.
    views = rng.uniform(chain.lower, chain.upper, (400, 4))
    views = views[looks(views)]
    pairs = (
        (a, b) for a in views[:40] for b in views[:40] if not looks(np.linspace(a, b, 9)).all()
    )
    start, end = next(pairs)
    from_start = camera_looks_down(solver, model.camera_in_tip, start)
    assert looks(end[None])[0] and not from_start(end[None])[0]
    assert from_start(start + 0.01 * (end - start))[0]  # a small step keeps it
