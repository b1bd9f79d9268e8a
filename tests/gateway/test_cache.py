"""The gateway's read cache, pure: fresh values are reused, old ones and writes ask again."""

from __future__ import annotations

import threading
import time

import pytest

from services.gateway.cache import TtlCache


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_a_fresh_value_is_reused_and_an_old_one_fetched_again():
    clock, calls = Clock(), []
    cache = TtlCache(0.05, clock)

    def fetch():
        calls.append(clock.t)
        return len(calls)

    assert cache.get("scene", fetch) == 1
    clock.t = 0.04
    assert cache.get("scene", fetch) == 1
    clock.t = 0.06
    assert cache.get("scene", fetch) == 2
    assert cache.get("other", fetch) == 3  # keys apart


def test_an_invalidated_key_is_fetched_again_and_a_racing_read_is_not_kept():
    clock = Clock()
    cache = TtlCache(10.0, clock)
    assert cache.get("k", lambda: "before") == "before"
    cache.invalidate("k")
    # A read that began before a write and ends after it: returned, not kept.
    assert cache.get("k", lambda: (cache.invalidate("k"), "stale")[1]) == "stale"
    assert cache.get("k", lambda: "after") == "after"


def test_errors_are_not_cached():
    cache = TtlCache(10.0, Clock())
    with pytest.raises(RuntimeError):
        cache.get("k", lambda: (_ for _ in ()).throw(RuntimeError("down")))
    assert cache.get("k", lambda: "up") == "up"


def test_concurrent_misses_share_one_fetch():
    cache = TtlCache(10.0)
    calls = []
    start = threading.Barrier(8)

    def fetch():
        calls.append(1)
        time.sleep(0.05)
        return "v"

    def read():
        start.wait()
        assert cache.get("k", fetch) == "v"

    threads = [threading.Thread(target=read) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(5)
    assert len(calls) == 1


def test_a_zero_age_asks_every_time():
    cache, calls = TtlCache(0.0), []
    for _ in range(3):
        cache.get("k", lambda: calls.append(1))
    assert len(calls) == 3
