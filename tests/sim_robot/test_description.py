"""The sim_robot's RobotDescription: pure from the world, and answered on the bus."""

import math

import pytest
import zenoh

from services.common import keys
from services.common.messages import RobotDescription
from services.kinematics import tool_camera
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.description import describe
from services.sim_robot.spatial_world import world_for
from tests.conftest import wait_until
from tests.sim_robot.test_node import node_running


def test_planar_description_carries_its_own_geometry_and_limits():
    limits = [[-1.5, 1.5], [-2.0, 2.5]]
    settings = SimRobotSettings(
        robot_id="arm1", link_lengths=[0.3, 0.25], joint_limits=limits, watchdog_s=0
    )
    with world_for(settings) as world:
        d = describe(settings, world)
    assert d.robot == "arm1" and d.arm == "planar2r"
    assert d.link_lengths == [0.3, 0.25]
    assert d.joint_limits == limits
    assert d.joint_names == list(world.joint_names) and len(d.joint_names) == 2
    assert d.base_position == [0.0, 0.0, 0.0]
    assert d.camera is not None and d.camera.depth == pytest.approx(settings.camera_height_m)
    assert (d.camera.width, d.camera.height_px) == (settings.image_width, settings.image_height)


def test_spatial_description_names_its_urdf_with_the_urdf_limits():
    settings = SimRobotSettings(arm="kuka_iiwa", watchdog_s=0)
    with world_for(settings) as world:
        d = describe(settings, world)
    chain = tool_camera.arm_chain("kuka_iiwa")
    assert d.arm == "kuka_iiwa" and d.link_lengths == []
    assert d.joint_names == list(chain.joint_names)
    assert d.joint_limits == [
        [pytest.approx(lo), pytest.approx(hi)] for lo, hi in zip(chain.lower, chain.upper)
    ]
    assert d.camera is not None and (d.camera.width, d.camera.height_px) == (
        settings.image_width,
        settings.image_height,
    )


@pytest.mark.transport
def test_node_answers_its_description_also_to_a_wildcard_query(session, client_settings):
    with node_running(client_settings, robot_id="arm7", link_lengths=[0.45, 0.35]):

        def answers() -> list[RobotDescription]:
            replies = session.get(
                keys.description("*"),
                timeout=1.0,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            return [
                RobotDescription.model_validate_json(r.ok.payload.to_bytes())
                for r in replies
                if r.ok is not None
            ]

        # Until the node has built its world and declared the queryable.
        got = wait_until(answers, timeout=30, interval=0.1, what="the description")
        assert [d.robot for d in got] == ["arm7"]
        assert got[0].link_lengths == [0.45, 0.35]
        assert got[0].joint_limits == [[-math.pi, math.pi], [-math.pi, math.pi]]
