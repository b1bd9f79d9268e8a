"""The loop and a ROS trajectory do not fight, on the real stack (router, pinn, sim_robot in
PyBullet DIRECT, perception, orchestrator, gateway and the ROS 2 bridge, all processes on free
loopback ports): with the loop driving the arm onto an object in view, a FollowJointTrajectory
goal (sent as rmw_zenoh_cpp's action client sends it, `ros_client.py`) is accepted, the loop's
state says it is held by the ROS trajectory while it runs and it publishes no joint target
meanwhile, the arm follows the trajectory, and once the result is in the loop drives again."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from services.common import keys
from services.common.messages import JointTarget, LoopState
from services.ros2_bridge.action import HOLD_GRACE_S, TRACE
from services.ros2_bridge.wire import Codec
from services.stack.stack import SERVICES, EmbeddedStack
from tests.bus_helpers import FAULT_STACK_ENV, ask, reach_new_object, remove
from tests.conftest import free_port, wait_until
from tests.ros2_bridge.ros_client import ActionClient

# Serial (alone, after the parallel tier): the hold reaches the orchestrator as a liveliness token,
# and on a loaded machine it may arrive after the bridge's 0.25 s grace (HOLD_GRACE_S).
pytestmark = [pytest.mark.e2e, pytest.mark.serial, pytest.mark.timeout(240)]

ACTION = "/joint_trajectory_controller/follow_joint_trajectory"  # one robot bridged: at the root
JOINTS = ["joint1", "joint2"]
OFFSETS = [(0.4, 0.15, -0.10), (0.8, 0.30, -0.20), (1.2, 0.35, -0.10), (1.6, 0.20, 0.0)]
OFFSETS += [(2.0, 0.10, 0.10)]
"""Five points over 2 s: (time from start, joint1 and joint2 from where the arm is)."""


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e-hold")
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=dict(FAULT_STACK_ENV),
        services=(*SERVICES, "ros2_bridge"),
    ) as s:
        s.wait_ready(timeout=180)
        yield s


class Targets:
    """Every joint target of arm0, with when it came."""

    def __init__(self, bus) -> None:
        self.seen: list[tuple[float, JointTarget]] = []
        self._lock = threading.Lock()
        self._sub = bus.declare_subscriber(keys.joint_targets("arm0"), self._on)

    def _on(self, sample) -> None:
        target = JointTarget.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.seen.append((time.monotonic(), target))

    def loops(self, t0: float, t1: float = float("inf")) -> list[JointTarget]:
        """The loop's targets (not the action's) that came between t0 and t1."""
        with self._lock:
            return [t for at, t in self.seen if t0 <= at <= t1 and not t.trace_id.startswith(TRACE)]


def loop_state(bus) -> LoopState:
    return LoopState.model_validate_json(ask(bus, keys.loop("arm0", "state")))


def test_the_loop_holds_off_while_a_ros_trajectory_runs_and_resumes_after(
    stack, bus, states, api
) -> None:
    targets = Targets(bus)
    obj = reach_new_object(bus, states, (0.06, 0.04), timeout=30, what="the loop driving")
    assert targets.loops(0.0), "the loop published the targets that reached the object"
    assert loop_state(bus).held_by is None

    client = ActionClient(bus, Codec("jazzy"), ACTION)
    q0 = np.asarray(states.latest.position)
    points = [(t, [q0[0] + a, q0[1] + b]) for t, a, b in OFFSETS]

    def send():
        try:
            return client.send(client.goal(JOINTS, points))
        except Exception:  # noqa: BLE001 - queue.Empty: the action not discovered yet
            return None

    gid, sent = wait_until(send, timeout=20, what="the goal answered")
    accepted_at, began = time.monotonic(), time.time()
    assert sent.accepted  # the loop drives, yet the goal is taken: the loop yields
    results = client.result(gid)

    # While it runs the loop says it is held, over the bus and through the gateway.
    state = wait_until(
        lambda: (s := loop_state(bus)).held_by == "ros_trajectory" and s, timeout=1.5, what="held"
    )
    held_before = state.outcomes.get("held", 0)
    shown = wait_until(
        lambda: (body := api.get("/robots/arm0/state").json())["held_by"] and body,
        timeout=1.5,
        what="held_by in GET /robots/arm0/state",
    )
    assert shown["held_by"] == "ros_trajectory"

    body, _, _ = results.get(timeout=15)
    assert body.status == 4 and body.result.error_code == 0, body.result.error_string  # SUCCEEDED

    # The arm followed the points (the sim's joint state nearest each point's time), and ended
    # on the last one.
    history = states.since(began - 0.1)
    errors = []
    for t, p in points:
        near = min(history, key=lambda s: abs(s.stamp - (began + t)))
        errors.append(float(np.max(np.abs(np.asarray(near.position) - p))))
    assert max(errors) <= 0.01, errors  # issue 27's goal, at each point's time
    final = np.asarray(states.latest.position)
    assert np.max(np.abs(final - points[-1][1])) <= 0.01, (final, points[-1])

    # While the trajectory ran the loop published nothing, and counted the detections it skipped.
    # The window keeps a quarter second from each end beyond the bridge's grace: the token reaches
    # the orchestrator some time after the goal starts, the goal may start before its acceptance
    # reaches this client, and the bridge releases the hold as the goal ends, before the result
    # arrives here. (One loop target near an end was seen in about one run of five.)
    settle = 0.25
    during = targets.loops(
        accepted_at + HOLD_GRACE_S + settle, accepted_at + OFFSETS[-1][0] - settle
    )
    assert not during, [(round(at - accepted_at, 3), t) for at, t in targets.seen if t in during]
    after = wait_until(
        lambda: (s := loop_state(bus)).held_by is None and s, timeout=2, what="the hold released"
    )
    assert after.outcomes.get("held", 0) > held_before
    wait_until(
        lambda: api.get("/robots/arm0/state").json()["held_by"] is None,
        timeout=2,
        what="released in GET /robots/arm0/state",
    )

    # And the loop drives again: a new object in view is reached by its targets.
    remove(bus, obj)
    resumed = time.monotonic()
    obj = reach_new_object(bus, states, (0.05, -0.03), timeout=30, what="the loop resumed")
    remove(bus, obj)
    assert targets.loops(resumed)
    assert loop_state(bus).held_by is None
