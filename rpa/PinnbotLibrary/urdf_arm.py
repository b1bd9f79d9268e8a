"""Keywords: the paper's automation for any arm from its URDF: train for it, check the model on the
arm's own held-out poses, and place objects within the arm's reach.

The arm's kinematics (its chain, forward kinematics) come from the project's own URDF reader
(`services.kinematics.urdf_arm`), imported when a keyword needs it: the pipeline runs from the
repository root (`make demo`, `robot ... rpa/pipeline.robot`), so `services` is importable.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from robot.api import logger
from robot.api.deco import keyword

from .context import Component


def _chain(urdf_text: str, tip: str | None):
    from services.kinematics.urdf_arm import parse_urdf_arm

    return parse_urdf_arm(urdf_text, tip or None).chain


class UrdfArmKeywords(Component):
    @keyword("Start Urdf Training")
    def start_urdf_training(
        self,
        urdf: str,
        tip: str = "",
        robot_id: str = "arm0",
        steps: int = 5000,
        hidden: int = 256,
        layers: int = 3,
        heads: int = 8,
        time_budget_s: float | None = None,
        seed: int = 0,
        deploy: bool = False,
    ) -> str:
        """Submits a training job for the arm of the URDF file ``urdf`` (`POST /train` with its
        text, tip link ``tip``: default the chain's single leaf); returns its job id.

        Six joints or more: full poses; fewer: positions. ``steps``, ``hidden``, ``layers``,
        ``heads`` and ``time_budget_s`` (seconds; empty: no budget) shape the spatial PINN."""
        path = Path(urdf)
        text = path.read_text()
        chain = _chain(text, tip)
        spatial: dict[str, Any] = {
            "steps": int(steps),
            "hidden": int(hidden),
            "layers": int(layers),
            "heads": int(heads),
        }
        if time_budget_s not in (None, ""):
            spatial["time_budget_s"] = float(time_budget_s)
        robot = {
            "kind": "urdf",
            "urdf": text,
            "name": path.name.split(".")[0] or "arm",
            "tip_link": chain.tip,
            "position_only": chain.dof < 6,
        }
        with self._gateway.errors():
            job = self._api.train(
                robot_id=robot_id, deploy=bool(deploy), robot=robot, spatial=spatial, seed=int(seed)
            )
        job_id = job.job_id
        self._run.training = {
            "robot_id": robot_id,
            "robot": {**robot, "urdf": f"<{len(text)} characters of {path.name}>"},
            "spatial": spatial,
            "seed": int(seed),
            "deploy": bool(deploy),
        }
        self._run.job = job.body
        logger.info(
            f"training job {job_id} for {path.name} ({chain.dof} joints, {chain.root} → {chain.tip}): "
            f"{json.dumps(spatial)}"
        )
        return job_id

    @keyword("Model Should Solve Held Out Poses")
    def model_should_solve_held_out_poses(
        self,
        urdf: str,
        tip: str = "",
        count: int = 200,
        minimum: float = 0.99,
        seed: int = 7,
        model_id: str | None = None,
        robot_id: str = "arm0",
    ) -> float:
        """Asks the trained model (``model_id``, default this run's) for ``count`` poses of the
        arm's own that training never saw (forward kinematics of random joints within its limits,
        `POST /infer` with ``poses``) and checks that at least ``minimum`` of them are solved:
        reachable, within 1e-5 m (and rad, for a full-pose arm). Returns the solved share."""
        model_id = model_id or (self._run.job or {}).get("model_id")
        if not model_id:
            raise AssertionError(
                "no model: run `Wait Until Training Finishes` first or give model_id"
            )
        chain = _chain(Path(urdf).read_text(), tip)
        rng = np.random.default_rng(int(seed))
        poses = chain.fk(rng.uniform(chain.lower, chain.upper, (int(count), chain.dof)))
        rows = np.array([_pose(p, chain.dof < 6) for p in poses])
        with self._gateway.errors():  # the client checks that every pose has its answer
            answer = self._api.infer(rows, robot_id=robot_id, model_id=model_id)
        reachable, error = answer.reachable, answer.position_error_m
        solved = float(np.mean(reachable & (error <= 1e-5)))
        self._run.held_out = {
            "count": len(poses),
            "solved": solved,
            "position_error_median_m": float(np.median(error)),
        }
        logger.info(
            f"model {model_id}: {solved:.1%} of {len(poses)} held-out poses solved "
            f"(position error median {np.median(error):.2e} m)"
        )
        if solved < float(minimum):
            raise AssertionError(
                f"model {model_id} solved {solved:.1%} of the held-out poses, below {float(minimum):.1%}"
            )
        return solved

    @keyword("Positions Within Reach")
    def positions_within_reach(
        self, count: int, robot_id: str = "arm0", spread: float = 0.1
    ) -> list:
        """``count`` table positions [x, y] within the arm's reach (its description's
        ``object_reach_m``): on the circle through the camera's current position about the base
        (its radius clipped into the reach), from there along ``spread`` (m) of the arc, so that
        the loop's camera sees each next one."""
        description = self._description(robot_id)
        reach = description.get("object_reach_m") or []
        if len(reach) != 2:
            raise AssertionError(f"robot {robot_id} describes no object reach: not a spatial arm?")
        with self._gateway.errors():
            state = self._api.robot_state(robot_id)
        x, y = (float(v) for v in state["end_effector"][:2])
        near, far = (float(v) for v in reach)
        radius = min(max(math.hypot(x, y), near + 0.01), far - 0.01)
        heading = math.atan2(y, x)
        step = float(spread) / max(int(count) - 1, 1) / radius
        positions = [
            [
                round(radius * math.cos(heading + k * step), 5),
                round(radius * math.sin(heading + k * step), 5),
            ]
            for k in range(int(count))
        ]
        logger.info(f"robot {robot_id}: reach [{near:.3f}, {far:.3f}] m; positions {positions}")
        return positions

    def _description(self, robot_id: str) -> dict:
        with self._gateway.errors():
            robot = self._api.robot(robot_id)
        if not robot.description:
            raise AssertionError(f"robot {robot_id} has not described itself")
        return robot.description


def _pose(tip: np.ndarray, position_only: bool) -> list[float]:
    """The tool's (x, y, z), and (x, y, z, w) of its orientation for a full-pose arm."""
    from services.kinematics.rotations import matrix_quaternion

    position = [float(v) for v in tip[:3, 3]]
    return position if position_only else [*position, *matrix_quaternion(tip[:3, :3])]
