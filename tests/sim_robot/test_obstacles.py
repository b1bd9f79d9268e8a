"""Pure tier: the cell's obstacles in the simulation (real PyBullet, DIRECT): solid bodies placed
and removed, the arm's touches counted once each, refusals naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from services.common.messages import Obstacle
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.spatial_world import SpatialArmWorld
from services.sim_robot.world import SceneError


@pytest.fixture
def world():
    with SpatialArmWorld(SimRobotSettings(arm="kuka_iiwa", watchdog_s=0)) as w:
        yield w


def link_position(world, link: int) -> np.ndarray:
    return np.array(world.client.getLinkState(world.body, link)[0])


def test_obstacles_are_placed_listed_and_removed_with_ids_and_revisions(world):
    box = world.add_obstacle(Obstacle(shape="box", position=[0.6, 0.3, 0.1], size=[0.1, 0.1, 0.2]))
    ball = world.add_obstacle(
        Obstacle(shape="sphere", position=[0.3, -0.5, 0.2], radius=0.05, obstacle_id="ball")
    )
    assert (box.obstacle_id, ball.obstacle_id) == ("obs1", "ball")
    current = world.obstacle_set()
    assert current.revision == 2 and [o.obstacle_id for o in current.obstacles] == ["obs1", "ball"]
    assert world.scene_state().obstacles == current.obstacles
    bodies = world.client.getNumBodies()
    assert world.remove_obstacle("obs1").shape == "box"
    assert world.client.getNumBodies() == bodies - 1
    assert world.obstacle_set().revision == 3


@pytest.mark.parametrize(
    "obstacle, field, status",
    [
        (Obstacle(shape="sphere", position=[5.0, 0.0, 0.2], radius=0.1), "position", 422),
        (Obstacle(shape="sphere", position=[0.2, 0.0, 9.0], radius=0.1), "position", 422),
        (
            Obstacle(shape="sphere", position=[0.2, 0.5, 0.2], radius=0.1, obstacle_id="a"),
            "obstacle_id",
            409,
        ),
    ],
)
def test_an_obstacle_the_cell_cannot_take_is_refused_naming_the_field(
    world, obstacle, field, status
):
    world.add_obstacle(
        Obstacle(shape="sphere", position=[0.2, 0.5, 0.2], radius=0.1, obstacle_id="a")
    )
    with pytest.raises(SceneError) as info:
        world.add_obstacle(obstacle)
    assert (info.value.field, info.value.status) == (field, status)
    with pytest.raises(SceneError) as info:
        world.remove_obstacle("nothing")
    assert (info.value.field, info.value.status) == ("obstacle_id", 404)


def test_an_obstacle_the_arm_reaches_into_is_solid_and_the_touch_is_counted_once(world):
    world.step(240)
    assert world.arm_contacts == 0
    # A box around the wrist where the arm stands: the physics reports the touch.
    wrist = link_position(world, 5)
    world.add_obstacle(Obstacle(shape="box", position=wrist.tolist(), size=[0.3, 0.3, 0.3]))
    world.step(120)
    assert world.arm_contacts >= 1 and world.last_contact[0] == "obs1"
    touches = world.arm_contacts
    world.step(120)  # the contact lasts: no new touch
    assert world.arm_contacts == touches
    world.remove_obstacle("obs1")
    world.step(10)
    assert world.arm_contacts == touches


def test_an_obstacle_away_from_the_arm_is_never_touched(world):
    world.add_obstacle(
        Obstacle(shape="cylinder", position=[-0.8, 0.8, 0.3], radius=0.05, height=0.6)
    )
    world.step(480)
    assert world.arm_contacts == 0
