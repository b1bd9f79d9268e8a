"""Answers computed ahead of the request: the pinn service's half of the loop's latency budget.

Every detection goes to the orchestrator and, on the same publication, to the pinn service. The
orchestrator turns it into an IK request (the largest object's world position by paper eq. 9–10
at the image-time joints) and queries pinn for it. Pinn, woken by the same detection, computes
that very request's answer meanwhile and publishes it (`IKAhead` on `keys.pinn_ik_ahead`): the
orchestrator takes whichever comes first, this answer or its query's reply. On this machine each
hop between idle processes costs about 0.4 ms of wake-up, so the query's round trip (two hops)
is the loop's largest stage; the published answer takes one hop, in parallel with the
orchestrator's own. The answer is also kept here, so the query (sent all the same, the fallback)
is answered without solving again.

Correctness never depends on the guess: an answer is served only for a request equal to the one
it was computed for (robot, world targets, joints — bit for bit — and the model); any other
request, or one that arrives before the guess has started, is solved as usual. A request that
arrives while its answer is being computed waits for it (at most `wait_s`) rather than solving it
a second time on the other core.

No Zenoh here; `PinnNode` wires it.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable

from services.common.messages import IKRequest, IKResponse

CAPACITY = 32
"""Answers kept (a few camera frames of every robot); the oldest go first."""


def fingerprint(request: IKRequest, model_id: str) -> Hashable:
    """The request's question and the model that answers it."""
    return (request.question(), model_id)


class _Entry:
    __slots__ = ("done", "fingerprint", "response")

    def __init__(self) -> None:
        self.done = threading.Event()
        self.fingerprint: Hashable = None
        self.response: IKResponse | None = None


class PrefetchCache:
    """Answers by (robot, trace id); thread-safe."""

    def __init__(self, capacity: int = CAPACITY) -> None:
        self.capacity = capacity
        self._lock = threading.Lock()
        self._entries: OrderedDict[tuple[str, str], _Entry] = OrderedDict()

    def begin(self, key: tuple[str, str]) -> bool:
        """Claim `key` for computing; False if it is already claimed (a repeated detection)."""
        with self._lock:
            if key in self._entries:
                return False
            self._entries[key] = _Entry()
            while len(self._entries) > self.capacity:
                self._entries.popitem(last=False)
            return True

    def put(self, key: tuple[str, str], fp: Hashable, response: IKResponse | None) -> None:
        """The answer for `key` (None: none could be computed; waiting requests then solve)."""
        with self._lock:
            entry = self._entries.get(key)
        if entry is None:
            return
        entry.fingerprint, entry.response = fp, response
        entry.done.set()

    def take(self, key: tuple[str, str], fp: Hashable, wait_s: float) -> IKResponse | None:
        """The answer computed for `key` if it answers `fp`, waiting up to `wait_s` for one in
        progress; None otherwise (the caller solves). Each answer is served once."""
        with self._lock:
            entry = self._entries.get(key)
        if entry is None or not entry.done.wait(wait_s):
            return None
        with self._lock:
            self._entries.pop(key, None)
        if entry.fingerprint != fp or entry.response is None:
            return None
        return entry.response
