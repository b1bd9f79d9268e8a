"""The models a pinn process serves: which model each robot's IK comes from, and the loaded solvers.

Pure bookkeeping over the registry (no Zenoh): the node asks `deployed(robot)` per IK request,
switches a robot to a model with `switch` once the model is loaded (so that the next answer comes
from it with no gap), and follows the deployments of other replicas with `adopt` / `follow_table`.
Loaded solvers are kept in a small LRU cache; the deployed ones are never evicted.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict

from services.pinn import family

log = logging.getLogger(__name__)

SOLVER_CACHE = 8
"""Models kept loaded: the deployed ones plus a few asked for by `model_id`."""
LOOKUP_INTERVAL_S = 1.0
"""A robot with no model deployed is looked up in the registry again at most this often, not per query."""


def solver_for(model: family.ArmModel) -> family.ArmSolver:
    """The solver that serves `model`, by its family (`kind`): planar `HybridSolver`, spatial
    `SpatialSolver`.

    Here, not a method of the model: a solver is built on its model, so the model's module would
    have to import the solver's, which imports it (an import circle). The families are imported on
    the first load, not with this module: they import torch, and importing the node does not."""
    if model.kind == family.PLANAR:
        from services.pinn.planar import HybridSolver

        return HybridSolver(model)
    if model.kind == family.SPATIAL:
        from services.pinn.spatial import SpatialSolver

        return SpatialSolver(model)
    raise ValueError(f"model kind {model.kind!r} unknown")


class ServedModels:
    def __init__(self, registry) -> None:
        self.registry = registry
        self._lock = threading.RLock()
        self._solvers: OrderedDict[str, object] = OrderedDict()
        self._deployed: dict[str, str] = {}
        self._looked_up: dict[str, float] = {}

    def deployed(self, robot: str) -> str | None:
        """The model serving `robot`'s IK, None while none is deployed."""
        with self._lock:
            if robot in self._deployed:
                return self._deployed[robot]
            now = time.monotonic()
            if now - self._looked_up.get(robot, -1e9) < LOOKUP_INTERVAL_S:
                return None
            self._looked_up[robot] = now
            self.load_deployed(robot)
            return self._deployed.get(robot)

    def serving(self) -> dict[str, str]:
        """robot → model, as served now."""
        with self._lock:
            return dict(self._deployed)

    def load_deployed(self, robot: str) -> None:
        """Serve what the registry's table says for `robot` (a model that cannot load is logged, not served)."""
        model_id = self.registry.deployed(robot)
        if model_id is None:
            return
        try:
            self.solver(model_id)
        except Exception as exc:  # noqa: BLE001 - a broken model on disk must not stop the service
            log.error("deployed model %s of %s cannot be loaded: %s", model_id, robot, exc)
            return
        with self._lock:
            self._deployed[robot] = model_id
        log.info("serving %s for %s", model_id, robot)

    def solver(self, model_id: str):
        """The loaded solver of `model_id` (KeyError/ValueError from the registry if it cannot be)."""
        with self._lock:
            solver = self._solvers.get(model_id)
            if solver is not None:
                self._solvers.move_to_end(model_id)
                return solver
        solver = solver_for(self.registry.load(model_id))
        with self._lock:
            self._solvers[model_id] = solver
            pinned = set(self._deployed.values())
            while len(self._solvers) > SOLVER_CACHE:
                victim = next((m for m in self._solvers if m not in pinned and m != model_id), None)
                if victim is None:
                    break
                del self._solvers[victim]
        return solver

    def switch(self, robot: str, model_id: str) -> None:
        """`robot`'s next IK answer comes from `model_id` (load it with `solver` first)."""
        with self._lock:
            self._deployed[robot] = model_id

    def adopt(self, robot: str, model_id: str) -> bool:
        """Serve `model_id` for `robot`, deployed by another replica (loaded before the switch);
        False when it was served already or cannot be loaded here (the old model stays)."""
        with self._lock:
            if self._deployed.get(robot) == model_id:
                return False
        try:
            self.solver(model_id)
        except Exception as exc:  # noqa: BLE001 - a model this replica cannot load: keep the old one
            log.error(
                "model %s deployed for %s by another replica cannot be loaded here: %s",
                model_id,
                robot,
                exc,
            )
            return False
        self.switch(robot, model_id)
        log.info("serving %s for %s (deployed by another replica)", model_id, robot)
        return True

    def follow_table(self) -> int:
        """Adopt every deployment of the shared table; how many changed what this process serves."""
        return sum(
            self.adopt(robot, model_id) for robot, model_id in self.registry.deployments().items()
        )
