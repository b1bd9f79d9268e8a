"""Pure geometry of the keywords (no HTTP, no browser): points, the line, routes between objects."""

from __future__ import annotations

import math
from datetime import timedelta
from typing import Any


def parse_point(value: Any, name: str = "position") -> list[float]:
    """`[x, y]`, `(x, y)` or the string `"x, y"` → `[x, y]` as finite floats (metres)."""
    if isinstance(value, str):
        parts = [
            p for p in value.replace("[", " ").replace("]", " ").replace(",", " ").split() if p
        ]
    else:
        try:
            parts = list(value)
        except TypeError:
            raise ValueError(f"{name}: expected two numbers x, y, got {value!r}") from None
    if len(parts) != 2:
        raise ValueError(f"{name}: expected two numbers x, y, got {value!r}")
    try:
        point = [float(parts[0]), float(parts[1])]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected two numbers x, y, got {value!r}") from None
    if not all(math.isfinite(v) for v in point):
        raise ValueError(f"{name}: must be finite numbers, got {value!r}")
    return point


def positions_along_line(
    count: int, slope: float, intercept: float, x_min: float, x_max: float, margin: float = 0.0
) -> list[list[float]]:
    """`count` equidistant points (x, m·x + c) from `x_min + margin` to `x_max - margin`."""
    if count < 1:
        raise ValueError(f"count: must be at least 1, got {count}")
    lo, hi = x_min + margin, x_max - margin
    if hi < lo:
        raise ValueError(f"margin: {margin} leaves nothing of the line [{x_min}, {x_max}]")
    if count == 1:
        xs = [(lo + hi) / 2.0]
    else:
        xs = [lo + (hi - lo) * i / (count - 1) for i in range(count)]
    return [[round(x, 6), round(slope * x + intercept, 6)] for x in xs]


def route_from(
    start: list[float], positions: list[list[float]], max_step: float
) -> list[tuple[list[float], bool]]:
    """The positions in the order to visit them from `start`, with waypoints between them.

    The camera looks down from the end effector and sees only a patch of the table around it,
    so an object the arm is to reach must lie within that patch of where the arm is: the route
    starts at whichever end of `positions` is nearer to `start`, and between any two stops
    further apart than `max_step` (m) it inserts equidistant waypoints on the straight segment.
    Returns (position, is_waypoint) pairs.
    """
    if not max_step > 0:
        raise ValueError(f"max_step: must be > 0, got {max_step}")
    stops = [parse_point(p) for p in positions]
    if len(stops) > 1 and distance(start, stops[-1]) < distance(start, stops[0]):
        stops.reverse()
    route: list[tuple[list[float], bool]] = []
    previous = parse_point(start, "start")
    for stop in stops:
        n = math.ceil(distance(previous, stop) / max_step - 1e-9)
        for i in range(1, n):
            f = i / n
            route.append(
                (
                    [
                        round(previous[0] + f * (stop[0] - previous[0]), 6),
                        round(previous[1] + f * (stop[1] - previous[1]), 6),
                    ],
                    True,
                )
            )
        route.append((stop, False))
        previous = stop
    return route


def distance(a: list[float], b: list[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def object_position(state: dict, object_id: str) -> list[float] | None:
    """Where `GET /robots/{id}/state` says the object is, or None."""
    for obj in state.get("objects") or []:
        if obj.get("object_id") == object_id:
            return parse_point(obj.get("position"))
    return None


def mm(metres: float) -> str:
    return f"{metres * 1e3:.2f} mm" if math.isfinite(metres) else "unknown"


def seconds(timeout: timedelta | float) -> float:
    """Robot Framework's time (a timedelta once converted) or a number, in seconds."""
    return timeout.total_seconds() if isinstance(timeout, timedelta) else float(timeout)
