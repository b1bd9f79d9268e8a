"""The sim_robot node: wires Zenoh keys to the world `settings.arm` names (`world_for`).

    joint_targets(robot)  → the controller's target (malformed, wrong-length or non-finite ones are
                            dropped and counted; a target for another robot is ignored, and one
                            from an older camera image than the last taken is counted
                            `joint_targets_out_of_date` and not taken; so is one from an image
                            taken before the last target not from the camera arrived, counted
                            `joint_targets_superseded`)
    joint_states(robot)   ← JointState at `joint_state_rate_hz`
    camera_image(robot)   ← raw rgb8 bytes + ImageHeader attachment at `camera_rate_hz`
    scene(robot, place|list|state|remove|appearance)  queryables on the scene's ground truth (and light)
    description(robot)    → its `RobotDescription` (arm, geometry, joint limits, camera)
    scene_events(robot)   ← `SceneEvent` when an object is placed or removed
    scene(robot, obstacle_add|obstacle_remove|obstacles)  the cell's obstacles (solid bodies)
    obstacles(robot)      ← the `ObstacleSet` at start and on every change

The simulation runs in the calling thread, paced to the wall clock when `realtime` (sim time then
tracks wall time, which the watchdog and the publication rates are counted in). Zenoh callbacks
only hand a target over or take the world's lock for a scene query.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time

import zenoh
from pydantic import ValidationError

from services.common import keys
from services.common.codec import decode, encode, error_field, to_bytes, validation_summary
from services.common.messages import (
    JointTarget,
    Obstacle,
    PlaceObjectRequest,
    RemoveObjectRequest,
    RemoveObstacleRequest,
    SceneAppearance,
    SceneEvent,
)
from services.common.runtime import ServiceRuntime
from services.sim_robot.config import SimRobotSettings
from services.sim_robot.description import describe
from services.sim_robot.spatial_world import world_for
from services.sim_robot.world import SceneError, TableWorld

log = logging.getLogger(__name__)

SERVICE = "sim_robot"
MAX_LAG_S = 0.25
"""A loop further behind the wall clock than this (a stalled machine) skips ahead instead of
running the backlog at full speed."""
SCENE_VERBS = (
    "place",
    "list",
    "state",
    "remove",
    "appearance",
    "obstacle_add",
    "obstacle_remove",
    "obstacles",
)


class SimRobotNode:
    def __init__(
        self,
        settings: SimRobotSettings,
        session: zenoh.Session,
        world: TableWorld,
        runtime: ServiceRuntime,
    ) -> None:
        self.settings = settings
        self.session = session
        self.world = world
        self.runtime = runtime
        self.robot = settings.robot_id
        self.lock = threading.Lock()
        """Guards the world: the loop steps it, scene queries change it."""
        self._pending_target: list[float] | None = None
        self._pending_lock = threading.Lock()
        self._last_image_stamp = float("-inf")
        """The image stamp of the last loop target taken: the loop's targets may come from more
        than one process (pinn replicas publish them, `IKRequest.publish_target`), and one from an
        older image than the last taken is out of date."""
        self._last_command_at = float("-inf")
        """time.time() (this process's clock, as the images' stamps) when the last target not from
        the camera arrived (image_stamp 0: a ROS trajectory's, a tool's). A loop target decided
        from an image taken before it is superseded: it was on its way when a trajectory began
        and the loop had not yet seen the trajectory's hold."""

    # ------------------------------------------------------------ callbacks (Zenoh threads)

    def on_joint_target(self, sample: zenoh.Sample) -> None:
        received = time.time()
        target = decode(JointTarget, sample.payload, "joint_targets", self.runtime.drops)
        if target is None:
            return
        if target.robot != self.robot:
            self.runtime.count("joint_targets_other_robot")
            return
        if len(target.position) != self.world.dof:
            reason = f"position: expected {self.world.dof} joint values, got {len(target.position)}"
            self.runtime.drops.drop("joint_targets", reason)
            return
        with self._pending_lock:
            if 0 < target.image_stamp < self._last_image_stamp:
                self.runtime.count("joint_targets_out_of_date")
                return
            if 0 < target.image_stamp < self._last_command_at:
                self.runtime.count("joint_targets_superseded")
                return
            if target.image_stamp > 0:
                self._last_image_stamp = target.image_stamp
            else:
                self._last_command_at = received
            self._pending_target = list(target.position)
        self.runtime.count("joint_targets")
        self.runtime.record_latency("joint_target_transit", (received - target.stamp) * 1000.0)

    def on_scene(self, verb: str, query: zenoh.Query) -> None:
        try:
            reply = self._scene(verb, to_bytes(query.payload))
            query.reply(query.key_expr, reply)
        except SceneError as exc:
            self._reply_error(query, str(exc), exc.field, exc.status)
        except _BadRequest as exc:
            self.runtime.drops.drop(f"scene_{verb}", str(exc))
            self._reply_error(query, str(exc), exc.field, 422)
        except Exception as exc:
            log.exception("scene %s failed", verb)
            self._reply_error(query, f"{type(exc).__name__}: {exc}", "", 500)

    def _scene(self, verb: str, payload: bytes) -> bytes:
        if verb == "place":
            request = _parse(PlaceObjectRequest, payload)
            with self.lock:
                placed = self.world.place_object(
                    request.position, request.object_id, request.shape, request.color
                )
            self.runtime.count("objects_placed")
            self._scene_event("placed", placed.object_id, placed.position)
            return encode(placed)
        if verb == "remove":
            request = _parse(RemoveObjectRequest, payload)
            with self.lock:
                removed = self.world.remove_object(request.object_id)
            self.runtime.count("objects_removed")
            self._scene_event("removed", removed.object_id, removed.position)
            return encode(removed)
        if verb == "obstacle_add":
            obstacle = _parse(Obstacle, payload)
            with self.lock:
                placed = self.world.add_obstacle(obstacle)
                current = self.world.obstacle_set()
            self.runtime.count("obstacles_added")
            self._publish_obstacles(current)
            return encode(placed)
        if verb == "obstacle_remove":
            request = _parse(RemoveObstacleRequest, payload)
            with self.lock:
                removed = self.world.remove_obstacle(request.obstacle_id)
                current = self.world.obstacle_set()
            self.runtime.count("obstacles_removed")
            self._publish_obstacles(current)
            return encode(removed)
        if verb == "obstacles":
            with self.lock:
                return encode(self.world.obstacle_set())
        if verb == "appearance":
            with self.lock:
                if not payload.strip():
                    return encode(self.world.appearance)
                # The fields the body names replace the current ones; the others stay.
                current = self.world.appearance.model_dump()
                update = _parse(SceneAppearance, payload).model_dump(exclude_unset=True)
                changed = self.world.set_appearance(
                    SceneAppearance.model_validate({**current, **update})
                )
            self.runtime.count("appearance_changed")
            return encode(changed)
        with self.lock:  # list, state
            return encode(self.world.scene_state())

    def _publish_obstacles(self, current) -> None:
        try:
            self.session.put(keys.obstacles(self.robot), encode(current))
        except Exception as exc:  # noqa: BLE001 - the cell changed all the same
            log.warning("obstacles not published: %s", exc)

    def _scene_event(self, event: str, object_id: str, position) -> None:
        message = SceneEvent(
            stamp=time.time(),
            robot=self.robot,
            event=event,
            object_id=object_id,
            position=list(position),
        )
        try:
            self.session.put(keys.scene_events(self.robot), encode(message))
        except Exception as exc:  # noqa: BLE001 - the scene changed all the same
            log.warning("scene event not published: %s", exc)

    @staticmethod
    def _reply(query: zenoh.Query, payload: bytes) -> None:
        try:
            query.reply(query.key_expr, payload)
        except Exception as exc:  # noqa: BLE001 - the query may have timed out meanwhile
            log.warning("reply failed: %s", exc)

    @staticmethod
    def _reply_error(query: zenoh.Query, message: str, field: str, status: int) -> None:
        try:
            query.reply_err(
                json.dumps({"error": message, "field": field, "status": status}).encode()
            )
        except Exception as exc:  # noqa: BLE001
            log.warning("scene error reply failed: %s", exc)

    # ------------------------------------------------------------ the loop (calling thread)

    def run(self, stop: threading.Event) -> None:
        s = self.settings
        js_pub = self.session.declare_publisher(keys.joint_states(self.robot))
        # express: sent at once rather than batched, since each image starts a loop cycle.
        image_pub = self.session.declare_publisher(keys.camera_image(self.robot), express=True)
        subscriber = self.session.declare_subscriber(
            keys.joint_targets(self.robot), self.on_joint_target
        )
        queryables = [
            self.session.declare_queryable(
                keys.scene(self.robot, verb), lambda q, verb=verb: self.on_scene(verb, q)
            )
            for verb in SCENE_VERBS
        ]
        description = encode(describe(s, self.world))
        queryables.append(
            self.session.declare_queryable(
                keys.description(self.robot), lambda q: self._reply(q, description)
            )
        )
        log.info(
            "sim_robot %s (%s) running: joint states %g Hz, camera %g Hz %dx%d",
            self.robot,
            s.arm,
            s.joint_state_rate_hz,
            s.camera_rate_hz,
            s.image_width,
            s.image_height,
        )
        # A reader that kept this robot's obstacles from before a restart learns they are gone.
        self._publish_obstacles(self.world.obstacle_set())
        self.runtime.freeze_startup_heap()
        try:
            self._loop(stop, js_pub, image_pub)
        finally:
            for entity in (subscriber, *queryables, js_pub, image_pub):
                with contextlib.suppress(Exception):  # the session may be closing
                    entity.undeclare()

    def _loop(
        self, stop: threading.Event, js_pub: zenoh.Publisher, image_pub: zenoh.Publisher
    ) -> None:
        s, world = self.settings, self.world
        js_period = 1.0 / s.joint_state_rate_hz
        camera_period = 1.0 / s.camera_rate_hz if s.camera_rate_hz > 0 else None
        next_js = world.sim_time
        next_image = world.sim_time
        start_wall, start_sim = time.monotonic(), world.sim_time
        was_holding = world.holding
        counted_contacts = world.arm_contacts
        while not stop.is_set():
            if s.realtime:
                lag = (time.monotonic() - start_wall) - (world.sim_time - start_sim)
                if lag < 0:
                    stop.wait(-lag)
                    continue
                if lag > MAX_LAG_S:
                    self.runtime.count("realtime_skips")
                    start_wall = time.monotonic() - (world.sim_time - start_sim)
            self._apply_pending_target()
            with self.lock:
                world.step(1)
                holding = world.holding
                contacts = world.arm_contacts
            if contacts != counted_contacts:  # the arm touched an obstacle: it never should
                self.runtime.count("arm_contacts", contacts - counted_contacts)
                counted_contacts = contacts
                log.warning("the arm touched obstacle %s (link %d)", *world.last_contact)
            if holding and not was_holding:
                self.runtime.count("watchdog_holds")
            was_holding = holding
            if world.sim_time >= next_js - 1e-9:
                next_js = max(next_js + js_period, world.sim_time - js_period)
                with self.lock:
                    state = world.joint_state()
                js_pub.put(encode(state))
                self.runtime.count("joint_states")
            if camera_period is not None and world.sim_time >= next_image - 1e-9:
                next_image = max(next_image + camera_period, world.sim_time - camera_period)
                with self.lock:
                    rgb, header = world.render()
                image_pub.put(rgb.tobytes(), attachment=encode(header))
                self.runtime.count("images")
                self.runtime.record_latency("render", world.last_render_ms)

    def _apply_pending_target(self) -> None:
        with self._pending_lock:
            target, self._pending_target = self._pending_target, None
        if target is not None:
            with self.lock:
                self.world.set_target(target)


class _BadRequest(ValueError):
    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field


def _parse(model, payload: bytes):
    try:
        return model.model_validate_json(payload or b"{}")
    except ValidationError as exc:
        raise _BadRequest(validation_summary(exc), error_field(exc)) from None


def run(settings: SimRobotSettings, session: zenoh.Session, stop: threading.Event) -> None:
    """The node until `stop` is set: world, liveliness and stats, publications, subscriptions."""
    with (
        world_for(settings) as world,
        ServiceRuntime(session, SERVICE, settings.instance) as runtime,
    ):
        SimRobotNode(settings, session, world, runtime).run(stop)
