"""A small time-to-live cache for the gateway's reads of the loop's processes. Pure: no transport.

`GET /robots/{id}/state` asks sim_robot (the scene) and the orchestrator (the loop's state): both
are processes of the loop. Served from here, any number of HTTP clients cost those processes at
most one query per `max_age_s` per robot: the gateway absorbs the load, the loop does not feel it.
Concurrent misses of one key wait for a single query (no stampede); errors are not cached; a
value fetched while the key was invalidated (a write raced the read) is returned but not kept.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

T = TypeVar("T")


class TtlCache(Generic[T]):
    def __init__(self, max_age_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.max_age_s = max_age_s
        self._clock = clock
        self._lock = threading.Lock()
        self._values: dict[Hashable, tuple[float, T]] = {}
        self._fetching: dict[Hashable, threading.Lock] = {}
        self._generation: dict[Hashable, int] = {}
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, fetch: Callable[[], T]) -> T:
        """The cached value of `key` if younger than `max_age_s`, else `fetch()` (its errors propagate)."""
        if self.max_age_s <= 0:
            return fetch()
        value = self._fresh(key)
        if value is not None:
            return value[1]
        with self._lock:
            gate = self._fetching.setdefault(key, threading.Lock())
        with gate:  # one fetch per key at a time; the others then find it fresh
            value = self._fresh(key)
            if value is not None:
                return value[1]
            with self._lock:
                self.misses += 1
                generation = self._generation.get(key, 0)
            fetched = fetch()
            with self._lock:
                if self._generation.get(key, 0) == generation:
                    self._values[key] = (self._clock(), fetched)
            return fetched

    def _fresh(self, key: Hashable) -> tuple[float, T] | None:
        with self._lock:
            entry = self._values.get(key)
            if entry is not None and self._clock() - entry[0] < self.max_age_s:
                self.hits += 1
                return entry
        return None

    def invalidate(self, key: Hashable) -> None:
        """After a write: the next read asks again, and a read under way is not kept."""
        with self._lock:
            self._values.pop(key, None)
            self._generation[key] = self._generation.get(key, 0) + 1
