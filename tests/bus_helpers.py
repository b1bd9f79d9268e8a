"""Bus helpers shared by the end-to-end tiers: a joint-state recorder and a query that fails loud."""

from __future__ import annotations

import json
import threading

from services.common import keys
from services.common.messages import JointState, ServiceStats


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
