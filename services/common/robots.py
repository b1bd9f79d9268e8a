"""Does a model fit its robot? Pure (no torch, no Zenoh): pinn refuses a deploy with it, the
gateway's `/readyz` asks it of every deployed model.

A model records the arm it was trained for (`ModelInfo.robot`: a `Planar2RSpec` or a `UrdfSpec`);
a robot says what it is in its `RobotDescription`. They fit when

- the arm families are the same (planar 2R vs a URDF arm);
- a planar model's link lengths are the robot's within `LENGTH_TOLERANCE_M` (the loop otherwise
  solves for another arm: issue 14 measured 34 mm short of a reachable object);
- a spatial model's chain is the robot's: joint types, axes, origins, limits and the tip offset
  (`urdf_arm.chain_misfit`), not a name: a model trained for a URDF fits every robot built from
  the same chain, whatever the file or the robot is called;
- the model covers the robot's joint limits exactly: a planar model answers over the full circle
  of each joint, so a robot with narrower limits gets answers it cannot follow, unless the model
  records limits of its own (`model_limits`); a spatial model is trained within its URDF's limits,
  which are then the ones the robot must have.

`misfit` names the first difference (the 409's message), or answers None.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

from services.common.messages import Planar2RSpec, RobotDescription, UrdfSpec
from services.kinematics import arms

LENGTH_TOLERANCE_M = 1e-6
LIMIT_TOLERANCE_RAD = 1e-6
FULL_CIRCLE = ((-math.pi, math.pi), (-math.pi, math.pi))
"""The joint range a planar model answers over (`Planar2R`'s default limits)."""


def model_arm(spec: Planar2RSpec | UrdfSpec) -> str:
    """The arm a model's robot spec names: `planar2r`, a bundled arm, or a URDF's label."""
    return spec.name if spec.kind == "urdf" else "planar2r"


def spec_chain(spec: UrdfSpec):
    """The chain a spatial spec is for: its own URDF's, or the bundled arm's (a `SerialChain`;
    `UrdfError`, a ValueError, naming what is wrong with the URDF)."""
    if spec.urdf:
        return _parsed_chain(spec.urdf, spec.tip_link)
    return arms.get(spec.name).chain


@lru_cache(maxsize=16)
def _parsed_chain(urdf: str, tip: str):
    from services.kinematics.urdf_arm import parse_urdf_arm

    return parse_urdf_arm(urdf, tip or None).chain


def described_chain(description: RobotDescription) -> dict:
    """The chain record a spatial robot describes (its own, or its bundled arm's)."""
    if description.chain is not None:
        return description.chain
    from services.kinematics.urdf_arm import chain_record

    return chain_record(arms.get(description.arm).chain)


def _limits_misfit(
    model: Sequence[Sequence[float]],
    robot: Sequence[Sequence[float]],
    names: Sequence[str],
    whose: str,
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
    if (spec.kind == "planar2r") != arms.is_planar(description.arm):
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
        limits, whose = (
            (model_limits, "recorded")
            if model_limits is not None
            else (FULL_CIRCLE, "the full circle")
        )
    else:
        from services.kinematics.urdf_arm import chain_misfit, chain_record

        try:
            chain = spec_chain(spec)
            robot_chain = described_chain(description)
        except ValueError as exc:
            return f"chain: {exc}"
        why = chain_misfit(chain_record(chain), robot_chain)
        if why is not None:
            return f"chain: the model is for {arm}, robot {description.robot} ({description.arm}) differs: {why}"
        limits, whose = (
            (model_limits, "recorded")
            if model_limits is not None
            else (list(zip(chain.lower, chain.upper)), f"{arm}'s URDF")
        )
    return _limits_misfit(limits, description.joint_limits, description.joint_names, whose)


def _lengths(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def fitting_spec(description: RobotDescription) -> Planar2RSpec | UrdfSpec:
    """The robot spec a model must be trained for to fit `description` (the bootstrap's)."""
    if arms.is_planar(description.arm):
        return Planar2RSpec(link_lengths=list(description.link_lengths))
    # Fewer than six joints cannot hold every pose: such an arm learns positions.
    position_only = len(description.joint_names) < 6
    if description.urdf:
        return UrdfSpec(
            name=description.arm,
            urdf=description.urdf,
            tip_link=description.tip_link,
            position_only=position_only,
        )
    return UrdfSpec(name=description.arm, position_only=position_only)


def know_arm(description: RobotDescription) -> None:
    """Make a described URDF arm known in this process (`arms.register_described`), so that its
    images, detections and joint states can be turned into the world here; ValueError when the
    description's URDF, tip and camera mount are not the arm its key names."""

    if arms.URDF_KEY.match(description.arm):
        arms.register_described(
            description.arm, description.urdf, description.tip_link, description.camera_in_tip
        )
