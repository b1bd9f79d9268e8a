"""`services.gateway.ik_chunks`: a big batch's chunks over several workers, in order; a worker
that fails gets no more and its chunk goes to another; none left: ChunksLost, never a hole."""

from __future__ import annotations

import itertools
import threading
import time

import pytest

from services.gateway.ik_chunks import ChunksLost, chunk_bounds, run_chunks


class Gone(Exception):
    pass


def test_chunk_bounds_cover_every_row_once_in_nearly_equal_chunks():
    for rows, size in ((1, 10), (10, 10), (11, 10), (1_048_576, 65_536), (100_001, 16_384)):
        bounds = chunk_bounds(rows, size)
        assert bounds[0][0] == 0 and bounds[-1][1] == rows
        assert all(a[1] == b[0] for a, b in itertools.pairwise(bounds))
        sizes = [b - a for a, b in bounds]
        assert max(sizes) <= size and max(sizes) - min(sizes) <= 1
    assert chunk_bounds(11, 10) == [(0, 6), (6, 11)]  # no tail of one row
    with pytest.raises(ValueError):
        chunk_bounds(0, 10)


def test_every_worker_gets_chunks_and_the_answers_come_back_in_order():
    seen: dict[str, int] = {}
    lock = threading.Lock()

    def send(worker: str, i: int) -> int:
        time.sleep(0.002)
        with lock:
            seen[worker] = seen.get(worker, 0) + 1
        return i * 10

    answers, by = run_chunks(40, ["a", "b"], send, in_flight=2)
    assert answers == [i * 10 for i in range(40)]
    assert set(by) == {"a", "b"} and seen["a"] > 5 and seen["b"] > 5


def test_a_worker_failing_mid_batch_has_its_chunks_answered_by_another():
    def send(worker: str, i: int) -> tuple[str, int]:
        if worker == "dying" and i >= 3:
            raise Gone("no answer")
        time.sleep(0.001)
        return worker, i

    answers, by = run_chunks(30, ["dying", "healthy"], send, in_flight=2, retryable=(Gone,))
    assert [i for _, i in answers] == list(range(30))
    assert all(w == "healthy" for w, i in answers if i >= 3)
    assert by.count("healthy") >= 27


def test_every_worker_failing_is_chunks_lost_not_a_partial_answer():
    def send(worker: str, i: int) -> int:
        if i >= 4:
            raise Gone(f"{worker} gone")
        return i

    with pytest.raises(ChunksLost) as caught:
        run_chunks(10, ["a", "b"], send, in_flight=1, retryable=(Gone,))
    assert caught.value.total == 10 and caught.value.left >= 1
    assert set(caught.value.failures) == {"a", "b"}


def test_another_error_ends_the_run_with_it():
    def send(worker: str, i: int) -> int:
        if i == 5:
            raise ValueError("x: refused")
        return i

    with pytest.raises(ValueError, match="refused"):
        run_chunks(20, ["a", "b"], send, retryable=(Gone,))
