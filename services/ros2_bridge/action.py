"""`FollowJointTrajectory` for a pinnbot robot, as ros2_control's joint_trajectory_controller
offers it: `/<controller>/follow_joint_trajectory` (`/<robot>/<controller>/...` when the bridge
shows several robots; `joint_trajectory_controller` unless `TRAJECTORY_CONTROLLER` says).

An action on rmw_zenoh is what rcl_action makes of it, three services and two topics
(`<action>/_action/...`):

    send_goal    control_msgs/action/FollowJointTrajectory_SendGoal  (goal_id, goal) → accepted
    cancel_goal  action_msgs/srv/CancelGoal                           goal_info → goals_canceling
    get_result   control_msgs/action/FollowJointTrajectory_GetResult  goal_id → (status, result),
                                                                      held until the goal ends
    feedback     control_msgs/action/FollowJointTrajectory_FeedbackMessage  (20 Hz)
    status       action_msgs/msg/GoalStatusArray  (TRANSIENT_LOCAL, depth 1, as rcl_action's
                                                   status QoS; on every change)

A goal runs as a `trajectory.Plan`: every 10 ms the desired position is published on the
robot's `joint_targets` (sim_robot's controller follows it), feedback says desired, actual (the
joint states) and error. The result: SUCCESSFUL once the arm is within the goal tolerance after
the last point's time (within `goal_time_tolerance`, else GOAL_TOLERANCE_VIOLATED); a goal the
robot cannot follow is accepted and aborted at once with INVALID_JOINTS or INVALID_GOAL (so the
client reads why); PATH_TOLERANCE_VIOLATED when a path tolerance is exceeded, or when another
publisher keeps publishing the robot's joint targets through the goal's hold (below). One goal
at a time: a new one pre-empts the running one (aborted, INVALID_GOAL, "pre-empted"). A cancel
stops the arm where it is (its actual position becomes the target; CANCELED, SUCCESSFUL).

Who drives: the loop (the orchestrator, or pinn for it) publishes a robot's joint targets, and
yields to a goal. From acceptance until it ends (succeeded, aborted, pre-empted, cancelled) a
goal holds its robot: a liveliness token `keys.held_by(robot, "ros_trajectory", <goal id>)`,
which the orchestrator and pinn watch; while one is present the loop publishes no joint targets
for the robot, skips its detections
(outcome `held`) and says `held_by: "ros_trajectory"` in its `LoopState`. A pre-empting goal
declares its token before the old one's goes, so the hold has no gap; a loop target already on
its way when the goal began is not taken (sim_robot takes no loop target from an image taken
before the last of the goal's targets arrived: `joint_targets_superseded`); a bridge that dies
takes its tokens with it, and the loop resumes by itself. A joint target not this action's that comes
more than `HOLD_GRACE_S` after the hold began is from a publisher that does not hold off (a tool,
a loop that knows no holds): the goal is aborted, and new goals are *rejected* until that
publisher has been quiet for `TRAJECTORY_IDLE_S` (1 s), unless `TRAJECTORY_OVERRIDE=true` (then
both drive, and the sim follows whichever target came last). A robot only ROS drives
(`ROS_ROBOT`) gets no action: its own controller has one.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from services.common import keys
from services.common.codec import decode, encode
from services.common.messages import JointTarget
from services.ros2_bridge import convert, ros_keys, trajectory
from services.ros2_bridge.interfaces import default
from services.ros2_bridge.service import Request, declare_service
from services.ros2_bridge.wire import CANCEL_GOAL, FOLLOW_JOINT_TRAJECTORY, GOAL_STATUS_ARRAY

if TYPE_CHECKING:
    from services.ros2_bridge.node import Ros2Bridge

log = logging.getLogger(__name__)

FJT = FOLLOW_JOINT_TRAJECTORY
PERIOD_S = 0.01
FEEDBACK_EVERY = 5  # periods: 20 Hz
KEEP_FINISHED = 16
TRACE = "ros-fjt-"
HOLDER = "ros_trajectory"
HOLD_GRACE_S = 0.25
"""After a hold begins, how long a foreign joint target still counts as the loop's last (sent
before the loop saw the token, or on its way) rather than a publisher that does not hold off."""

# action_msgs/msg/GoalStatus
UNKNOWN, ACCEPTED, EXECUTING, CANCELING, SUCCEEDED, CANCELED, ABORTED = range(7)
# action_msgs/srv/CancelGoal_Response
ERROR_NONE, ERROR_REJECTED, ERROR_UNKNOWN_GOAL_ID, ERROR_GOAL_TERMINATED = range(4)


@dataclass
class Goal:
    id: bytes
    stamp: float
    status: int = ACCEPTED
    plan: trajectory.Plan | None = None
    result: tuple[int, str] | None = None
    waiting: list[Request] = field(default_factory=list)
    started: float = 0.0
    cancel: bool = False
    hold: Any = None
    """Its `keys.held_by` liveliness token while it runs."""


class TrajectoryAction:
    def __init__(self, bridge: Ros2Bridge, robot: str, name: str) -> None:
        self.bridge = bridge
        self.robot = robot
        self.name = name
        self._lock = threading.Lock()
        self._goals: dict[bytes, Goal] = {}
        self._active: Goal | None = None
        self._held_since: float | None = None
        """monotonic: when the current hold began (None: no goal runs)."""
        self._defied_at = -float("inf")
        """monotonic: the last foreign joint target that came through a hold."""
        self._targets = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> TrajectoryAction:
        b, base = self.bridge, f"{self.name}/_action"
        declare_service(b, f"{base}/send_goal", f"{FJT}_SendGoal", self._send_goal, "fjt_send_goal")
        declare_service(b, f"{base}/cancel_goal", CANCEL_GOAL, self._cancel_goal, "fjt_cancel_goal")
        declare_service(
            b, f"{base}/get_result", f"{FJT}_GetResult", self._get_result, "fjt_get_result"
        )
        self._feedback = b.ros_publisher(f"{base}/feedback", f"{FJT}_FeedbackMessage")
        self._status = b.ros_publisher(
            f"{base}/status", GOAL_STATUS_ARRAY, ros_keys.QOS_LATCHED, cache_depth=1
        )
        self._pub = b.session.declare_publisher(keys.joint_targets(self.robot), express=True)
        b._entities.append(self._pub)
        b.pinnbot_subscriber(keys.joint_targets(self.robot), self._on_target, "joint_targets")
        self._thread = threading.Thread(target=self._run, name=f"fjt-{self.robot}", daemon=True)
        self._thread.start()
        b._entities.append(self)
        return self

    def undeclare(self) -> None:
        """Stops the executor (the bridge undeclares its entities last first: this before the
        services and publishers it uses)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        active = self._active
        if active is not None:
            _undeclare(active)

    # ------------------------------------------------------------ the robot

    def _on_target(self, sample: zenoh.Sample) -> None:
        target = decode(JointTarget, sample.payload, "joint_targets", self.bridge.runtime.drops)
        if target is None or target.trace_id.startswith(TRACE):
            return
        now, since = time.monotonic(), self._held_since
        if since is not None and now - since > HOLD_GRACE_S:
            self._defied_at = now
            self.bridge.runtime.count("fjt_targets_through_hold")

    def _driven_by_others(self) -> bool:
        """A publisher that does not hold off published through a hold, lately."""
        return time.monotonic() - self._defied_at < self.bridge.s.trajectory_idle_s

    def _hold(self, gid: bytes) -> Any:
        return self.bridge.session.liveliness().declare_token(
            keys.held_by(self.robot, HOLDER, gid.hex())
        )

    def _joints(self) -> tuple[list[trajectory.Joint], list[float] | None]:
        """The chain's joints (URDF limits) and where they are now, in the chain's order."""
        model = self.bridge.robot_state.model(self.robot) if self.bridge.robot_state else None
        if model is None:
            return [], None
        joints = [trajectory.Joint(j.name, *j.limits) for j in model.chain_joints()]
        names = self.bridge._joint_names.get(self.robot, [])
        values = dict(zip(names, self.bridge._current.get(self.robot, [])))
        current = [values[j.name] for j in joints if j.name in values]
        return joints, current if len(current) == len(joints) else None

    def _publish_target(self, position: np.ndarray) -> None:
        self._targets += 1
        target = JointTarget(
            stamp=time.time(),
            trace_id=f"{TRACE}{self.robot}-{self._targets}",
            robot=self.robot,
            position=[float(v) for v in position],
        )
        self._pub.put(encode(target))

    # ------------------------------------------------------------ the three services

    def _send_goal(self, request: Request) -> None:
        b, message = self.bridge, request.message
        gid = bytes(np.asarray(message.goal_id.uuid, dtype=np.uint8))
        if self._driven_by_others() and not b.s.trajectory_override:
            b.runtime.count("fjt_rejected_driven")
            log.warning(
                "goal for %s rejected: a publisher that does not hold off drives it", self.robot
            )
            request.reply(
                request.service.response(accepted=False, stamp=convert.ros_time(b.codec, 0))
            )
            return
        goal = message.goal
        joints, current = self._joints()
        points = [
            trajectory.GoalPoint(
                convert.seconds(p.time_from_start),
                tuple(float(v) for v in p.positions),
                tuple(float(v) for v in p.velocities),
            )
            for p in goal.trajectory.points
        ]
        planned = (
            trajectory.plan(
                joints,
                current or [],
                list(goal.trajectory.joint_names),
                points,
                {t.name: float(t.position) for t in goal.goal_tolerance},
                {t.name: float(t.position) for t in goal.path_tolerance},
                convert.seconds(goal.goal_time_tolerance),
            )
            if joints
            else trajectory.Refusal(
                trajectory.INVALID_GOAL, f"robot {self.robot} not described yet"
            )
        )
        now = time.time()
        new = Goal(gid, now)
        if isinstance(planned, trajectory.Plan):
            new.hold = self._hold(gid)  # before its first target, and before the old one's goes
        with self._lock:
            old = self._active
            self._goals[gid] = new
            if isinstance(planned, trajectory.Plan):
                new.plan, new.status, new.started = planned, EXECUTING, time.monotonic()
                self._active = new
                if self._held_since is None:
                    self._held_since = new.started
        request.reply(request.service.response(accepted=True, stamp=convert.ros_time(b.codec, now)))
        b.runtime.count("fjt_goals")
        if old is not None and isinstance(planned, trajectory.Plan):
            self._finish(old, ABORTED, trajectory.INVALID_GOAL, "pre-empted by a new goal")
        if isinstance(planned, trajectory.Refusal):
            self._finish(new, ABORTED, planned.code, planned.message)
        else:
            self._publish_status()

    def _get_result(self, request: Request) -> None:
        gid = bytes(np.asarray(request.message.goal_id.uuid, dtype=np.uint8))
        with self._lock:
            goal = self._goals.get(gid)
            if goal is not None and goal.result is None:
                goal.waiting.append(request)  # answered when it ends
                return
        if goal is None:
            request.reply(self._result(UNKNOWN, trajectory.INVALID_GOAL, "unknown goal"))
        else:
            request.reply(self._result(goal.status, *goal.result))

    def _cancel_goal(self, request: Request) -> None:
        info = request.message.goal_info
        gid = bytes(np.asarray(info.goal_id.uuid, dtype=np.uint8))
        before = convert.seconds(info.stamp)
        with self._lock:
            active = self._active
            if any(gid):
                known = self._goals.get(gid)
                if known is None:
                    code = ERROR_UNKNOWN_GOAL_ID
                elif known is not active or known.cancel:
                    code = ERROR_GOAL_TERMINATED
                else:
                    code = ERROR_NONE
            elif (
                active is not None and not active.cancel and (before == 0 or active.stamp <= before)
            ):
                code = ERROR_NONE
            else:
                code = ERROR_REJECTED
            if code == ERROR_NONE:
                active.cancel, active.status = True, CANCELING
        canceling = [self._goal_info(active)] if code == ERROR_NONE else []
        request.reply(request.service.response(return_code=code, goals_canceling=canceling))
        if code == ERROR_NONE:
            self._publish_status()

    # ------------------------------------------------------------ execution (a thread)

    def _run(self) -> None:
        tick = 0
        while not self._stop.wait(PERIOD_S):
            goal = self._active
            if goal is None:
                continue
            try:
                tick += 1
                self._step(goal, tick)
            except Exception as exc:
                log.warning("trajectory of %s failed", self.robot, exc_info=True)
                self._finish(goal, ABORTED, trajectory.INVALID_GOAL, f"{type(exc).__name__}: {exc}")

    def _step(self, goal: Goal, tick: int) -> None:
        plan = goal.plan
        _, current = self._joints()
        actual = np.asarray(current, dtype=float) if current is not None else None
        if goal.cancel:
            if actual is not None:
                self._publish_target(actual)  # stop where it is
            self._finish(goal, CANCELED, trajectory.SUCCESSFUL, "canceled")
            return
        if self._defied_at > goal.started and not self.bridge.s.trajectory_override:
            self._finish(
                goal,
                ABORTED,
                trajectory.PATH_TOLERANCE_VIOLATED,
                f"another publisher drives {self.robot} and does not hold off",
            )
            return
        t = time.monotonic() - goal.started
        desired = plan.at(t)
        self._publish_target(desired)
        if actual is None:
            return
        if tick % FEEDBACK_EVERY == 0:
            self._feedback.put(self._feedback_message(goal, desired, actual))
        violation = trajectory.path_violation(plan, desired, actual)
        if violation is not None:
            self._publish_target(actual)
            self._finish(goal, ABORTED, trajectory.PATH_TOLERANCE_VIOLATED, violation)
        elif t >= plan.duration and trajectory.goal_reached(plan, actual):
            self._finish(goal, SUCCEEDED, trajectory.SUCCESSFUL, "")
        elif t >= plan.duration + plan.goal_time_s:
            error = np.abs(actual - plan.final)
            self._finish(
                goal,
                ABORTED,
                trajectory.GOAL_TOLERANCE_VIOLATED,
                f"not within the goal tolerance {plan.duration + plan.goal_time_s:.2f} s after the start: "
                f"errors {np.round(error, 4).tolist()}",
            )

    def _finish(self, goal: Goal, status: int, code: int, text: str) -> None:
        with self._lock:
            if goal.result is not None:
                return
            goal.status, goal.result = status, (code, text)
            if self._active is goal:
                self._active = None
                self._held_since = None
            waiting, goal.waiting = goal.waiting, []
            finished = [g for g in self._goals.values() if g.result is not None]
            for old in finished[:-KEEP_FINISHED]:
                del self._goals[old.id]
        _undeclare(goal)  # the loop may drive again (unless a pre-empting goal holds on)
        self.bridge.runtime.count(f"fjt_{('succeeded', 'canceled', 'aborted')[status - SUCCEEDED]}")
        if text:
            log.info("goal of %s: status %d, error %d: %s", self.robot, status, code, text)
        self._publish_status()  # before the result: a client that has it sees the status too
        for request in waiting:
            request.reply(self._result(status, code, text))

    # ------------------------------------------------------------ messages

    def _result(self, status: int, code: int, text: str) -> Any:
        store = self.bridge.codec.store
        result = default(store, f"{FJT}_Result", error_code=code, error_string=text)
        return default(store, f"{FJT}_GetResult_Response", status=status, result=result)

    def _goal_info(self, goal: Goal) -> Any:
        codec = self.bridge.codec
        uuid = default(
            codec.store,
            "unique_identifier_msgs/msg/UUID",
            uuid=np.frombuffer(goal.id, dtype=np.uint8).copy(),
        )
        return default(
            codec.store,
            "action_msgs/msg/GoalInfo",
            goal_id=uuid,
            stamp=convert.ros_time(codec, goal.stamp),
        )

    def _publish_status(self) -> None:
        store = self.bridge.codec.store
        with self._lock:
            goals = list(self._goals.values())
        statuses = [
            default(
                store, "action_msgs/msg/GoalStatus", goal_info=self._goal_info(g), status=g.status
            )
            for g in goals
        ]
        self._status.put(default(store, GOAL_STATUS_ARRAY, status_list=statuses))

    def _feedback_message(self, goal: Goal, desired: np.ndarray, actual: np.ndarray) -> Any:
        codec, plan = self.bridge.codec, goal.plan
        store = codec.store

        def point(values: np.ndarray) -> Any:
            return default(
                store,
                "trajectory_msgs/msg/JointTrajectoryPoint",
                positions=np.asarray(plan.goal_order(values), dtype=np.float64),
                time_from_start=_duration(codec, time.monotonic() - goal.started),
            )

        feedback = default(
            store,
            f"{FJT}_Feedback",
            header=convert.header(codec, time.time(), ""),
            joint_names=list(plan.goal_names),
            desired=point(desired),
            actual=point(actual),
            error=point(desired - actual),
        )
        uuid = default(
            store,
            "unique_identifier_msgs/msg/UUID",
            uuid=np.frombuffer(goal.id, dtype=np.uint8).copy(),
        )
        return default(store, f"{FJT}_FeedbackMessage", goal_id=uuid, feedback=feedback)


def _undeclare(goal: Goal) -> None:
    token, goal.hold = goal.hold, None
    if token is not None:
        try:
            token.undeclare()
        except Exception:  # noqa: BLE001, S110 - the session may be closing
            pass


def _duration(codec: Any, seconds: float) -> Any:
    stamp = convert.ros_time(codec, max(seconds, 0.0))
    return codec.types["builtin_interfaces/msg/Duration"](sec=stamp.sec, nanosec=stamp.nanosec)


def start_actions(bridge: Ros2Bridge) -> dict[str, TrajectoryAction]:
    """The action of every robot sim_robot runs (none for the ROS robot; none when
    `TRAJECTORY_ACTION` is off)."""
    s = bridge.s
    if not s.trajectory_action:
        return {}
    actions = {}
    for robot in (r for r in s.robots if r != s.ros_robot):
        name = ros_keys.follow_joint_trajectory(robot, s.trajectory_controller, bridge.one_robot)
        actions[robot] = TrajectoryAction(bridge, robot, name).start()
    return actions
