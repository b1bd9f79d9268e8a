"""What the gateway reads of services: their stats, and the loop's latency, goal and state."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from services.common.messages.base import FiniteFloat, Identifier, Message, Point2
from services.common.messages.streams import Detection, JointTarget


class ServiceStats(Message):
    service: str
    instance: str
    stamp: FiniteFloat
    dropped: dict[str, int] = {}
    """Messages dropped as malformed, by key kind."""
    counters: dict[str, int] = {}
    latency_ms: dict[str, list[float]] = {}
    """Recent per-stage latency samples (ms), newest last, bounded."""


# ---------------------------------------------------------------- the loop, as the gateway reads it


class StageLatency(Message):
    p50: float
    p99: float
    count: int
    """Samples in the window (all the tracker keeps when no window was asked for)."""


class LoopLatencyQuery(Message):
    window_s: FiniteFloat | None = Field(None, gt=0, le=3600)
    """Only the samples of the last `window_s` seconds; None: every sample the loop keeps."""


class LoopLatency(Message):
    """`loop/latency` answer: the loop's per-stage latency (ms) for one robot."""

    robot: Identifier
    stamp: FiniteFloat
    window_s: float | None = None
    stages: dict[str, StageLatency] = {}


class GoalStatus(Message):
    """The object the loop goes for (world, m)."""

    position: Point2
    status: Literal["approaching", "holding", "done"]
    """Holding: within the reach tolerance, for less than the hold time so far; done: held, and
    still the goal because no other object is in view."""
    since: FiniteFloat
    requested: bool = False
    """Chosen through `loop/goal` (`POST /robots/{id}/goal`) rather than nearest first."""
    object_id: Identifier | None = None


class GoalRequest(Message):
    """`loop/goal` query: go for the object at `position` next; no position: back to nearest first."""

    position: Point2 | None = None
    object_id: Identifier | None = None


class LoopState(Message):
    """`loop/state` answer (and `loop/goal`'s): what the loop last saw and did for one robot."""

    robot: Identifier
    stamp: FiniteFloat
    last_detection: Detection | None = None
    last_target: JointTarget | None = None
    last_world_target: Point2 | None = None
    outcomes: dict[str, int] = {}
    """How many detections ended in each `Outcome` (published, no_object, stale, ...)."""
    goal: GoalStatus | None = None
    done: list[Point2] = []
    """Where the loop has reached and held an object (forgotten once the camera sees it gone)."""
    unreachable: list[Point2] = []
    """Objects the IK called unreachable, skipped."""
    blocked: list[Point2] = []
    """Of `unreachable`, those where every solution or the way there collides."""
    reached: int = 0
    skipped: int = 0
    ik_replica: str | None = None
    """The pinn replica the loop asks for this robot's IK (None: the shared key)."""
    held_by: str | None = None
    """Who drives the robot in the loop's stead (`ros_trajectory`: a ROS 2 trajectory goal,
    `keys.held_by`); meanwhile the loop skips its detections (outcome `held`). None: the loop."""
