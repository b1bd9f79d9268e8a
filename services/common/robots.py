"""Does a model fit its robot? Pure (no torch, no Zenoh): pinn refuses a deploy with it, the
gateway's `/readyz` asks it of every deployed model.

A model records the arm it was trained for (`ModelInfo.robot`: a `Planar2RSpec` or a `UrdfSpec`);
a robot says what it is in its `RobotDescription`. They fit when

- the arm kinds are the same (planar 2R vs a URDF arm; for URDF arms the same URDF name),
- a planar model's link lengths are the robot's within `LENGTH_TOLERANCE_M` (the loop otherwise
  solves for another arm: issue 14 measured 34 mm short of a reachable object),
- the model covers the robot's joint limits exactly: a planar model answers over the full circle
  of each joint, so a robot with narrower limits gets answers it cannot follow, unless the model
  records limits of its own (`model_limits`); a spatial model is trained within its URDF's limits,
  which are then the ones the robot must have.

`misfit` names the first difference (the 409's message), or answers None.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from services.common.messages import Planar2RSpec, RobotDescription, UrdfSpec

LENGTH_TOLERANCE_M = 1e-6
LIMIT_TOLERANCE_RAD = 1e-6
FULL_CIRCLE = ((-math.pi, math.pi), (-math.pi, math.pi))
"""The joint range a planar model answers over (`Planar2R`'s default limits)."""


def model_arm(spec: Planar2RSpec | UrdfSpec) -> str:
    """The `ArmName` a model's robot spec is for."""
    return spec.name if spec.kind == "urdf" else "planar2r"


def _urdf_limits(arm: str) -> list[tuple[float, float]]:
    from services.kinematics.tool_camera import arm_chain  # parses the URDF: only when asked

    chain = arm_chain(arm)
    return list(zip(chain.lower, chain.upper))


def _limits_misfit(
    model: Sequence[Sequence[float]], robot: Sequence[Sequence[float]], names: Sequence[str], whose: str
) -> str | None:
    if len(model) != len(robot):
        return f"joint count: the model has {len(model)} joints, the robot {len(robot)}"
    for j, ((mlo, mhi), (rlo, rhi)) in enumerate(zip(model, robot)):
        if abs(mlo - rlo) > LIMIT_TOLERANCE_RAD or abs(mhi - rhi) > LIMIT_TOLERANCE_RAD:
            name = names[j] if j < len(names) else f"joint {j}"
            return (
                f"joint_limits[{j}] ({name}): the robot's are [{rlo:.6g}, {rhi:.6g}] rad, "
                f"the model answers over [{mlo:.6g}, {mhi:.6g}] rad ({whose})"
            )
    return None


def misfit(
    spec: Planar2RSpec | UrdfSpec,
    description: RobotDescription,
    model_limits: Sequence[Sequence[float]] | None = None,
) -> str | None:
    """Why a model trained for `spec` does not fit the described robot, or None if it fits.

    `model_limits`: the joint limits the model records, if it does; by default a planar model's
    are the full circle and a spatial model's its URDF's."""
    arm = model_arm(spec)
    if arm != description.arm:
        return f"arm: the model is for {arm}, robot {description.robot} is a {description.arm}"
    if spec.kind == "planar2r":
        robot_lengths = list(description.link_lengths)
        if len(robot_lengths) != 2:
            return f"link_lengths: robot {description.robot} describes {len(robot_lengths)} link lengths, a planar 2R has 2"
        for i, (m, r) in enumerate(zip(spec.link_lengths, robot_lengths)):
            if abs(m - r) > LENGTH_TOLERANCE_M:
                return (
                    f"link_lengths[{i}]: the model is for {_lengths(spec.link_lengths)} m, "
                    f"robot {description.robot} has {_lengths(robot_lengths)} m"
                )
        limits, whose = (model_limits, "recorded") if model_limits is not None else (FULL_CIRCLE, "the full circle")
    else:
        limits, whose = (model_limits, "recorded") if model_limits is not None else (_urdf_limits(arm), f"{arm}'s URDF")
    return _limits_misfit(limits, description.joint_limits, description.joint_names, whose)


def _lengths(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def fitting_spec(description: RobotDescription) -> Planar2RSpec | UrdfSpec:
    """The robot spec a model must be trained for to fit `description` (the bootstrap's)."""
    if description.arm == "planar2r":
        return Planar2RSpec(link_lengths=list(description.link_lengths))
    return UrdfSpec(name=description.arm)
