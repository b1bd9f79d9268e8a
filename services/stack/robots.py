"""The robots of a stack, as `make up ROBOTS="arm0=planar2r arm1=planar2r:0.3,0.25 arm2=kuka_iiwa"`
(or the launcher's repeated `--robot ID=ARM[:L1,L2]`) names them, or a user's own arm by its file:
`ur=path/to/arm.urdf:tool0` (`ID=PATH[:TIP_LINK]`, `.urdf` or `.xacro`; a xacro's arguments after
`?`, `ur=ur.urdf.xacro:tool0?ur_type:=ur5e,name:=ur`, or in `PINNBOT_SIM_XACRO_ARGS`). A file is
read and checked here, so a URDF that cannot be used stops the launcher before anything starts.
Pure: parsing and the per-robot environment of each process, no processes.

Each robot gets a sim_robot and a perception of its own (`PINNBOT_SIM_ROBOT_ID`,
`PINNBOT_PERCEPTION_ROBOT_ID`, `PINNBOT_SIM_ARM`, `PINNBOT_SIM_LINK_LENGTHS` or `PINNBOT_SIM_URDF`,
`PINNBOT_SIM_TIP_LINK` and `PINNBOT_SIM_XACRO_ARGS`, and the robot id as
`PINNBOT_INSTANCE`, so that their liveliness and stats keys do not collide); the orchestrator,
pinn and the gateway serve them all (`robots_env`).
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from services.common.messages import NAMED_ARMS

ARMS = NAMED_ARMS
URDF_SUFFIXES = (".urdf", ".xacro")
ROBOT_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
PER_ROBOT = ("sim_robot", "perception")
"""The services a stack runs once per robot."""


@dataclass(frozen=True)
class RobotSpec:
    robot_id: str
    arm: str = "planar2r"
    """A named arm, or for a URDF robot its key (`services.kinematics.arms`)."""
    link_lengths: tuple[float, float] | None = None
    """Planar arms only; None: sim_robot's default (0.5 + 0.4 m)."""
    urdf: str | None = None
    """A user's arm: its URDF or xacro file (absolute)."""
    tip_link: str = ""
    xacro_args: str = ""

    def __str__(self) -> str:
        if self.urdf is not None:
            tail = (f":{self.tip_link}" if self.tip_link else "") + (
                f"?{self.xacro_args}" if self.xacro_args else ""
            )
            return f"{self.robot_id}={self.urdf}{tail}"
        tail = f":{','.join(f'{v:g}' for v in self.link_lengths)}" if self.link_lengths else ""
        return f"{self.robot_id}={self.arm}{tail}"


def _is_file_spec(rest: str) -> bool:
    path = rest.split("?", 1)[0]
    head, colon, _ = path.rpartition(":")
    candidate = head if colon and head.lower().endswith(URDF_SUFFIXES) else path
    return candidate.lower().endswith(URDF_SUFFIXES) or os.sep in candidate


def parse_urdf_robot(robot_id: str, rest: str, item: str) -> RobotSpec:
    """`PATH[:TIP][?XACRO_ARGS]` of a user's arm: the file read and checked (its key computed as
    sim_robot will: `services.kinematics.arms`), ValueError naming what is wrong."""
    from services.kinematics import arms
    from services.kinematics.urdf_files import parse_xacro_args, read_urdf_text

    path_tip, _, xacro_args = rest.partition("?")
    path, colon, tip = path_tip.rpartition(":")
    if not colon or not path.lower().endswith(URDF_SUFFIXES):
        path, tip = path_tip, ""
    xacro_args = xacro_args or os.environ.get("PINNBOT_SIM_XACRO_ARGS", "")
    file = Path(path).expanduser().resolve()
    # sim_robot inherits this environment: its camera mount, part of the key, is read as it reads
    # it (unset: derived from the tool's geometry, by the same function, from the same file).
    offset = os.environ.get("PINNBOT_SIM_CAMERA_OFFSET_M", "").strip()
    try:
        camera_offset_m = float(offset) if offset else None
    except ValueError:
        raise ValueError(
            f"robot {item!r}: PINNBOT_SIM_CAMERA_OFFSET_M {offset!r} is not a number (m)"
        ) from None
    try:
        text = read_urdf_text(file, parse_xacro_args(xacro_args) if xacro_args else None)
        model = arms.register_urdf(
            text, tip or None, base_dir=file.parent, camera_offset_m=camera_offset_m
        )
    except ValueError as exc:
        raise ValueError(f"robot {item!r}: {exc}") from None
    return RobotSpec(
        robot_id, model.key, urdf=str(file), tip_link=model.chain.tip, xacro_args=xacro_args
    )


def parse_robot(text: str) -> RobotSpec:
    """`ID=ARM[:L1,L2]` or `ID=PATH[:TIP_LINK]` → RobotSpec; ValueError naming what is wrong."""
    item = text.strip()
    robot_id, sep, rest = item.partition("=")
    if not sep:
        raise ValueError(
            f"robot {item!r}: expected ID=ARM[:L1,L2] or ID=PATH.urdf[:TIP_LINK], e.g. arm1=planar2r:0.3,0.25"
        )
    if not ROBOT_ID.match(robot_id):
        raise ValueError(f"robot {item!r}: id {robot_id!r} must be 1-64 of A-Z a-z 0-9 _ . -")
    if _is_file_spec(rest):
        return parse_urdf_robot(robot_id, rest, item)
    arm, colon, lengths = rest.partition(":")
    if arm not in ARMS:
        raise ValueError(
            f"robot {item!r}: unknown arm {arm!r}; known: {', '.join(ARMS)}, or a URDF file (ID=PATH.urdf[:TIP_LINK])"
        )
    if not colon:
        return RobotSpec(robot_id, arm)
    if arm != "planar2r":
        raise ValueError(f"robot {item!r}: link lengths are for planar2r only; {arm} is its URDF")
    try:
        values = tuple(float(v) for v in lengths.split(","))
    except ValueError:
        raise ValueError(
            f"robot {item!r}: link lengths {lengths!r} must be two numbers (m), e.g. 0.3,0.25"
        ) from None
    if len(values) != 2 or not all(math.isfinite(v) and 0.01 < v <= 10.0 for v in values):
        raise ValueError(
            f"robot {item!r}: link lengths {lengths!r} must be two lengths in (0.01, 10] m"
        )
    return RobotSpec(robot_id, arm, values)  # type: ignore[arg-type]


def parse_robots(items: Iterable[str]) -> list[RobotSpec]:
    """Each item one robot, or several separated by spaces (`ROBOTS="a=planar2r b=kuka_iiwa"`)."""
    robots = [parse_robot(word) for item in items for word in item.split()]
    seen: set[str] = set()
    for robot in robots:
        if robot.robot_id in seen:
            raise ValueError(f"robot {robot.robot_id!r} is given twice")
        seen.add(robot.robot_id)
    return robots


def robot_env(robot: RobotSpec) -> dict[str, str]:
    """The environment of one robot's sim_robot and perception."""
    env = {
        "PINNBOT_SIM_ROBOT_ID": robot.robot_id,
        "PINNBOT_PERCEPTION_ROBOT_ID": robot.robot_id,
        "PINNBOT_SIM_ARM": robot.arm,
        "PINNBOT_INSTANCE": robot.robot_id,
    }
    if robot.link_lengths is not None:
        env["PINNBOT_SIM_LINK_LENGTHS"] = json.dumps(list(robot.link_lengths))
    if robot.urdf is not None:
        env.update(
            PINNBOT_SIM_URDF=robot.urdf,
            PINNBOT_SIM_TIP_LINK=robot.tip_link,
            PINNBOT_SIM_XACRO_ARGS=robot.xacro_args,
        )
    return env


def robots_env(robots: list[RobotSpec]) -> dict[str, str]:
    """The environment of the shared services: every robot for the loop and the gateway; pinn's
    default robot (its first-start model when no description is there yet) is the first."""
    ids = ",".join(r.robot_id for r in robots)
    return {
        "PINNBOT_ORCHESTRATOR_ROBOTS": ids,
        "PINNBOT_GATEWAY_ROBOTS": ids,
        "PINNBOT_PINN_DEFAULT_ROBOT": robots[0].robot_id,
        "PINNBOT_PINN_ARM": robots[0].arm,
    }


def process_name(service: str, robot: str) -> str:
    return f"{service}.{robot}"
