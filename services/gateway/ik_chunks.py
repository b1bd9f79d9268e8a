"""A big binary IK batch as chunks, solved on every live pinn replica at once (no Zenoh here).

`chunk_bounds(rows, chunk_rows)` cuts a batch into chunks of nearly equal size (none smaller than
about half a chunk: a tail of one row would take the single-target path and be answered by other
arithmetic than its neighbours); `run_chunks` sends them over a set of workers (the pinn
replicas), `in_flight` at a time each, and puts the answers back in order. A worker whose send
fails with a retryable error (no answer: the replica died or froze) gets no more chunks, and its
chunk goes to the others; any other error (pinn refused the batch) ends the whole run with it.
When every worker has failed with chunks left, `ChunksLost` says how many: the caller answers 503,
never a batch with a hole.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import TypeVar

T = TypeVar("T")


class ChunksLost(Exception):
    """Every worker failed; `left` chunks of `total` were not answered, `failures` says why."""

    def __init__(self, left: int, total: int, failures: dict[str, BaseException]) -> None:
        why = "; ".join(f"{w}: {e}" for w, e in failures.items())
        super().__init__(f"{left} of {total} chunks not answered: every replica failed ({why})")
        self.left = left
        self.total = total
        self.failures = failures


def chunk_bounds(rows: int, chunk_rows: int) -> list[tuple[int, int]]:
    """(start, stop) of each chunk: ceil(rows / chunk_rows) chunks of nearly equal size, in order."""
    if rows < 1 or chunk_rows < 1:
        raise ValueError(f"rows and chunk_rows must be positive, got {rows}, {chunk_rows}")
    n = -(-rows // chunk_rows)
    base, extra = divmod(rows, n)
    out = []
    start = 0
    for i in range(n):
        stop = start + base + (1 if i < extra else 0)
        out.append((start, stop))
        start = stop
    return out


def run_chunks(
    n_chunks: int,
    workers: Sequence[str],
    send: Callable[[str, int], T],
    *,
    in_flight: int = 2,
    retryable: tuple[type[BaseException], ...] = (),
) -> tuple[list[T], list[str]]:
    """(answer of each chunk in order, the worker that answered each): `send(worker, i)` for
    every chunk i, on `in_flight` threads per worker. See the module doc for failures."""
    if not workers:
        raise ValueError("no worker to send the chunks to")
    if n_chunks < 1:
        return [], []
    cond = threading.Condition()
    pending: deque[int] = deque(range(n_chunks))
    results: list[T | None] = [None] * n_chunks
    answered_by: list[str] = [""] * n_chunks
    state: dict = {"remaining": n_chunks, "error": None}
    dead: dict[str, BaseException] = {}
    everyone = set(workers)

    def loop(worker: str) -> None:
        while True:
            with cond:
                while (
                    not pending
                    and state["remaining"] > 0
                    and state["error"] is None
                    and worker not in dead
                ):
                    cond.wait()
                if state["error"] is not None or state["remaining"] == 0 or worker in dead:
                    return
                i = pending.popleft()
            try:
                answer = send(worker, i)
            except retryable as exc:
                with cond:
                    dead.setdefault(worker, exc)
                    pending.appendleft(i)
                    if everyone <= dead.keys() and state["error"] is None:
                        state["error"] = ChunksLost(len(pending), n_chunks, dict(dead))
                    cond.notify_all()
                return
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                with cond:
                    if state["error"] is None:
                        state["error"] = exc
                    cond.notify_all()
                return
            with cond:
                results[i] = answer
                answered_by[i] = worker
                state["remaining"] -= 1
                cond.notify_all()

    threads = [
        threading.Thread(target=loop, args=(w,), name=f"ik-chunks-{w}", daemon=True)
        for _ in range(max(1, in_flight))
        for w in workers
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if state["error"] is not None:
        raise state["error"]
    return results, answered_by  # type: ignore[return-value]  # every one answered
