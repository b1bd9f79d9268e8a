"""Who holds each robot, from the `keys.held_by` liveliness tokens (a ROS trajectory's, one per
running goal): while any token of a robot is present, the loop does not drive it.

Two processes must know the holds themselves: the orchestrator, which skips held robots'
detections, and pinn, which publishes the loop's joint targets. Each keeps a `Holds` fed by its
own liveliness subscriber (with history, so a hold that began before the process is known). No
Zenoh here.
"""

from __future__ import annotations

import threading

from services.common import keys


class Holds:
    """robot → hold id → holder; a robot is held while any of its holds is left. Thread-safe:
    Zenoh's threads apply the tokens, the loop's threads read."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holds: dict[str, dict[str, str]] = {}

    def hold(self, robot: str, hold_id: str, holder: str) -> None:
        """`holder` drives the robot from now until `release(robot, hold_id)`."""
        with self._lock:
            self._holds.setdefault(robot, {})[hold_id] = holder

    def release(self, robot: str, hold_id: str) -> None:
        with self._lock:
            self._holds.get(robot, {}).pop(hold_id, None)

    def holder(self, robot: str) -> str | None:
        """The holder of the robot (the first to take it of those holding it); None: nobody."""
        with self._lock:
            holders = self._holds.get(robot)
            return next(iter(holders.values())) if holders else None

    def apply(self, key: str, present: bool) -> tuple[str, str] | None:
        """A `keys.held_by` token's key appearing (`present`) or going: (robot, holder), the
        hold id being the key; None for a key that is not a hold's (nothing changes)."""
        parsed = keys.parse_held_by(key)
        if parsed is None:
            return None
        robot, holder = parsed
        if present:
            self.hold(robot, key, holder)
        else:
            self.release(robot, key)
        return robot, holder
