"""The simulated robot's `RobotDescription`: what a model must fit to drive it (arm, geometry,
joint limits) and what the loop needs to turn its camera into the world. Pure: from the settings
and the world, no transport.

A spatial arm's description carries its chain, tip and camera mount, and a user's arm its URDF
too (with its sha256), so that pinn, the gateway and the ROS 2 bridge know the arm from the bus
alone (`services.kinematics.arms.register_described`)."""

from __future__ import annotations

import hashlib

from services.common.messages import RobotDescription
from services.kinematics.urdf_arm import chain_record
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.world import TableWorld


def describe(settings: SimRobotSettings, world: TableWorld) -> RobotDescription:
    lower, upper = world.joint_limits
    model = getattr(world, "model", None)  # a spatial arm's; the planar arm is its link lengths
    description = RobotDescription(
        robot=settings.robot_id,
        arm=world.arm_name,
        link_lengths=list(settings.link_lengths) if model is None else [],
        joint_names=list(world.joint_names),
        joint_limits=[[float(lo), float(hi)] for lo, hi in zip(lower, upper)],
        base_position=[0.0, 0.0, 0.0],
        camera=world.intrinsics,
    )
    if model is None:
        return description
    tuning = world.tuning
    return description.model_copy(
        update={
            "urdf": model.urdf,
            "urdf_sha256": hashlib.sha256(model.urdf.encode()).hexdigest() if model.urdf else "",
            "tip_link": model.chain.tip,
            "camera_in_tip": [[float(v) for v in row] for row in model.camera_in_tip],
            "chain": chain_record(model.chain),
            "view_height_m": float(tuning.view_height_m),
            "view_tilt_rad": float(tuning.view_tilt_rad),
            "look_distance_m": float(tuning.look_distance_m),
            "object_reach_m": [float(world.near_reach), float(world.far_reach)],
            "object_headings_rad": [float(a) for a in world.object_headings or ()],
        }
    )
