"""The simulated robot's `RobotDescription`: what a model must fit to drive it (arm, geometry,
joint limits) and what the loop needs to turn its camera into the world. Pure: from the settings
and the world, no transport."""

from __future__ import annotations

from services.common.messages import RobotDescription
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.world import TableWorld


def describe(settings: SimRobotSettings, world: TableWorld) -> RobotDescription:
    lower, upper = world.joint_limits
    return RobotDescription(
        robot=settings.robot_id,
        arm=settings.arm,
        link_lengths=list(settings.link_lengths) if settings.arm == "planar2r" else [],
        joint_names=list(world.joint_names),
        joint_limits=[[float(lo), float(hi)] for lo, hi in zip(lower, upper)],
        base_position=[0.0, 0.0, 0.0],
        camera=world.intrinsics,
    )
