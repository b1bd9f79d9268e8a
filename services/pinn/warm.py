"""Rehearsing the loop's IK query when its detection is published, just before the query comes
(issue 30).

The loop's queries come once per camera frame (30 Hz) while an object is in view. Between two
of them pinn sleeps 33 ms, and on this kind of machine (a shared VM) that is long enough for the
CPU's caches to lose pinn's code and data: the answer that takes 22 µs back to back took 460 µs
after a 33 ms sleep (parse 125, solve 172, target JSON 58, put 71 µs), in one process with
nothing else of the stack running. Keeping the CPU busy through the sleep did not help (3 ms of
spinning before the query: 441 µs), nor did the guest's halt polling
(`/sys/module/haltpoll/parameters/guest_halt_poll_ns` 200 µs, shrinking off: no change in
`bench.loop`); running the same path once, just before, did (back to back: 103 µs).

The moment to rehearse is known without guessing: perception publishes a detection, the
orchestrator turns it into the IK query, and that query reaches pinn about half a millisecond
later. So pinn subscribes to the detections too, and on each one for a robot the loop has been
asking about (its last query between `STILL_WARM_S` and `CUE_RECENT_S` ago) it runs the robot's
last loop request once, right on the Zenoh thread that delivered the detection: the same parse,
solve and target JSON, with nothing published, counted or remembered (`IKQueries.rehearse`).
Only requests whose solve was cheap (`max_solve_ms`) are rehearsed: there the cold start is most
of the cost.

Measured with `bench.loop` (planar arm, 7 alternated runs of each, medians): the query sent →
pinn's target on the bus 0.82 → 0.64 ms, pinn's own part 0.44 → 0.29 ms, end to end p50 2.75 →
2.60 ms; pinn's idle CPU 0.3 → 1.0 % of one core (the 30 Hz detections it now receives).
Rehearsing on a timer instead, from the queries' period (a millisecond before each was due),
gained half as much (0.72 ms): the frames come 32.5, 32.5 and 35 ms apart, and a rehearsal a
millisecond or two early has partly gone cold again.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable

CUE_RECENT_S = 0.1
"""A detection cues a rehearsal only for a robot the loop asked about within this (s): three
frames after the object left the view the rehearsals stop."""
STILL_WARM_S = 0.005
"""Nor when a query came less than this ago (s): queries that close (a client at 1 kHz) keep the
path warm themselves, and a rehearsal would only take a turn from them. Not a measured gain:
under `bench.soak`'s 1 kHz queries, at its capacity on a slow day, two runs with rehearsals had
a p50 of 5.2 and 7.3 ms, two without 4.2 and 2.9, and one with this rule (so no rehearsal
there at all) 13.7 ms."""


class LoopWarmer:
    """The robots' last loop requests (`arrived`, after each reply) and the rehearsal a detection
    cues (`cue`, on the thread that delivers it)."""

    def __init__(
        self,
        rehearse: Callable[[bytes], None],
        max_solve_ms: float = 0.5,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._rehearse = rehearse
        self.max_solve_ms = max_solve_ms
        self._clock = clock
        self._lock = threading.Lock()
        self._last: dict[str, tuple[float, bytes | None]] = {}
        """robot → (when its last loop query came, its bytes; None: not to be rehearsed)."""
        self.rehearsals = 0

    def arrived(self, robot: str, raw: bytes, at: float, solve_ms: float | None) -> None:
        """A loop query for `robot` (its bytes `raw`) came at `at` (`clock()`); its solve took
        `solve_ms` (None: not solved, or not to be rehearsed)."""
        cheap = solve_ms is not None and solve_ms <= self.max_solve_ms
        with self._lock:
            self._last[robot] = (at, raw if cheap else None)

    def cue(self, robot: str) -> None:
        """A detection for `robot` was published: its loop query follows within a millisecond,
        so the last one is rehearsed here and now, if the loop has been asking for the robot
        (but not so recently that the path is still warm) and that request was cheap."""
        with self._lock:
            at, raw = self._last.get(robot, (None, None))
        if raw is None or at is None or not STILL_WARM_S <= self._clock() - at <= CUE_RECENT_S:
            return
        with contextlib.suppress(Exception):  # a rehearsal never fails the caller
            self._rehearse(raw)
        self.rehearsals += 1
