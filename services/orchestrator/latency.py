"""Per-stage latency of the loop: bounded samples per stage, p50/p99 on demand.

The stages follow one camera image through the loop (stamps from `ImageHeader`/`Detection`):

| stage | from → to |
|---|---|
| render | render started → image stamp (render finished) |
| image_transport | image stamp → perception received it |
| detection | perception received → detection done |
| detection_transport | detection done → the orchestrator received it |
| queue | the orchestrator received it → the loop took it up |
| ik | IK query sent → answer received (Zenoh round trip + solve) |
| ik_target | IK query sent → pinn put the joint target on the bus (direct targets) |
| publish | answer received → joint target put on the bus (the orchestrator publishing it) |
| end_to_end | image stamp → joint target put on the bus (by pinn or by the orchestrator) |
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable

STAGES = (
    "render",
    "image_transport",
    "detection",
    "detection_transport",
    "queue",
    "ik",
    "ik_target",
    "publish",
    "end_to_end",
)

DEFAULT_SAMPLES = 4096


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-quantile (0..1) of sorted values, linear between the two nearest ranks."""
    if not sorted_values:
        return math.nan
    pos = q * (len(sorted_values) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


class LatencyTracker:
    """Thread-safe bounded latency samples (milliseconds) by stage, each with the time it was taken."""

    def __init__(
        self, max_samples: int = DEFAULT_SAMPLES, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self._max = max_samples
        self._clock = clock
        self._lock = threading.Lock()
        self._samples: dict[str, deque[tuple[float, float]]] = {}
        self._counts: dict[str, int] = {}

    def record(self, stage: str, ms: float) -> None:
        if not math.isfinite(ms):
            return
        now = self._clock()
        with self._lock:
            self._samples.setdefault(stage, deque(maxlen=self._max)).append((now, ms))
            self._counts[stage] = self._counts.get(stage, 0) + 1

    def samples(self, stage: str, window_s: float | None = None) -> list[float]:
        """The stage's samples, oldest first; only those of the last `window_s` seconds if given."""
        since = -math.inf if window_s is None else self._clock() - window_s
        with self._lock:
            return [ms for t, ms in self._samples.get(stage, ()) if t >= since]

    def summary(self, window_s: float | None = None) -> dict[str, dict[str, float]]:
        """{stage: {"p50", "p99", "count"}} in ms. Without a window: over the samples kept, and
        count is the total ever seen; with one: over the last `window_s` seconds, count in it."""
        since = -math.inf if window_s is None else self._clock() - window_s
        with self._lock:
            snapshot = {
                stage: sorted(ms for t, ms in v if t >= since) for stage, v in self._samples.items()
            }
            counts = (
                dict(self._counts) if window_s is None else {k: len(v) for k, v in snapshot.items()}
            )
        order = [s for s in STAGES if snapshot.get(s)] + sorted(
            s for s in snapshot if s not in STAGES and snapshot[s]
        )
        return {
            stage: {
                "p50": percentile(snapshot[stage], 0.50),
                "p99": percentile(snapshot[stage], 0.99),
                "count": counts[stage],
            }
            for stage in order
        }

    def reset(self) -> None:
        with self._lock:
            self._samples.clear()
            self._counts.clear()
