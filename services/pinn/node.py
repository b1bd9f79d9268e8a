"""The pinn service on the bus: the IK queryables, the model registry and the training jobs.

- `PINN_IK` (the control loop's) and `PINN_IK_API` (everyone else's: the gateway's `POST /infer`):
  `IKRequest` → `IKResponse`, always a normal reply, answered by `services.pinn.node_ik` (which
  thread answers) through `services.pinn.ik_requests` (what the answer is). An unknown `model_id`
  answers `ok: false` naming it; before any model is deployed, `ok: false` "no model deployed". A
  planar model answers (x, y) `targets` / `relative_targets`, a spatial one `poses`
  (`services.pinn.spatial.pose_ik`); the other kind of target is refused naming the field.
- `pinn_models("list" | "deploy" | "plot")` and `pinn_jobs("submit" | "status" | "cancel" |
  "list")`: the registry and the training jobs (`services.pinn.node_verbs`; the jobs run one at a
  time in a worker process: `services.pinn.jobs`, `services.pinn.job_worker`), with `JobProgress`
  publications on `pinn_job_progress(job_id)`. Deploy is hot: the model is loaded before the switch, and the next
  IK answer comes from it.

Robots describe themselves (`keys.description`, asked by `services.pinn.fleet` at start and every
`fleet_poll_s`): a deploy of a model that does not fit the robot's description is refused (409
naming the difference, nothing changed), and every described robot that lacks a fitting model gets
one, a fitting model of the registry or a small one trained for its geometry. When the default
robot has not described itself at start, a small default model is trained and deployed for its arm
(`arm`, shared as `PINNBOT_ARM`) as before, so that the stack is ready with no manual step.

What it computes lives beside it, without Zenoh: `services.pinn.ik_requests` (one IK request to
its answer) and `services.pinn.serving` (which model serves each robot, the loaded solvers).

Replicas (several pinn processes on one shared data directory, each with its own `instance`):
every queryable above is declared on its shared key, `complete` (so that Zenoh's default query
target hands a query to one replica), and on the replica's own key (`keys.pinn_replica`), where
clients that choose their replica ask (`services.common.replicas`). The liveliness token is
declared last, once everything is served: a client that picks a replica by its token finds it
answering. A deploy lands in the shared table and is published (`keys.pinn_deployments`): every
other replica loads the model and serves it from then on; each fleet round also re-reads the table,
for a replica that missed a publication. Only the replica holding the bootstrap lease
(`services.pinn.lease`) trains and deploys for robots that lack a model. A training job runs on the
replica it was submitted to; the gateway asks every replica for its status.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Self

import zenoh

from services.common import keys
from services.common.codec import decode, encode
from services.common.messages import (
    DeploymentNotice,
    JobProgress,
    JobSubmit,
    LocatorNotice,
    ModelList,
    ObstacleSet,
    Planar2RSpec,
    RobotDescription,
    UrdfSpec,
)
from services.common.robots import know_arm, misfit
from services.common.runtime import ServiceRuntime
from services.kinematics import arms
from services.pinn import family
from services.pinn.cells import Cells
from services.pinn.config import PinnSettings
from services.pinn.fleet import DescriptionWatcher, FleetBootstrap, bootstrap_config
from services.pinn.ik_requests import BadRequest
from services.pinn.jobs import JobRunner
from services.pinn.lease import FileLease
from services.pinn.node_ik import IKQueries
from services.pinn.node_targets import TargetPublisher
from services.pinn.node_verbs import NodeVerbs
from services.pinn.serving import ServedModels

log = logging.getLogger(__name__)


def registry_root(data_dir: Path) -> Path:
    return Path(data_dir) / "models"


class PinnNode:
    """Use as a context manager inside the session's and the runtime's."""

    def __init__(
        self, session: zenoh.Session, runtime: ServiceRuntime, settings: PinnSettings
    ) -> None:
        # torch only here, in the pinn service.
        import torch

        from services.pinn.registry import Registry

        torch.set_num_threads(settings.inference_threads)
        self.session = session
        self.runtime = runtime
        self.settings = settings
        self.instance = runtime.instance
        self.registry = Registry(registry_root(settings.data_dir))
        self.lease = FileLease(Path(settings.data_dir) / "bootstrap.lock")
        self._arms_known: dict[str, RobotDescription] = {}
        """Per robot, the description whose arm `_know_arms` made known last."""
        self._compute_ik = None
        """`/compute_ik` served here (`_host_compute_ik`); False: asked for, but not possible."""
        self.served = ServedModels(self.registry)
        self._queryables: list[zenoh.Queryable] = []
        self.cells = Cells(
            describe=lambda robot: self.descriptions.get(robot),
            path_clearance_m=settings.path_clearance_m,
        )
        self.targets = TargetPublisher(session, runtime)
        self.ik = IKQueries(
            self.served,
            runtime,
            self.instance,
            self.cells,
            settings.inline_api_bytes,
            targets=self.targets,
            rehearse_max_solve_ms=settings.rehearse_max_solve_ms
            if settings.rehearse_loop
            else None,
        )
        self._detection_sub: zenoh.Subscriber | None = None
        self._obstacle_sub: zenoh.Subscriber | None = None
        self._sync_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="deploy-sync")
        self._deployment_sub: zenoh.Subscriber | None = None
        self.jobs = JobRunner(
            registry_root(settings.data_dir),
            publish=self._publish_progress,
            on_trained=self._on_trained,
            threads=settings.train_threads,
            nice=settings.train_nice,
            cancel_grace_s=settings.cancel_grace_s,
            max_jobs_kept=settings.max_jobs_kept,
        )
        self.verbs = NodeVerbs(
            self.registry,
            self.jobs,
            runtime,
            deploy=self.deploy,
            model_list=self.model_list,
            cancel_grace_s=settings.cancel_grace_s,
        )
        self.bootstrap_job: str | None = None
        self.fleet = FleetBootstrap(self)
        self.descriptions = DescriptionWatcher(
            session,
            self._fleet_round,
            interval_s=settings.fleet_poll_s,
            drops=runtime.drops,
        )

    # ------------------------------------------------------------ lifecycle

    def __enter__(self) -> Self:
        for robot in sorted({self.settings.default_robot, *self.registry.deployments()}):
            self.served.load_deployed(robot)
        self.jobs.__enter__()
        self._deployment_sub = self.session.declare_subscriber(
            keys.pinn_deployments("*"), self._on_deployment_notice
        )
        # Each cell's obstacles: every change as published, and at start the sets already there.
        self._obstacle_sub = self.session.declare_subscriber(
            keys.obstacles("*"), lambda sample: self._on_obstacles(sample.payload)
        )
        self.session.get(
            keys.scene("*", "obstacles"),
            lambda reply: reply.ok is not None and self._on_obstacles(reply.ok.payload),
        )
        if self.ik.warmer is not None:
            # The loop's IK query follows each detection: rehearsed on the thread that brings it.
            warmer = self.ik.warmer
            self._detection_sub = self.session.declare_subscriber(
                keys.detections("*"),
                zenoh.handlers.Callback(
                    lambda sample: warmer.cue(keys.robot_of(str(sample.key_expr)) or ""),
                    indirect=False,
                ),
            )
        routes = {
            # Answered on the Zenoh thread that received the query (`indirect=False`).
            keys.PINN_IK: lambda: zenoh.handlers.Callback(self.ik.on_loop, indirect=False),
            keys.PINN_IK_API: lambda: zenoh.handlers.Callback(self.ik.on_api, indirect=False),
            **self.verbs.routes(),
        }
        for key, handler in routes.items():
            for served_key in (key, keys.pinn_replica(self.instance, key)):
                callback = handler() if key in (keys.PINN_IK, keys.PINN_IK_API) else handler
                self._queryables.append(
                    self.session.declare_queryable(served_key, callback, complete=True)
                )
        known = self.descriptions.poll()
        self._know_arms(known)
        self._host_compute_ik()
        if self.settings.bootstrap and self.lease.try_acquire():
            self.fleet.round(known)
            # A user's arm is known from its description only: the fleet round trains for it once
            # that comes (its URDF is in it), not blind from the settings.
            start_blind = not arms.URDF_KEY.match(self.settings.arm)
            if (
                start_blind
                and self.settings.default_robot not in known
                and not self._serves_its_arm(self.settings.default_robot)
            ):
                self._bootstrap()
        self.descriptions.start()
        self.runtime.announce()  # last: whoever picks this replica by its token finds it serving
        return self

    def _on_obstacles(self, payload) -> None:
        """A robot's obstacle set (a Zenoh callback): kept for its collision checks, and its
        arm's collision model built ahead (seconds, once per arm) when it holds any."""
        obstacles = decode(ObstacleSet, payload, "obstacles", self.runtime.drops)
        if obstacles is None:
            return
        self.cells.update(obstacles)
        description = self.descriptions.get(obstacles.robot)
        if obstacles.obstacles and description is not None and arms.is_spatial(description.arm):
            self.cells.prepare(description.arm)

    def _know_arms(self, known) -> None:
        """Make each described URDF arm known in this process (`know_arm`): a robot's collision
        geometry (`avoid_collisions`, `Cells.arm_for`) is its description's arm. A description
        that does not add up is dropped and counted. One already made known is not checked
        again: the watcher keeps a description's object until it changes, and checking it hashes
        its URDF, every round (2 s) for every robot."""
        for robot, description in known.items():
            if self._arms_known.get(robot) is description:
                continue
            try:
                know_arm(description)
            except ValueError as exc:
                self.runtime.drops.drop("description", f"robot {robot}: {exc}")
            else:
                self._arms_known[robot] = description

    def _host_compute_ik(self) -> None:
        """With `ros2_compute_ik_host` `pinn`: serve `/compute_ik` from this process once it
        holds the bootstrap lease (one replica answers: a ROS client takes every reply), so a
        replica taking the lease over from a dead one takes the service over too."""
        if (
            self.settings.ros2_compute_ik_host != "pinn"
            or self._compute_ik is not None
            or not self.lease.try_acquire()
        ):
            return
        from services.pinn.ros_compute_ik import PinnComputeIK
        from services.ros2_bridge.config import Ros2BridgeSettings

        try:
            ros = Ros2BridgeSettings()  # the bridge's ROS names, from the same environment
        except ValueError as exc:
            log.error("/compute_ik not hosted: the ROS 2 bridge's settings are invalid: %s", exc)
            self._compute_ik = False
            return
        if not ros.compute_ik:
            self._compute_ik = False
            return
        self._compute_ik = PinnComputeIK(
            ros, self.session, self.runtime, self.ik.answer_request, self.descriptions.get
        ).start()

    def _fleet_round(self, known) -> None:
        """Each round of descriptions (the watcher's thread): make their arms known, follow the
        shared deployment table, and, on the replica holding the bootstrap lease, give every
        robot a fitting model."""
        self._know_arms(known)
        self._host_compute_ik()
        self._sync_deployments()
        if self.settings.bootstrap and self.lease.try_acquire():
            self.fleet.round(known)

    def _serves_its_arm(self, robot: str) -> bool:
        """A model is deployed for `robot` and it is for the configured arm (a data dir kept
        from a run with another `PINNBOT_ARM` holds a model the loop could not use)."""
        model_id = self.deployed(robot)
        if model_id is None:
            return False
        try:
            spec = self.registry.info(model_id).robot
        except (KeyError, ValueError):
            return False
        arm = family.arm_of_spec(spec)
        if arm != self.settings.arm:
            log.warning(
                "the model deployed for %s (%s) is for %s, not %s: training one for %s",
                robot,
                model_id,
                arm,
                self.settings.arm,
                self.settings.arm,
            )
            return False
        return True

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for q in self._queryables:
            with contextlib.suppress(Exception):  # the session may already be closing
                q.undeclare()
        self._queryables.clear()
        for sub in (self._deployment_sub, self._obstacle_sub, self._detection_sub):
            if sub is not None:
                with contextlib.suppress(Exception):  # the session may already be closing
                    sub.undeclare()
        self._deployment_sub = self._obstacle_sub = self._detection_sub = None
        self.descriptions.stop()
        if self._compute_ik:
            self._compute_ik.close()
        self.ik.close()
        self.targets.close()
        self._sync_pool.shutdown(wait=True, cancel_futures=True)
        self.jobs.close()
        self.lease.release()

    # ------------------------------------------------------------ models

    def deployed(self, robot: str) -> str | None:
        return self.served.deployed(robot)

    def deploy(self, robot_id: str, model_id: str) -> None:
        """Check the fit, load, then switch: IK answers move to `model_id` with no gap."""
        description = self.descriptions.get(robot_id)
        if description is not None:
            try:
                why = misfit(self.registry.info(model_id).robot, description)
            except (KeyError, FileNotFoundError) as exc:
                raise BadRequest(f"unknown model_id {model_id!r}", "model_id", 404) from exc
            except ValueError as exc:
                raise BadRequest(
                    f"model {model_id!r} cannot be loaded: {exc}", "model_id", 422
                ) from exc
            if why is not None:
                self.runtime.count("deploys_refused")
                raise BadRequest(
                    f"model {model_id} does not fit robot {robot_id}: {why}", "model_id", 409
                )
        try:
            self.served.solver(model_id)
        except (KeyError, FileNotFoundError) as exc:
            raise BadRequest(f"unknown model_id {model_id!r}", "model_id", 404) from exc
        except ValueError as exc:
            raise BadRequest(
                f"model {model_id!r} cannot be loaded: {exc}", "model_id", 422
            ) from exc
        self.registry.deploy(robot_id, model_id)
        self.served.switch(robot_id, model_id)
        self.runtime.count("deploys")
        log.info("deployed %s for %s", model_id, robot_id)
        # Final, so never dropped under congestion: a replica that misses it serves the old model
        # until its next fleet round re-reads the table.
        notice = DeploymentNotice(robot_id=robot_id, model_id=model_id, replica=self.instance)
        self.session.put(
            keys.pinn_deployments(robot_id),
            encode(notice),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    # ------------------------------------------------------------ the other replicas' deployments

    def _on_deployment_notice(self, sample: zenoh.Sample) -> None:
        notice = decode(DeploymentNotice, sample.payload, "deployments", self.runtime.drops)
        if notice is None or notice.replica == self.instance:
            return
        try:  # loading takes milliseconds: not on the Zenoh thread
            self._sync_pool.submit(self._adopt, notice.robot_id, notice.model_id)
        except RuntimeError:  # the pool is shut down: the node is stopping
            pass

    def _adopt(self, robot: str, model_id: str) -> None:
        if self.served.adopt(robot, model_id):
            self.runtime.count("deploys_followed")

    def _sync_deployments(self) -> None:
        followed = self.served.follow_table()
        if followed:
            self.runtime.count("deploys_followed", followed)

    def model_list(self) -> ModelList:
        infos = self.registry.list()
        # The table on disk, with what this node serves on top (the same, unless a deploy failed
        # halfway or another process changed the table).
        deployed = {**self.registry.deployments(), **self.served.serving()}
        serving = set(deployed.values())
        models = [info.model_copy(update={"deployed": info.model_id in serving}) for info in infos]
        return ModelList(models=models, deployed=deployed)

    def _on_trained(self, submit: JobSubmit, model_id: str) -> None:
        if submit.locator is not None:
            # The worker made it current (`<data_dir>/locators/current.json`): tell perception.
            if submit.deploy:
                notice = LocatorNotice(locator_id=model_id, job_id=submit.job_id)
                self.session.put(
                    keys.PERCEPTION_LOCATORS,
                    encode(notice),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                self.runtime.count("locators_deployed")
            return
        if submit.deploy:
            self.deploy(submit.robot_id, model_id)

    def job_active(self, job_id: str) -> bool:
        """Not seen ended (a job being submitted is not known to the runner yet)."""
        try:
            return self.jobs.status(job_id).status in ("queued", "running")
        except KeyError:
            return True

    def train(self, robot: str, spec) -> str:
        """Train and deploy the default model for `robot` of `spec` (the fleet bootstrap's)."""
        return self._bootstrap(robot, spec)

    def _bootstrap(self, robot: str | None = None, spec=None) -> str:
        s = self.settings
        robot = robot or s.default_robot
        if spec is None:
            spec = (
                Planar2RSpec() if family.arm_kind(s.arm) == family.PLANAR else UrdfSpec(name=s.arm)
            )
        job_id = f"bootstrap-{robot}-{time.time_ns() // 1_000_000}"
        config = bootstrap_config(
            spec, s.bootstrap_n_train, s.bootstrap_epochs, s.bootstrap_spatial_s
        )
        # Not niced: until it is done there is no loop to keep real-time. L-BFGS polish: the
        # quickest here, and the hybrid solver refines the network's answers anyway.
        self.fleet.track(
            job_id, robot, spec
        )  # before the submit: a round on the watcher's thread must see it
        try:
            self.jobs.submit(
                JobSubmit(job_id=job_id, robot_id=robot, config=config, deploy=True),
                nice=0,
                polish=self.settings.bootstrap_polish,
            )
        except Exception:
            self.fleet.untrack(job_id)
            raise
        self.bootstrap_job = job_id
        log.info("no model deployed for %s: training the default one (job %s)", robot, job_id)
        return job_id

    def _publish_progress(self, progress: JobProgress) -> None:
        final = progress.status in ("succeeded", "failed", "cancelled")
        # Intermediate progress may be dropped under congestion (the next one supersedes it); the
        # final publication may not, or a subscriber would wait for an end that never comes.
        congestion = zenoh.CongestionControl.BLOCK if final else zenoh.CongestionControl.DROP
        self.session.put(
            keys.pinn_job_progress(progress.job_id), encode(progress), congestion_control=congestion
        )
        if final:
            self.runtime.count(f"jobs_{progress.status}")
            log.info(
                "job %s %s%s",
                progress.job_id,
                progress.status,
                f": {progress.error}" if progress.error else "",
            )


def run(settings: PinnSettings, stop: threading.Event) -> int:
    from services.common.bus import session_unless_stopped

    with session_unless_stopped(settings, stop) as session:
        if session is None:
            return 0
        with (
            ServiceRuntime(session, "pinn", settings.instance, announce=False) as runtime,
            PinnNode(session, runtime, settings),
        ):
            runtime.freeze_startup_heap()
            stop.wait()
    return 0


def main() -> int:
    from services.common.heap import freeze_when_started
    from services.common.priority import realtime
    from services.common.runtime import configure_logging, load_settings, stop_event_on_signals
    from services.common.stall import StallWatch

    settings = load_settings(PinnSettings, "pinn")
    configure_logging(settings.log_level)
    freeze_when_started()  # the node freezes its start-up heap once set up (services.common.heap)
    realtime(
        settings.realtime_priority
    )  # the loop's IK; the API and batch threads go back to normal
    stop = stop_event_on_signals()
    with StallWatch(settings.stall_restart_s, stop, name="pinn"):
        return run(settings, stop)
