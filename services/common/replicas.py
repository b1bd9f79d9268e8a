"""Which pinn replica answers what: pure choices over the set of live replicas.

Several pinn processes may serve one stack (`make up PINN_REPLICAS=2`). Each one answers the
shared keys (`keys.PINN_IK`, ...; Zenoh's query target then picks one of them, always the same
one, measured) and its own (`keys.pinn_replica(instance, key)`). The clients choose:

- the loop sends each robot's queries to the robot's *home* replica, by rendezvous hashing over
  the live replicas: every process that knows the same live set computes the same homes, the
  queries of one robot stay on one warm process, and when a replica goes only its own robots move
  (to their next choice), when one joins only the robots it wins move to it;
- the gateway sends API work (`POST /infer`, training jobs) to a replica with the fewest robots at
  home, in turn among those: with two replicas and one robot the API never shares the loop's
  process (its GIL, its core), which is what keeps the loop's tail latency under HTTP load.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Iterable, Sequence


def _score(instance: str, robot: str) -> int:
    digest = hashlib.blake2b(f"{instance}\x00{robot}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def home(robot: str, replicas: Iterable[str]) -> str | None:
    """The replica that serves `robot`'s loop; None when no replica is alive."""
    return max(replicas, key=lambda instance: (_score(instance, robot), instance), default=None)


def homes(robots: Iterable[str], replicas: Iterable[str]) -> dict[str, int]:
    """instance → how many of `robots` have it as home (every replica listed, 0 included)."""
    live = sorted(set(replicas))
    counts = dict.fromkeys(live, 0)
    for robot in robots:
        chosen = home(robot, live)
        if chosen is not None:
            counts[chosen] += 1
    return counts


def least_loaded(robots: Sequence[str], replicas: Iterable[str]) -> list[str]:
    """The replicas with the fewest robots at home, sorted (empty when none is alive)."""
    counts = homes(robots, replicas)
    if not counts:
        return []
    fewest = min(counts.values())
    return sorted(i for i, n in counts.items() if n == fewest)


class ApiTurns:
    """Round robin over `least_loaded`: successive API requests spread over the replicas that
    serve the fewest robots (all of them when there are more replicas than robots)."""

    def __init__(self, robots: Sequence[str]) -> None:
        self.robots = list(robots)
        self._counter = itertools.count()

    def next(self, replicas: Iterable[str]) -> str | None:
        choices = least_loaded(self.robots, replicas)
        if not choices:
            return None
        return choices[next(self._counter) % len(choices)]
