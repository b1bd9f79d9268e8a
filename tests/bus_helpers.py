"""Bus helpers shared by the end-to-end tiers: a joint-state recorder and a query that fails loud."""

from __future__ import annotations

import json
import os
import shutil
import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from services.common import keys
from services.common.messages import JointState, ServiceStats
from services.common.settings import ServiceSettings


class JointStates:
    """The newest joint states of arm0 (survives restarts of sim_robot: a subscriber, not a link)."""

    def __init__(self, session, keep: int = 3000) -> None:
        self.latest: JointState | None = None
        self.history: list[JointState] = []
        self._keep = keep
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.joint_states("arm0"), self._on)

    def _on(self, sample) -> None:
        try:
            state = JointState.model_validate_json(sample.payload.to_bytes())
        except ValueError:
            return  # a hostile payload some test published on purpose
        with self._lock:
            self.latest = state
            self.history.append(state)
            del self.history[: -self._keep]

    def since(self, t: float) -> list[JointState]:
        with self._lock:
            return [s for s in self.history if s.stamp >= t]

    def close(self) -> None:
        self._sub.undeclare()


def ask(bus, key: str, body: dict | None = None, timeout: float = 5.0) -> bytes:
    """The first reply's payload; AssertionError naming the key on an error reply or none."""
    for reply in bus.get(key, payload=json.dumps(body or {}).encode(), timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise AssertionError(f"{key}: {reply.err.payload.to_bytes()!r}")
    raise AssertionError(f"no reply on {key}")


def stats(bus, service: str) -> ServiceStats:
    return ServiceStats.model_validate_json(ask(bus, keys.stats(service, "0")))


# ---------------------------------------------------------------- the fault tiers' common parts


class JointTargets:
    """The valid JointTargets of arm0 seen on the bus (hostile payloads some test publishes on
    the same key are not counted), with the wall time each arrived."""

    def __init__(self, session) -> None:
        from services.common.messages import JointTarget

        self._model = JointTarget
        self.arrivals: list[float] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.joint_targets("arm0"), self._on)

    def _on(self, sample) -> None:
        try:
            self._model.model_validate_json(sample.payload.to_bytes())
        except ValueError:
            return
        now = time.time()
        with self._lock:
            self.arrivals.append(now)
            del self.arrivals[:-20_000]

    def count_between(self, t0: float, t1: float) -> int:
        with self._lock:
            return sum(1 for t in self.arrivals if t0 <= t < t1)

    def close(self) -> None:
        self._sub.undeclare()


def stack_session_settings(stack, mode: str = "client") -> ServiceSettings:
    """Settings for a session on `stack`'s router: a client, or a peer ("peer"), which talks to the
    services directly once the router has introduced them and so still hears them while it is down."""
    if mode == "peer":
        return ServiceSettings(
            zenoh_mode="peer",
            zenoh_connect=[stack.router_endpoint],
            zenoh_listen=["tcp/127.0.0.1:0"],
        )
    return ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])


SMALL_HOSTILE = [
    os.urandom(256),
    b"\xff\xfe\x00garbage",
    b"",
    b"null",
    b"[]",
    b'{"stamp": NaN, "position": [NaN, Infinity]}',
    b'{"stamp": "soon", "position": "up", "objects": 7, "targets": {"a": 1}}',
    b'{"targets": [[1e999, 0]], "robot": 5}',
]
"""Payloads no service may accept on any key: bytes, bad UTF-8, empty, JSON of the wrong type, NaN."""
HUGE_JSON = b'{"objects": "' + b"a" * 9_000_000 + b'", "targets": [[0.5, 0.3]]}'
"""~9 MB of JSON that is almost a message."""


def try_ask(bus, key: str, body: dict | None = None, timeout: float = 2.0) -> bytes | None:
    try:
        return ask(bus, key, body, timeout)
    except Exception:  # noqa: BLE001 - not there (yet): the caller polls
        return None


def alive_services(bus) -> set[str]:
    return {
        str(r.ok.key_expr).split("/")[2]
        for r in bus.liveliness().get(keys.alive(), timeout=2)
        if r.ok
    }


def http_status(client, path: str) -> int:
    import httpx

    try:
        return client.get(path).status_code
    except httpx.HTTPError:
        return 0


def readyz(client) -> tuple[int, list[str]]:
    import httpx

    try:
        r = client.get("/readyz")
        return r.status_code, r.json().get("missing", [])
    except (httpx.HTTPError, ValueError):
        return 0, []


def ee_error(state, target) -> float:
    import math

    import numpy as np

    from services.kinematics.planar2r import Planar2R

    if state is None:
        return math.inf
    return float(np.linalg.norm(Planar2R().fk(np.asarray(state.position)) - np.asarray(target)))


MID_REACH_M = 0.65
REACH_TOL_M = 0.002


def place_in_view(bus, relative=(0.06, 0.04), timeout: float = 2.0):
    """An object at `relative` (camera frame) from the arm's current pose, alone in the scene;
    None if sim does not answer."""
    import numpy as np

    from services.common.messages import SceneObject, SceneState
    from services.kinematics.planar2r import Planar2R

    raw = try_ask(bus, keys.scene("arm0", "state"), timeout=timeout)
    if raw is None:
        return None
    scene = SceneState.model_validate_json(raw)
    for o in scene.objects:  # one object in view at a time
        try_ask(bus, keys.scene("arm0", "remove"), {"object_id": o.object_id})
    # Of the four mirror images of `relative`, the one nearest mid-reach: placements relative to
    # the current pose would otherwise walk the arm out to the edge of its workspace (0.9 m).
    arm = Planar2R()
    q = np.asarray(scene.joint_positions)
    x, y = relative
    candidates = [
        arm.camera_to_world(np.asarray(c), q) for c in ((x, y), (-x, y), (x, -y), (-x, -y))
    ]
    world = min(candidates, key=lambda w: abs(float(np.linalg.norm(w)) - MID_REACH_M))
    raw = try_ask(bus, keys.scene("arm0", "place"), {"position": world.tolist()}, timeout=timeout)
    return None if raw is None else SceneObject.model_validate_json(raw)


def remove(bus, obj) -> None:
    if obj is not None:
        try_ask(bus, keys.scene("arm0", "remove"), {"object_id": obj.object_id})


def reach_new_object(bus, states: JointStates, relative, timeout: float, what: str):
    """Place an object in view (retrying until sim answers) and wait until the arm is on it."""
    from tests.conftest import wait_until

    deadline = time.monotonic() + timeout
    obj = wait_until(
        lambda: place_in_view(bus, relative),
        timeout=timeout,
        interval=0.2,
        what=f"placing an object ({what})",
    )
    remaining = max(1.0, deadline - time.monotonic())
    try:
        wait_until(
            lambda: ee_error(states.latest, obj.position) < REACH_TOL_M,
            timeout=remaining,
            interval=0.02,
            what=f"reach within 2 mm ({what})",
        )
    except AssertionError as exc:
        # What the loop thought meanwhile, for the failure's message.
        loop = try_ask(bus, keys.loop("arm0", "state"))
        raise AssertionError(
            f"{exc}; object {obj.object_id} at {obj.position}; the loop: {loop[:3000] if loop else 'no answer'}"
        ) from None
    return obj


FAULT_STACK_ENV = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500",
    "PINNBOT_GATEWAY_READY_DEBOUNCE_S": "0.5",
}
"""What every fault tier's stack runs with: a quick first model, /readyz flips within 0.5 s."""


@contextmanager
def fault_stack(
    tmp_path_factory,
    name: str,
    env: dict[str, str],
    ready_timeout: float = 180,
    times: dict[str, list[float]] | None = None,
    times_title: str = "times (s)",
    pinn_replicas: int = 1,
):
    """An EmbeddedStack on free ports with a fresh data dir (and logs beside it). It starts from
    the registry an earlier module of the session left as `pinn-registry-seed` when there is one
    (copied: read only), and leaves its own as that seed otherwise, so that only the first stack
    of a session trains pinn's default model. On the way out it prints the median of each list
    in `times` (what the module's tests measured), whatever happened."""
    from services.stack.stack import EmbeddedStack
    from tests.conftest import free_port

    seed = tmp_path_factory.getbasetemp() / "pinn-registry-seed"
    root = tmp_path_factory.mktemp(name)
    data = root / "data"
    if (seed / "deployments.json").exists():
        shutil.copytree(seed, data / "models")
    stack = EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=data,
        log_dir=root / "logs",
        env=env,
        pinn_replicas=pinn_replicas,
    )
    try:
        stack.start()
        stack.wait_ready(timeout=ready_timeout)
        if not seed.exists() and (data / "models" / "deployments.json").exists():
            partial = seed.with_name(f"{seed.name}.{name}.partial")
            shutil.copytree(data / "models", partial, ignore=shutil.ignore_patterns(".tmp-*"))
            try:
                partial.rename(seed)
            except OSError:
                shutil.rmtree(partial, ignore_errors=True)
        yield stack
    finally:
        stack.stop()
        if times:
            print(
                f"\n{times_title}:",
                {
                    k: f"median {statistics.median(v):.2f} of {[round(x, 2) for x in v]}"
                    for k, v in times.items()
                },
            )


def _stat_fields(pid: int | str) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name (state first); None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()
    except OSError:
        return None


def _live_processes() -> Iterator[tuple[int, list[str]]]:
    """(pid, stat fields) of every process running now (zombies left out), read from /proc."""
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (fields := _stat_fields(entry)) is not None and fields[0] != "Z":
            yield int(entry), fields


def proc_alive(pid: int) -> bool:
    """True if `pid` runs (a zombie does not)."""
    fields = _stat_fields(pid)
    return fields is not None and fields[0] != "Z"


def processes_in_groups(pgids: set[int]) -> dict[int, int]:
    """Live processes (pid → pgid) whose process group is one of `pgids`, read from /proc."""
    return {pid: int(fields[3]) for pid, fields in _live_processes() if int(fields[3]) in pgids}


def children_of(pid: int) -> list[int]:
    return [child for child, fields in _live_processes() if int(fields[1]) == pid]
