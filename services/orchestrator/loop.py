"""The control loop's core: one detection in, at most one joint target out. No transport here.

For a detection, the loop converts every seen object's camera-frame position to the world frame
with the joint state the image was rendered at (paper eq. 9–10, `Planar2R.camera_to_world`, with
the robot's own link lengths from its `RobotDescription`), lets the robot's `GoalSelector` choose
the object to go for (it keeps its goal until reached, held, lost or unreachable: see `goals.py`),
asks the IK service for the joints reaching it (world `targets`, with the image-time joints as
the elbow branch to stay near), and publishes a `JointTarget` carrying the image's trace id and
stamp.

The world conversion is done here rather than in the pinn service so that the loop knows the
world target it acts on (the gateway shows it) and the IK request stays the plain world form.

A spatial arm (the detection's `arm` names it) is the same loop in 3-D: the object's viewing ray
from the camera's pose at image time (forward kinematics of the image-time joints,
`services.kinematics.tool_camera`) meets the table at the world target; the IK request is the tool
pose that puts the camera `camera_height_m` straight above it, looking down, turned as it is now
(the smallest wrist motion), with the image-time joints as the solution to stay near.

A detection is not acted on when it leaves nothing to go for (nothing seen, or every object seen
already done: the sim's watchdog then holds the arm), when its image is older than
`stale_after_s`, when it is not newer than the last one acted on, or while the robot's description
(its geometry) is not known yet.

While another driver holds the robot (`hold`: the ROS 2 bridge runs a trajectory goal on it,
`keys.held_by`) the loop yields: its detections are skipped (`HELD`), and an IK answer that comes
in after the hold began publishes nothing, so that two publishers never fight over the arm's
targets. Once every hold is released the next detection is acted on as before.

With `direct_targets` (the node's default) the request asks pinn to publish the joint target
itself before it replies (`IKRequest.publish_target`), under the same rule
(`services.common.loop_targets`): the target reaches sim_robot without coming back through this
process first. `finish` then records and remembers what pinn published; it publishes a target
itself only when pinn did not and could not say why (a pinn that publishes no targets).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np

from services.common import loop_targets
from services.common.holds import Holds
from services.common.messages import (
    Detection,
    IKRequest,
    IKResponse,
    JointTarget,
    Pose,
    RobotDescription,
)
from services.kinematics import arms, tool_camera
from services.kinematics.planar2r import Planar2R
from services.kinematics.rotations import matrix_quaternion
from services.orchestrator.goals import GoalSelector, GoalSettings, GoalSnapshot

log = logging.getLogger(__name__)

GUARDED_SOLUTIONS = 4
"""Branches asked for in a cell with obstacles: the nearest whose way there is free is taken."""


class Outcome(str, Enum):
    PUBLISHED = "published"
    NO_OBJECT = "no_object"
    NO_GOAL = "no_goal"
    """Objects in view, but every one is done or unreachable."""
    UNDESCRIBED = "undescribed"
    """The robot's description (geometry) has not been read yet."""
    STALE = "stale"
    OUT_OF_ORDER = "out_of_order"
    INVALID = "invalid"
    IK_UNAVAILABLE = "ik_unavailable"
    IK_ERROR = "ik_error"
    BLOCKED = "blocked"
    """The pose is reachable but every solution, or the way to it, collides."""
    HELD = "held"
    """Another driver holds the robot (a ROS trajectory): the loop publishes nothing for it."""


@dataclass(frozen=True)
class Step:
    """What the loop did with one detection."""

    outcome: Outcome
    world_target: tuple[float, float] | None = None
    target: JointTarget | None = None
    reason: str = ""


Describe = Callable[[str], RobotDescription | None]
"""The robot's description, None while it is not known."""
IKCall = Callable[[IKRequest], IKResponse | None]
"""Sends an IK request; None when no answer came in time."""
Publish = Callable[[JointTarget], None]
Record = Callable[[str, str, float], None]
"""(robot, stage, milliseconds)."""


def _ms(seconds: float) -> float:
    return seconds * 1e3


class ControlLoop:
    """Turns detections of one or more robots into joint targets (thread-safe per call)."""

    def __init__(
        self,
        describe: Describe,
        ik: IKCall,
        publish: Publish,
        record: Record,
        stale_after_s: float = 0.5,
        clock: Callable[[], float] = time.time,
        camera_height_m: float = 0.35,
        goals: GoalSettings | None = None,
        has_obstacles: Callable[[str], bool] = lambda robot: False,
        direct_targets: bool = False,
    ) -> None:
        self._describe = describe
        self.direct_targets = direct_targets
        """Ask pinn to publish each joint target itself (`IKRequest.publish_target`): `finish`
        then only accounts for it, and publishes one only when pinn could not (a pinn that
        publishes no targets)."""
        self._has_obstacles = has_obstacles
        """Whether the robot's cell holds obstacles: its spatial IK requests then ask for
        solutions whose way there from the image-time joints is free (`avoid_collisions`,
        `check_path`, a few branches to choose from). Without obstacles the loop asks as it
        always did: the arm moving on its branch near the table cannot run into itself."""
        self._planar: dict[tuple[float, ...], Planar2R] = {}
        self.goal_settings = goals or GoalSettings()
        self._selectors: dict[str, GoalSelector] = {}
        self.camera_height_m = camera_height_m
        """Spatial arms: the camera eye's height above the table when it is over the object."""
        self._ik = ik
        self._publish = publish
        self._record = record
        self.stale_after_s = stale_after_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last_acted_stamp: dict[str, float] = {}
        self._last_detection: dict[str, Detection] = {}
        self._last_target: dict[str, JointTarget] = {}
        self._last_world: dict[str, tuple[float, float]] = {}
        self._aiming: set[str] = set()
        """Robots of six joints or more driven with aims since a full camera pose of theirs was out
        of reach (`aiming`)."""
        self.holds = Holds()
        """Who holds each robot (the `held_by` tokens, applied by the node)."""

    # ------------------------------------------------------------ what the gateway reads (over loop/state)

    def last_detection(self, robot: str) -> Detection | None:
        with self._lock:
            return self._last_detection.get(robot)

    def last_target(self, robot: str) -> JointTarget | None:
        with self._lock:
            return self._last_target.get(robot)

    def last_world_target(self, robot: str) -> tuple[float, float] | None:
        with self._lock:
            return self._last_world.get(robot)

    def aiming(self, robot: str) -> bool:
        """Whether the loop asks this robot's IK for aims (the camera's axis straight down over
        the object, its turn about the axis free) rather than full camera poses: an arm of fewer
        than six joints always; one of six or more once pinn has answered a full pose of the
        loop's out of reach. The loop keeps the camera turned as it is from frame to frame, so
        the turn drifts, and an arm whose wrist reaches only some turns at a point (a random
        6-joint chain: reachable at one turn, not at another 0.4 rad away, inside its planned
        ring) then meets poses it cannot hold, which the aim's free turn reaches."""
        with self._lock:
            return robot in self._aiming

    def hold(self, robot: str, hold_id: str, holder: str) -> None:
        """`holder` drives the robot from now until `release(robot, hold_id)`."""
        self.holds.hold(robot, hold_id, holder)

    def release(self, robot: str, hold_id: str) -> None:
        self.holds.release(robot, hold_id)

    def held_by(self, robot: str) -> str | None:
        """The holder of the robot (the first to take it of those holding it), None: the loop drives."""
        return self.holds.holder(robot)

    def goals(self, robot: str) -> GoalSnapshot:
        with self._lock:
            return self._selector(robot).snapshot()

    def request_goal(
        self, robot: str, position: tuple[float, float] | None, object_id: str | None = None
    ) -> GoalSnapshot:
        """Go for the object at `position` next (`None`: back to nearest first)."""
        with self._lock:
            selector = self._selector(robot)
            if position is None:
                selector.clear_request()
            else:
                selector.request(position, object_id, self._clock())
            return selector.snapshot()

    def object_removed(self, robot: str, position: tuple[float, float]) -> None:
        with self._lock:
            self._selector(robot).forget_near(position)

    def _selector(self, robot: str) -> GoalSelector:
        selector = self._selectors.get(robot)
        if selector is None:
            selector = self._selectors[robot] = GoalSelector(self.goal_settings)
        return selector

    def planar_arm(self, robot: str) -> Planar2R | None:
        """The robot's planar 2R model from its description (None: not described, or not planar)."""
        description = self._describe(robot)
        if (
            description is None
            or not arms.is_planar(description.arm)
            or len(description.link_lengths) != 2
        ):
            return None
        key = tuple(description.link_lengths)
        arm = self._planar.get(key)
        if arm is None:
            arm = self._planar[key] = Planar2R(*key)
        return arm

    # ------------------------------------------------------------ one detection

    def handle(self, detection: Detection, received: float, taken: float | None = None) -> Step:
        """Act on `detection`, which this process received at `received` (`time.time()`), with a
        blocking IK call: `begin`, the `ik` port, `finish`.

        `taken` is when the loop took it up (after waiting in the node's queue), default now.
        """
        pending = self.begin(detection, received, taken)
        if isinstance(pending, Step):
            return pending
        return self.finish(pending, self._ik(pending.request))

    def begin(
        self, detection: Detection, received: float, taken: float | None = None
    ) -> Pending | Step:
        """The IK request to send for `detection` (a `Pending`), or the `Step` that skips it.

        The node may send the request asynchronously and call `finish` from the reply.
        """
        taken = self._clock() if taken is None else taken
        robot = detection.robot
        with self._lock:
            self._last_detection[robot] = detection
            last_stamp = self._last_acted_stamp.get(robot, float("-inf"))

        # The upstream stages are measured on every image, seen objects or not.
        self._record(robot, "render", _ms(detection.stamp - detection.render_started))
        self._record(robot, "image_transport", _ms(detection.received - detection.stamp))
        self._record(robot, "detection", _ms(detection.detected - detection.received))
        self._record(robot, "detection_transport", _ms(received - detection.detected))
        self._record(robot, "queue", _ms(taken - received))
        holder = self.held_by(robot)
        if holder is not None:
            return Step(Outcome.HELD, reason=f"held by {holder}")
        if arms.is_planar(detection.arm) and len(detection.joint_position) != 2:
            return Step(
                Outcome.INVALID,
                reason=f"joint_position: the planar 2R arm has 2 joints, got {len(detection.joint_position)}",
            )
        age = taken - detection.stamp
        if age > self.stale_after_s:
            return Step(
                Outcome.STALE, reason=f"image is {age:.3f} s old (limit {self.stale_after_s} s)"
            )
        if detection.stamp <= last_stamp:
            return Step(Outcome.OUT_OF_ORDER, reason="not newer than the last detection acted on")

        q = np.asarray(detection.joint_position, dtype=float)
        seen = [np.asarray(o.position, dtype=float) for o in detection.objects]
        try:
            objects, view_center, to_request = self._world(detection, q, seen)
        except (
            LookupError
        ) as exc:  # first: a URDF arm not described yet is both (`ArmNotDescribed`)
            return Step(Outcome.UNDESCRIBED, reason=str(exc))
        except ValueError as exc:
            return Step(Outcome.INVALID, reason=str(exc))
        # Also with nothing in view: the selector then learns that an object it had done is gone.
        with self._lock:
            selector = self._selector(robot)
            world_target = selector.choose(
                objects, view_center, detection.stamp, world=_world_of(detection)
            )
            requested = selector.goal is not None and selector.goal.requested
        if not detection.objects and not requested:
            # Nothing in view: the goal stays chosen, but nothing moves until it is seen again
            # (a chosen goal is driven toward all the same: it may lie outside the view).
            return Step(Outcome.NO_OBJECT)
        if world_target is None:
            return Step(Outcome.NO_GOAL)
        return Pending(
            detection, world_target, to_request(world_target), time.perf_counter(), self._clock()
        )

    def _world(self, detection: Detection, q: np.ndarray, seen: list[np.ndarray]):
        """(each object's world (x, y), the point the camera looks at, world target → IK request).

        ValueError for a detection that does not fit its arm; LookupError while the robot is not described."""
        robot = detection.robot
        if arms.is_planar(detection.arm):
            arm = self.planar_arm(robot)
            if arm is None:
                raise LookupError(f"no planar description of robot {robot!r} yet")
            # every object and the view centre (the camera frame's origin) in one call
            world = arm.camera_to_world(np.array([*seen, np.zeros(2)]), q).tolist()
            objects = [(x, y) for x, y in world[:-1]]
            view = (world[-1][0], world[-1][1])

            def planar_request(target: tuple[float, float]) -> IKRequest:
                return IKRequest(
                    robot=robot,
                    targets=[list(target)],
                    joint_positions=detection.joint_position,
                    trace_id=detection.trace_id,
                    publish_target=self.direct_targets,
                    image_stamp=detection.stamp,
                )

            return objects, view, planar_request
        if not detection.depth > 0:
            raise ValueError(
                "depth: a spatial arm's detection needs the depth it was back-projected to"
            )
        dof = tool_camera.arm_chain(detection.arm).dof
        if len(q) != dof:
            raise ValueError(
                f"joint_position: the {detection.arm} arm has {dof} joints, got {len(q)}"
            )
        eye, rotation = tool_camera.camera_pose(detection.arm, q)
        objects = [
            tuple(float(v) for v in tool_camera.table_point(eye, rotation, p, detection.depth)[:2])
            for p in seen
        ]
        under_camera = tool_camera.table_point(eye, rotation, np.zeros(2), detection.depth)
        view, table_z = (float(under_camera[0]), float(under_camera[1])), float(under_camera[2])

        description = self._describe(robot)
        height = (
            description.view_height_m
            if description is not None and description.view_height_m > 0
            else self.camera_height_m
        )
        tilt = description.view_tilt_rad if description is not None else 0.0
        look = description.look_distance_m if description is not None else 0.0
        # Fewer than six joints cannot also hold the camera's turn about its axis: they aim it
        # (straight down at the point, the image turned as the arm's joints allow); so does an
        # arm whose full pose was out of reach once (`aiming`).
        aim = dof < 6 or self.aiming(robot)

        guarded = self._has_obstacles(robot)

        def spatial_request(target: tuple[float, float]) -> IKRequest:
            tool_point = None
            if look > 0:
                # An arm that aims its camera nowhere: the point `look` along its optical axis
                # on the object, the camera then looking at it from whatever side it can.
                mount = arms.get(detection.arm).camera_in_tip
                tool_point = tool_camera.look_point(mount, look).tolist()
                pose = Pose.model_construct(position=[target[0], target[1], table_z])
            else:
                pose = self._camera_viewing(
                    detection.arm, rotation, np.array([target[0], target[1], table_z]), height, tilt
                )
            return IKRequest(
                robot=robot,
                poses=[pose],
                joint_positions=detection.joint_position,
                tool_point_m=tool_point,
                # pinn keeps a look's camera on the table: four joints leave one to spare, and
                # an exact answer may face the horizon or put the camera under the table
                look_down=tool_point is not None,
                aim=aim and tool_point is None,
                avoid_collisions=guarded,
                check_path=guarded,
                solutions=GUARDED_SOLUTIONS if guarded else 1,
                trace_id=detection.trace_id,
                publish_target=self.direct_targets,
                image_stamp=detection.stamp,
            )

        return objects, view, spatial_request

    def _camera_viewing(
        self, arm: str, rotation: np.ndarray, world: np.ndarray, height: float, tilt: float
    ) -> Pose:
        """The tool pose that puts the camera `height` above `world` looking at it, straight down
        or at the robot's described `tilt` (`tool_camera.viewing`), turned as it is now (the
        robot's described view height, else `camera_height_m`)."""
        tip = tool_camera.tip_pose_viewing(
            arm, world, height, tilt, tool_camera.camera_yaw(rotation)
        )
        return Pose.model_construct(
            position=tip[:3, 3].tolist(), orientation=matrix_quaternion(tip[:3, :3])
        )

    def finish(self, pending: Pending, answer: IKResponse | None) -> Step:
        """Publish the joint target of an IK answer (None: none came in time), or account for
        the one pinn published itself (`IKRequest.publish_target`)."""
        t_answer = time.perf_counter()
        detection, world_target = pending.detection, pending.world_target
        robot = detection.robot
        published = None if answer is None else answer.published_stamp
        holder = self.held_by(robot)
        if holder is not None and published is None:  # the hold began while the IK was asked
            return Step(Outcome.HELD, world_target, reason=f"held by {holder}")
        if answer is None:
            return Step(Outcome.IK_UNAVAILABLE, world_target, reason="no IK answer in time")
        why = loop_targets.withheld(pending.request, answer)
        if why == loop_targets.ERROR:
            return Step(Outcome.IK_ERROR, world_target, reason=answer.error or "empty IK answer")
        with self._lock:
            self._selector(robot).report_reachable(
                world_target, loop_targets.reachable(answer), why == loop_targets.BLOCKED
            )
        if why == loop_targets.BLOCKED:
            return Step(Outcome.BLOCKED, world_target, reason="every way there collides")
        if why == loop_targets.UNREACHED:
            request = pending.request
            full_pose = request.tool_point_m is None and not request.aim
            if request.poses and full_pose and not request.avoid_collisions:
                with self._lock:
                    first = robot not in self._aiming
                    self._aiming.add(robot)
                if first:
                    log.info(
                        "robot %s: a full camera pose out of reach; aiming from now on "
                        "(the camera's turn about its axis free)",
                        robot,
                    )
                return Step(
                    Outcome.IK_ERROR, world_target, reason="the pose was not reached: aiming"
                )
            if answer.reason[:1] == ["out_of_view"]:
                reason = "every answer turns the camera from the table"
            else:
                reason = "the pose was not reached"
            return Step(Outcome.IK_ERROR, world_target, reason=reason)
        self._record(robot, "ik", _ms(t_answer - pending.sent))
        if published is not None:
            return self._published_by_pinn(pending, answer, published)
        if answer.withheld in (loop_targets.HELD, loop_targets.OUT_OF_ORDER):
            outcome = Outcome.HELD if answer.withheld == loop_targets.HELD else Outcome.OUT_OF_ORDER
            return Step(outcome, world_target, reason=f"pinn withheld it: {answer.withheld}")
        # Not asked of pinn, or asked of one that publishes no targets: published from here.
        with self._lock:
            if detection.stamp <= self._last_acted_stamp.get(robot, float("-inf")):
                # A newer detection was answered first: this answer is already out of date.
                return Step(
                    Outcome.OUT_OF_ORDER,
                    world_target,
                    reason="a newer detection was acted on first",
                )
            self._last_acted_stamp[robot] = detection.stamp
        target = loop_targets.joint_target(pending.request, answer, self._clock())
        self._publish(target)
        t_done = time.perf_counter()
        published = self._clock()
        self._record(robot, "publish", _ms(t_done - t_answer))
        self._record(robot, "end_to_end", _ms(published - detection.stamp))
        with self._lock:
            self._last_target[robot] = target
            self._last_world[robot] = world_target
        return Step(Outcome.PUBLISHED, world_target, target)

    def _published_by_pinn(self, pending: Pending, answer: IKResponse, published: float) -> Step:
        """The bookkeeping of a target pinn put on the bus at `published` (its clock)."""
        detection, robot = pending.detection, pending.detection.robot
        target = loop_targets.joint_target(pending.request, answer, published)
        self._record(robot, "ik_target", _ms(published - pending.sent_clock))
        self._record(robot, "end_to_end", _ms(published - detection.stamp))
        with self._lock:
            # pinn published in image order; replies may still come out of it.
            if detection.stamp > self._last_acted_stamp.get(robot, float("-inf")):
                self._last_acted_stamp[robot] = detection.stamp
                self._last_target[robot] = target
                self._last_world[robot] = pending.world_target
        return Step(Outcome.PUBLISHED, pending.world_target, target)


def _world_of(detection: Detection) -> str:
    """The sim session an image comes from: its trace id is `<robot>-<session>-<n>`, the session
    drawn anew each time sim_robot starts (a new, empty scene)."""
    return detection.trace_id.rsplit("-", 1)[0]


@dataclass(frozen=True)
class Pending:
    """A detection whose IK request is on its way."""

    detection: Detection
    world_target: tuple[float, float]
    request: IKRequest
    sent: float
    """`time.perf_counter()` when the request was made."""
    sent_clock: float = 0.0
    """The loop's clock (`time.time()`) then: pinn's `published_stamp` is on the same scale."""
