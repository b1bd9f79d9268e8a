"""Which object the loop goes for, when it sees several: one `GoalSelector` per robot. No transport.

Every detection brings the world (x, y) of each object in view and the point the camera looks at
(`view_center`: under the planar arm's end effector, under a spatial arm's camera). The selector

- keeps the object it chose: each detection's object nearest to the goal, within `gate_m`, is the
  goal again (its estimate follows it through detection noise); a goal not seen for `lost_after_s`
  is given up;
- counts the goal reached once the view centre stays within `reach_tolerance_m` of it for
  `hold_s`; it is then done, and the next goal is the nearest object not done (nearest first);
  with nothing left the done goal stays the goal, so the arm stays centred on it (and follows it
  if it moves) until another object comes into view;
- remembers where it has been (`done`) and what the IK called unreachable `unreachable_after`
  times in a row (`unreachable`, skipped, not chased for ever); such a marker is forgotten once the
  camera looks at its place (within `view_radius_m`) and sees no object there for `forget_after_s`
  (the object was taken away), or when the world model says the object there was taken away
  (`forget_near`), so an object placed there later is a new one;
- follows a chosen goal (`request(position)`, from `POST /robots/{id}/goal`) before any other:
  toward its position even before the camera sees it, then tracked like any goal.

A new world (`choose(..., world=...)` changes: sim_robot started again, its scene empty) forgets
everything remembered.

It never switches between objects frame to frame: the goal changes only when it is reached, lost,
unreachable or replaced by a request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Point = tuple[float, float]


@dataclass(frozen=True)
class GoalSettings:
    gate_m: float = 0.015
    """A detection within this of the goal is the goal (objects closer than this are one: the
    objects are 4 cm wide, so two distinct ones are farther apart; at 30 Hz an object moving under
    0.45 m/s stays the goal)."""
    reach_tolerance_m: float = 0.002
    hold_s: float = 0.25
    lost_after_s: float = 1.0
    marker_m: float = 0.006
    """An object this close to where the loop reached (or gave up on) one is that object: it
    stands still, and its estimate is good to a few millimetres; farther, it is a new one."""
    view_radius_m: float = 0.12
    """Inside this around the view centre the camera surely sees an object (it sees about ±0.17 m)."""
    forget_after_s: float = 0.5
    unreachable_after: int = 3


@dataclass
class _Marker:
    position: Point
    unseen_since: float | None = None
    blocked: bool = False
    """An unreachable marker set because every way there collides (`report_reachable`)."""


@dataclass
class Goal:
    position: Point
    since: float
    last_seen: float
    requested: bool = False
    object_id: str | None = None
    reached_since: float | None = None
    done_at: float | None = None
    marker: _Marker | None = None
    """Its `done` marker, once done (it follows the goal while the arm stays on it)."""
    unreachable_answers: int = 0

    @property
    def status(self) -> str:
        if self.done_at is not None:
            return "done"
        return "holding" if self.reached_since is not None else "approaching"


@dataclass
class GoalSnapshot:
    goal: Goal | None
    done: list[Point] = field(default_factory=list)
    unreachable: list[Point] = field(default_factory=list)
    blocked: list[Point] = field(default_factory=list)
    """Of `unreachable`, those skipped because every solution or way there collides."""
    reached: int = 0
    skipped: int = 0


def _distance(a: Point, b: Point) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _nearest(objects: list[Point], to: Point) -> tuple[Point | None, float]:
    best, best_d = None, math.inf
    for o in objects:
        d = _distance(o, to)
        if d < best_d:
            best, best_d = o, d
    return best, best_d


class GoalSelector:
    """Not thread-safe: the loop calls it under its own lock."""

    def __init__(self, settings: GoalSettings | None = None) -> None:
        self.settings = settings or GoalSettings()
        self.goal: Goal | None = None
        self._done: list[_Marker] = []
        self._unreachable: list[_Marker] = []
        self.reached = 0
        self.skipped = 0
        self._world: str | None = None

    # ------------------------------------------------------------ requests

    def request(self, position: Point, object_id: str | None, now: float) -> None:
        """Go for this object next (it need not be in view yet)."""
        position = (float(position[0]), float(position[1]))
        # Chosen by a person: where the arm has been before does not stand in the way.
        self._done = [
            m for m in self._done if _distance(m.position, position) > self.settings.gate_m
        ]
        self._unreachable = [
            m for m in self._unreachable if _distance(m.position, position) > self.settings.gate_m
        ]
        self.goal = Goal(position, since=now, last_seen=now, requested=True, object_id=object_id)

    def clear_request(self) -> None:
        if self.goal is not None and self.goal.requested:
            self.goal = None

    def forget_near(self, position: Point) -> None:
        """The object at `position` was taken away: what was done or unreachable there is forgotten."""
        gate = self.settings.gate_m
        self._done = [m for m in self._done if _distance(m.position, position) > gate]
        self._unreachable = [m for m in self._unreachable if _distance(m.position, position) > gate]
        goal = self.goal
        # Also a goal still being held: it would otherwise be counted reached once hold_s is up
        # (the view centre stays where it was) and leave a marker for an object that is gone.
        if goal is not None and _distance(goal.position, position) <= gate:
            self.goal = None

    # ------------------------------------------------------------ one detection

    def choose(
        self, objects: list[Point], view_center: Point, now: float, world: str | None = None
    ) -> Point | None:
        """The world target to act on for this detection, or None (nothing to go for). `world`
        names the scene the detection comes from; when it changes, nothing remembered holds."""
        s = self.settings
        if world is not None and world != self._world:
            if self._world is not None:
                self._done.clear()
                self._unreachable.clear()
                self.goal = None
            self._world = world
        self._forget_cleared(self._done, objects, view_center, now)
        self._forget_cleared(self._unreachable, objects, view_center, now)
        if self.goal is not None:
            self._track(objects, view_center, now)
        if self.goal is None or self.goal.done_at is not None:
            markers = [m.position for m in (*self._done, *self._unreachable)]
            candidates = [o for o in objects if all(_distance(o, m) > s.marker_m for m in markers)]
            nearest, _ = _nearest(candidates, view_center)
            if nearest is not None:
                self.goal = Goal(nearest, since=now, last_seen=now)
        return None if self.goal is None else self.goal.position

    def _track(self, objects: list[Point], view_center: Point, now: float) -> None:
        s, goal = self.settings, self.goal
        seen, d = _nearest(objects, goal.position)
        if seen is not None and d <= s.gate_m:
            goal.position, goal.last_seen = seen, now
        elif not goal.requested and now - goal.last_seen > s.lost_after_s:
            self.goal = None  # taken away, or out of view for good
            return
        if goal.done_at is not None:
            goal.marker.position = goal.position
            return
        if _distance(view_center, goal.position) <= s.reach_tolerance_m:
            if goal.reached_since is None:
                goal.reached_since = now
            elif now - goal.reached_since >= s.hold_s:
                goal.marker = _Marker(goal.position)
                self._done.append(goal.marker)
                self.reached += 1
                goal.done_at = now
        else:
            goal.reached_since = None

    def _forget_cleared(
        self, markers: list[_Marker], objects: list[Point], view_center: Point, now: float
    ) -> None:
        s = self.settings
        for marker in list(markers):
            if any(_distance(o, marker.position) <= s.marker_m for o in objects):
                marker.unseen_since = None
            elif _distance(marker.position, view_center) <= s.view_radius_m:
                if marker.unseen_since is None:
                    marker.unseen_since = now
                elif now - marker.unseen_since >= s.forget_after_s:
                    markers.remove(marker)
            else:
                marker.unseen_since = None  # out of view: no news

    # ------------------------------------------------------------ what IK said

    def report_reachable(self, target: Point, reachable: bool, blocked: bool = False) -> None:
        """The IK's verdict on `target` (the goal when it was asked); `blocked`: not reachable
        because every solution (or the way to it) collides."""
        goal = self.goal
        if goal is None or _distance(goal.position, target) > self.settings.gate_m:
            return
        if reachable:
            goal.unreachable_answers = 0
            return
        goal.unreachable_answers += 1
        if goal.unreachable_answers >= self.settings.unreachable_after:
            self._unreachable.append(_Marker(goal.position, blocked=blocked))
            self.skipped += 1
            self.goal = None

    def snapshot(self) -> GoalSnapshot:
        return GoalSnapshot(
            goal=None if self.goal is None else Goal(**vars(self.goal)),
            done=[m.position for m in self._done],
            unreachable=[m.position for m in self._unreachable],
            blocked=[m.position for m in self._unreachable if m.blocked],
            reached=self.reached,
            skipped=self.skipped,
        )
