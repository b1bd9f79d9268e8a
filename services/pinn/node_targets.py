"""pinn putting the loop's joint targets on the bus itself (`IKRequest.publish_target`).

The orchestrator's IK request may ask pinn to publish the answer's joint target before it
replies: the target then goes straight to sim_robot, not back through the orchestrator first,
one hop and one process wake-up fewer on the loop's path (issue 30). pinn withholds exactly what
the orchestrator would (`services.common.loop_targets.withheld`), and two things it checks
itself, because they may change while the request travels:

- a robot held by another driver (a `keys.held_by` liveliness token, a ROS trajectory): watched
  here with history, as the orchestrator watches it, and checked right before the put;
- order: no target from an image older than the last one published for that robot (several
  loop queries may be on their way at once, answered on different Zenoh threads).

The reply then says when the target went out (`IKResponse.published_stamp`) or why not
(`withheld`), and the orchestrator does its bookkeeping from it. Runs on the Zenoh thread that
answers the loop's query; nothing here blocks (the put drops under congestion, as the
orchestrator's).
"""

from __future__ import annotations

import contextlib
import threading
import time

import zenoh

from services.common import keys, loop_targets
from services.common.holds import Holds
from services.common.messages import IKRequest, IKResponse
from services.common.runtime import ServiceRuntime


class TargetPublisher:
    """Publishes loop targets for any robot (publishers declared on first use). `close` ends it."""

    def __init__(self, session: zenoh.Session, runtime: ServiceRuntime) -> None:
        self.session = session
        self.runtime = runtime
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._last_image: dict[str, float] = {}
        self._holds = Holds()
        self._hold_sub = session.liveliness().declare_subscriber(
            keys.held_by(), self._on_hold, history=True
        )

    def close(self) -> None:
        with self._lock:
            entities = [self._hold_sub, *self._publishers.values()]
            self._publishers.clear()
        for entity in entities:
            with contextlib.suppress(Exception):  # the session may already be closing
                entity.undeclare()

    def held(self, robot: str) -> bool:
        return self._holds.holder(robot) is not None

    def _on_hold(self, sample: zenoh.Sample) -> None:
        self._holds.apply(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def publish(
        self, request: IKRequest, response: IKResponse, received: float | None = None
    ) -> None:
        """Put the target of `response` for `request` on the bus, unless the loop would not act
        on it; either way say so in `response` (`published_stamp` or `withheld`). With
        `received` (`perf_counter()` when the query came) the time from there to the put is
        recorded as the latency `loop_target_out`."""
        why = loop_targets.withheld(request, response)
        if why is None and self.held(request.robot):
            why = loop_targets.HELD
        if why is None:
            with self._lock:
                if request.image_stamp <= self._last_image.get(request.robot, float("-inf")):
                    why = loop_targets.OUT_OF_ORDER
                else:
                    self._last_image[request.robot] = request.image_stamp
        if why is not None:
            response.withheld = why
            self.runtime.count(f"loop_targets_{why}")
            return
        stamp = time.time()
        target = loop_targets.joint_target(request, response, stamp)
        self._publisher(request.robot).put(target.model_dump_json().encode())
        response.published_stamp = stamp
        self.runtime.count("loop_targets")
        if received is not None:
            self.runtime.record_latency("loop_target_out", (time.perf_counter() - received) * 1e3)

    def rehearse(self, request: IKRequest, response: IKResponse) -> None:
        """What `publish` runs up to the put, with nothing put or remembered
        (`services.pinn.warm`)."""
        loop_targets.withheld(request, response)
        self.held(request.robot)
        loop_targets.joint_target(request, response, time.time()).model_dump_json().encode()

    def _publisher(self, robot: str) -> zenoh.Publisher:
        with self._lock:
            publisher = self._publishers.get(robot)
        if publisher is not None:
            return publisher
        publisher = self.session.declare_publisher(
            keys.joint_targets(robot), express=True, priority=zenoh.Priority.INTERACTIVE_HIGH
        )
        with self._lock:
            # Two threads may have declared one at once: keep the first, drop the other.
            kept = self._publishers.setdefault(robot, publisher)
        if kept is not publisher:
            with contextlib.suppress(Exception):
                publisher.undeclare()
        return kept
