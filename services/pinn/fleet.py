"""pinn's view of the fleet: the robots' descriptions and which model each one needs.

`plan(...)` is the bootstrap policy, pure: for every described robot whose deployed model does not
fit it (`services.common.robots.misfit`), deploy a fitting model the registry already holds (the
newest), else train one for the robot's own geometry (`fitting_spec`), one training per geometry at
a time (robots of the same geometry then share its model). A robot no trainable model can fit
(planar joint limits narrower than the full circle a planar model answers over) is reported, not
trained for in a loop.

`DescriptionWatcher` keeps the descriptions: it asks `keys.description("*")` of every sim_robot at
start and then every `interval_s` on a thread of its own (sim_robots come and go), and hands each
round to a callback. A robot that stops answering keeps its last description: a sim_robot that
restarts is the same robot, and its model must still fit it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import zenoh

from services.common import keys
from services.common.codec import DropCounter, decode
from services.common.messages import (
    ModelInfo,
    Planar2RSpec,
    RobotDescription,
    SpatialTraining,
    TrainConfig,
    UrdfSpec,
    WorkspaceDataset,
)
from services.common.robots import fitting_spec, misfit

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Deploy:
    robot: str
    model_id: str


@dataclass(frozen=True)
class Train:
    robot: str
    spec: Planar2RSpec | UrdfSpec


@dataclass(frozen=True)
class Unfit:
    robot: str
    reason: str


def plan(
    descriptions: Mapping[str, RobotDescription],
    deployed: Mapping[str, str],
    models: Sequence[ModelInfo],
    training: Mapping[str, Planar2RSpec | UrdfSpec],
) -> list[Deploy | Train | Unfit]:
    """What to do for each described robot that lacks a fitting deployed model.

    `models`: the registry's, newest first; `training`: robot → spec of the bootstrap trainings
    still queued or running."""
    by_id = {m.model_id: m for m in models}
    in_flight = list(training.values())
    actions: list[Deploy | Train | Unfit] = []
    for robot in sorted(descriptions):
        d = descriptions[robot]
        current = by_id.get(deployed.get(robot, ""))
        if current is not None and misfit(current.robot, d) is None:
            continue
        fitting = next((m for m in models if misfit(m.robot, d) is None), None)
        if fitting is not None:
            actions.append(Deploy(robot, fitting.model_id))
            continue
        spec = fitting_spec(d)
        why = misfit(spec, d)
        if why is not None:
            actions.append(Unfit(robot, why))
            continue
        if robot in training or spec in in_flight:
            continue  # its model (or one of the same geometry) is on its way
        in_flight.append(spec)
        actions.append(Train(robot, spec))
    return actions


def bootstrap_config(
    spec: Planar2RSpec | UrdfSpec, n_train: int, epochs: int, spatial_s: float
) -> TrainConfig:
    """The small default model for `spec`: a planar one for the robot's own link lengths."""
    if spec.kind == "planar2r":
        return TrainConfig(
            robot=spec, dataset=WorkspaceDataset(n_train=n_train, n_eval=500), epochs=epochs
        )
    # A spatial network trained for a short time is a rough seed; the DLS refinement (and, in the
    # loop, the current pose as the first seed) makes the answers exact. A small one: its seeds
    # cost less than the refinement iterations they save. Per pose against the refinement from
    # the mid-limit pose (same run, 60 s budget, 3,000 poses): 256×3 with 8 heads ×1.15–1.28 at
    # the median on the six-axis arm, xArm6, Panda and five-axis arm; 64×2 with 4 heads
    # ×0.56–0.76 (p99 ×0.45–0.58), 32×2 ×0.73–0.91. Eight heads, since the compiled solve
    # computes a head's joints only when it tries it: at the median +0.01 on that ratio, at the
    # p99 the Panda's ×0.74 → ×0.34 and the six-axis arm's ×0.48 → ×0.34 (4,000 poses), because
    # fewer poses are left to the library's lookup (~0.1 ms) when every head has missed.
    return TrainConfig(
        robot=spec, spatial=SpatialTraining(time_budget_s=spatial_s, hidden=64, layers=2, heads=8)
    )


def query_descriptions(
    session: zenoh.Session, timeout_s: float, drops: DropCounter | None = None
) -> dict[str, RobotDescription]:
    """robot → description of every sim_robot that answers within `timeout_s`."""
    out: dict[str, RobotDescription] = {}
    # Each sim_robot replies on its own key: without consolidation NONE the replies would merge.
    replies = session.get(
        keys.description("*"),
        timeout=timeout_s,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    for reply in replies:
        if reply.ok is None:
            continue
        d = decode(RobotDescription, reply.ok.payload, "description", drops or DropCounter())
        if d is not None:
            out[d.robot] = d
    return out


class DescriptionWatcher:
    """The last description of every robot heard from; `on_round(descriptions)` after each ask."""

    def __init__(
        self,
        session: zenoh.Session,
        on_round: Callable[[dict[str, RobotDescription]], None],
        interval_s: float = 2.0,
        timeout_s: float = 1.0,
        drops: DropCounter | None = None,
    ) -> None:
        self.session = session
        self.on_round = on_round
        self.interval_s = interval_s
        self.timeout_s = timeout_s
        self.drops = drops
        self._lock = threading.Lock()
        self._known: dict[str, RobotDescription] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def get(self, robot: str) -> RobotDescription | None:
        with self._lock:
            return self._known.get(robot)

    def all(self) -> dict[str, RobotDescription]:
        with self._lock:
            return dict(self._known)

    def poll(self) -> dict[str, RobotDescription]:
        """Ask once; every robot known so far, with this round's answers on top."""
        try:
            heard = query_descriptions(self.session, self.timeout_s, self.drops)
        except Exception as exc:  # noqa: BLE001 - a closing session: keep what is known
            log.debug("description query failed: %s", exc)
            heard = {}
        with self._lock:
            for robot, d in heard.items():
                if self._known.get(robot) != d:
                    log.info(
                        "robot %s: %s%s",
                        robot,
                        d.arm,
                        f" {d.link_lengths}" if d.link_lengths else "",
                    )
                self._known[robot] = d
            return dict(self._known)

    def start(self) -> DescriptionWatcher:
        self._thread = threading.Thread(target=self._run, name="pinn-descriptions", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.timeout_s + 5.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            known = self.poll()
            try:
                self.on_round(known)
            except Exception:  # keep watching whatever one round did
                log.exception("fleet round failed")


class FleetBootstrap:
    """Runs `plan` on each round of descriptions with the node's registry and jobs.

    `node` gives `model_list()`, `deploy(robot, model_id)`, `train(robot, spec) -> job_id` (which
    calls `track`) and `job_active(job_id)`; the node's own locks make these safe from the
    watcher's thread."""

    def __init__(self, node) -> None:
        self.node = node
        self._lock = threading.Lock()
        self._training: dict[str, tuple[str, Planar2RSpec | UrdfSpec]] = {}
        """job id → (robot, spec) of the bootstrap trainings submitted and not yet seen ended."""
        self._reported: dict[str, str] = {}

    def track(self, job_id: str, robot: str, spec: Planar2RSpec | UrdfSpec) -> None:
        """A bootstrap training submitted for `robot` (by a round, or by the node's first start)."""
        with self._lock:
            self._training[job_id] = (robot, spec)

    def untrack(self, job_id: str) -> None:
        with self._lock:
            self._training.pop(job_id, None)

    def training(self) -> dict[str, Planar2RSpec | UrdfSpec]:
        with self._lock:
            for job_id in [j for j in self._training if not self.node.job_active(j)]:
                del self._training[job_id]
            return {robot: spec for robot, spec in self._training.values()}

    def round(self, descriptions: Mapping[str, RobotDescription]) -> list[Deploy | Train | Unfit]:
        listing = self.node.model_list()
        actions = plan(descriptions, listing.deployed, listing.models, self.training())
        for action in actions:
            try:
                self._act(action)
            except Exception as exc:  # noqa: BLE001 - the next round tries again
                log.warning("fleet bootstrap %s failed: %s", action, exc)
        return actions

    def _act(self, action: Deploy | Train | Unfit) -> None:
        if isinstance(action, Deploy):
            log.info("robot %s: deploying %s, which fits it", action.robot, action.model_id)
            self.node.deploy(action.robot, action.model_id)
        elif isinstance(action, Train):
            job_id = self.node.train(action.robot, action.spec)
            log.info(
                "robot %s lacks a fitting model: training one for %s (job %s)",
                action.robot,
                action.spec,
                job_id,
            )
        elif self._reported.get(action.robot) != action.reason:
            self._reported[action.robot] = action.reason
            log.warning(
                "robot %s: no model pinn trains can fit it: %s", action.robot, action.reason
            )
