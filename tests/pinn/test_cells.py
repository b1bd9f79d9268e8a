"""Collision-free IK: each robot's cell (`services.pinn.cells`) with the real checker
(`services.kinematics.collision`) behind `solve_poses(..., is_free=...)`: a pose whose nearest
solution puts the arm through the table gets another branch, a pose inside an obstacle none."""

from __future__ import annotations

import numpy as np
import pytest

from services.common.messages import Obstacle, ObstacleSet, Pose, RobotDescription
from services.kinematics import arms
from services.kinematics.collision import CollisionChecker, Scene
from services.kinematics.rotations import matrix_quaternion
from services.pinn.cells import Cells, scene_of
from services.pinn.spatial import SpatialSolver, solve_poses
from tests.pinn.test_spatial_serving import _tiny_spatial


@pytest.fixture(scope="module")
def solver():
    return SpatialSolver(_tiny_spatial().model, library_size=2000)


@pytest.fixture(scope="module")
def cells():
    return Cells()


def pose_of(chain, q) -> Pose:
    tip = chain.fk(np.asarray(q))
    return Pose(position=tip[:3, 3].tolist(), orientation=matrix_quaternion(tip[:3, :3]))


def table_crossings(solver, cells, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(a configuration through the table, a free solution of the same pose) for `n` poses. The
    free one is found independently of the solver under test: 256 random seeds refined by the
    plain damped least squares, checked by the checker."""
    from services.kinematics.collision import CollisionChecker, Scene

    ik, chain = solver.ik, solver.model.chain
    with_table = cells.checker("arm0", "kuka_iiwa")
    without = CollisionChecker(cells.model("kuka_iiwa"), Scene(table=False))
    rng = np.random.default_rng(3)
    q = rng.uniform(chain.lower, chain.upper, (8000, chain.dof))
    crossing = q[~with_table.free_batch(q) & without.free_batch(q)]
    out = []
    for through in crossing:
        target = chain.fk(through)
        seeds = rng.uniform(chain.lower, chain.upper, (256, chain.dof))
        found, ok, *_ = ik._batch_refine(np.repeat(target[None], len(seeds), axis=0), seeds)
        found = found[ok]
        free = found[with_table.free_batch(found)] if len(found) else found
        if len(free):
            out.append((through, free[0]))
            if len(out) == n:
                return out
    raise AssertionError(f"only {len(out)} poses with a branch through the table and a free one")


def test_a_pose_whose_nearest_branch_hits_the_table_gets_a_free_one(solver, cells):
    chain = solver.model.chain
    arm = cells.arm_for("arm0", chain)
    assert arm == "kuka_iiwa"
    checker = cells.checker("arm0", arm)
    cases = table_crossings(solver, cells, 6)
    moved = 0
    for through, _free in cases:
        pose = pose_of(chain, through)
        plain = solve_poses(solver, [pose], current=through)
        assert np.abs(plain.joint_positions[0] - through).max() < 1e-4  # the colliding branch
        guarded = solve_poses(solver, [pose], current=through, is_free=cells.is_free("arm0", arm))
        if guarded.solved[0]:
            moved += 1
            assert checker.check(guarded.joint_positions[0]) is None
            assert guarded.position_error_m[0] < 1e-5 and guarded.orientation_error_rad[0] < 1e-5
            assert guarded.reasons == [""]
        else:
            assert guarded.reasons == ["collision"]
    # each pose has a free branch (the reference found one): the solver finds one on (nearly) all
    assert moved >= len(cases) - 1, moved


def test_several_free_solutions_are_all_free_and_exact(solver, cells):
    chain = solver.model.chain
    checker = cells.checker("arm0", "kuka_iiwa")
    q = np.random.default_rng(8).uniform(chain.lower, chain.upper, (500, chain.dof))
    high = q[checker.free_batch(q) & (chain.fk(q)[:, 2, 3] > 0.5)]  # well clear of the table
    q_free = high[0]
    answer = solve_poses(
        solver, [pose_of(chain, q_free)], solutions=6, is_free=cells.is_free("arm0", "kuka_iiwa")
    )
    (branches,) = answer.solutions
    assert len(branches.q) >= 2
    assert all(checker.check(qi) is None for qi in branches.q)
    assert branches.position_error.max() < 1e-5


def test_a_pose_inside_an_obstacle_has_every_branch_colliding(solver):
    chain = solver.model.chain
    cells = Cells()
    q = chain.mid_pose() + 0.2
    target = pose_of(chain, q)
    cells.update(
        ObstacleSet(
            robot="arm1",
            revision=1,
            obstacles=[
                Obstacle(shape="sphere", position=target.position, radius=0.08, obstacle_id="ball")
            ],
        )
    )
    answer = solve_poses(solver, [target], current=q, is_free=cells.is_free("arm1", "kuka_iiwa"))
    assert not answer.solved[0] and answer.reasons == ["collision"]
    assert answer.solutions[0].collided > 0
    # the same pose with the obstacle gone is reached again: the checker follows the set
    cells.update(ObstacleSet(robot="arm1", revision=2, obstacles=[]))
    again = solve_poses(solver, [target], current=q, is_free=cells.is_free("arm1", "kuka_iiwa"))
    assert again.solved[0] and again.reasons == [""]


def test_obstacles_move_into_the_base_frame_of_a_robot_standing_elsewhere():
    described = ObstacleSet(
        robot="arm2",
        obstacles=[Obstacle(shape="box", position=[1.5, 0.0, 0.2], size=[0.1, 0.1, 0.1])],
    )
    scene = scene_of(described, base_position=(1.0, 0.0, 0.1))
    (box,) = scene.obstacles
    assert box.position == pytest.approx((0.5, 0.0, 0.1)) and scene.table_z == pytest.approx(-0.1)


def test_an_arm_without_a_description_of_its_chain_is_refused_naming_the_field(solver):
    from services.kinematics.urdf import bundled_chain

    cells = Cells()
    panda = bundled_chain("franka_panda")
    description = RobotDescription(robot="arm0", arm="kuka_iiwa", joint_names=[], joint_limits=[])
    # the robot says it is an iiwa, the model is a Panda's: the Panda's own geometry is used
    assert cells.arm_for("arm0", panda, description) == "franka_panda"
    renamed = type(panda)(
        name="my_arm",
        root=panda.root,
        tip=panda.tip,
        joints=panda.joints,
        tip_offset=panda.tip_offset,
    )
    with pytest.raises(ValueError, match="avoid_collisions"):
        cells.arm_for("arm0", renamed, None)


def test_the_way_there_is_checked_from_the_current_joints(solver):
    from services.kinematics.collision import CollisionChecker, Scene

    chain = solver.model.chain
    cells = Cells()
    model = cells.model("kuka_iiwa")
    rng = np.random.default_rng(11)
    plain = CollisionChecker(model, Scene())
    # Two free configurations far apart; a ball where the tip passes halfway between them.
    while True:
        start, goal = rng.uniform(chain.lower, chain.upper, (2, chain.dof))
        middle = chain.fk(0.5 * (start + goal))[:3, 3]
        ends = chain.fk(np.stack([start, goal]))[:, :3, 3]
        if (
            plain.free(start)
            and plain.free(goal)
            and middle[2] > 0.2
            and np.linalg.norm(ends - middle, axis=1).min() > 0.25
        ):
            break
    cells.update(
        ObstacleSet(
            robot="arm3",
            obstacles=[Obstacle(shape="sphere", position=middle.tolist(), radius=0.06)],
        )
    )
    checker = cells.checker("arm3", "kuka_iiwa")
    assert checker.free(start) and checker.free(goal) and not checker.path_free(start, goal)
    target = pose_of(chain, goal)
    ends_only = solve_poses(
        solver, [target], current=goal, is_free=cells.is_free("arm3", "kuka_iiwa")
    )
    assert ends_only.solved[0]  # the goal itself is free: without the way, it is the answer
    answer = solve_poses(
        solver,
        [target],
        current=start,
        is_free=cells.is_free("arm3", "kuka_iiwa"),
        reach_free=cells.path_check("arm3", "kuka_iiwa", start),
    )
    if answer.solved[0]:
        assert checker.path_free(start, answer.joint_positions[0])
        assert np.abs(answer.joint_positions[0] - goal).max() > 1e-3  # not the blocked way
    else:
        assert answer.reasons == ["collision"]


def test_the_way_checked_for_the_loop_keeps_its_clearance_from_obstacles():
    """`check_path`'s way keeps `path_clearance_m` from obstacles (the controller follows it only
    approximately); `avoid_collisions` alone takes a solution that clears them by less."""
    cells = Cells(path_clearance_m=0.02)
    chain = arms.get("kuka_iiwa").chain
    q = chain.mid_pose() + 0.3
    above = chain.fk(q)[:3, 3] + [0.0, 0.0, 0.25]
    plain = CollisionChecker(cells.model("kuka_iiwa"), Scene())
    assert plain.free(q)

    def ball(radius: float) -> ObstacleSet:
        sphere = Obstacle(shape="sphere", position=above.tolist(), radius=radius)
        return ObstacleSet(robot="arm5", obstacles=[sphere])

    touching, clear = 0.30, 0.01  # the ball's radius where it touches the arm, and where not
    for _ in range(30):
        middle = 0.5 * (touching + clear)
        cells.update(ball(middle))
        if cells.checker("arm5", "kuka_iiwa").free(q):
            clear = middle
        else:
            touching = middle
    near = ball(clear - 0.005)  # 5 mm off the arm
    cells.update(near)
    assert cells.is_free("arm5", "kuka_iiwa")(q[None])[0]
    assert not cells.path_check("arm5", "kuka_iiwa", q)(q[None])[0]
    no_clearance = Cells()
    no_clearance.update(near)
    assert no_clearance.path_check("arm5", "kuka_iiwa", q)(q[None])[0]
