"""The sim_robot's `RobotDescription`, built from its world (pure: no Zenoh).

What a model must fit to drive this robot (its arm kind, link lengths for the planar arm or the
URDF's name, the joints and their limits) and what the loop needs to turn its camera into the
world (base position, camera intrinsics). The joints and limits are the world's own (the ones its
PID clamps targets to), not a copy of the settings, so the description cannot drift from the arm.
"""

from __future__ import annotations

from services.common.messages import RobotDescription
from services.sim_robot.world import TableWorld


def describe(world: TableWorld) -> RobotDescription:
    """The description of `world`'s arm; the camera's intrinsics at its current (start) pose."""
    eye, rotation = world.camera_pose()
    base = world.client.getBasePositionAndOrientation(world.body)[0]
    return RobotDescription(
        robot=world.robot_id,
        arm=world.arm_name,
        link_lengths=world._link_lengths(),
        joint_names=list(world.joint_names),
        joint_limits=[[float(lo), float(hi)] for lo, hi in zip(world._lower, world._upper)],
        # The planar arm's base is lifted to its link plane; the description gives where it
        # stands on the table.
        base_position=[float(base[0]), float(base[1]), 0.0 if world.arm_name == "planar2r" else float(base[2])],
        camera=world._intrinsics_at(eye, rotation),
    )
