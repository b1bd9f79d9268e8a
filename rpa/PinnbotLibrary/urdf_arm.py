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
from urllib.parse import quote

import numpy as np
from robot.api import logger
from robot.api.deco import keyword

from .client import GatewayError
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
        body = {
            "robot_id": robot_id,
            "robot": {
                "kind": "urdf",
                "urdf": text,
                "name": path.name.split(".")[0] or "arm",
                "tip_link": chain.tip,
                "position_only": chain.dof < 6,
            },
            "spatial": spatial,
            "seed": int(seed),
            "deploy": bool(deploy),
        }
        job = self._gateway.request("POST", "/train", json_body=body, expect=(201, 202)).json()
        job_id = job.get("job_id")
        if not job_id:
            raise GatewayError(f"POST /train answered without a job_id: {job}")
        self._run.training = {
            **body,
            "robot": {**body["robot"], "urdf": f"<{len(text)} characters of {path.name}>"},
        }
        self._run.job = job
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
        position_only = chain.dof < 6
        body = {
            "robot_id": robot_id,
            "model_id": model_id,
            "poses": [_pose(p, position_only) for p in poses],
        }
        answer = self._gateway.request("POST", "/infer", json_body=body, expect=(200,)).json()
        reachable = np.asarray(answer.get("reachable") or [], dtype=bool)
        error = np.asarray(answer.get("position_error_m") or [], dtype=float)
        if reachable.size != len(poses):
            raise AssertionError(
                f"POST /infer answered {reachable.size} results for {len(poses)} poses"
            )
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
        state = self._gateway.get_json(f"/robots/{quote(robot_id, safe='')}/state")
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
        robot = self._gateway.get_json(f"/robots/{quote(robot_id, safe='')}")
        if not robot.get("description"):
            raise AssertionError(f"robot {robot_id} has not described itself")
        return robot["description"]


def _pose(tip: np.ndarray, position_only: bool) -> dict:
    from services.kinematics.rotations import matrix_quaternion

    pose: dict[str, Any] = {"position": [float(v) for v in tip[:3, 3]]}
    if not position_only:
        pose["orientation"] = matrix_quaternion(tip[:3, :3])
    return pose
