"""Keywords: a cell's obstacles — declare and remove them through the API (`POST`/`DELETE
/robots/{id}/obstacles`) and check what the console draws of them, and of the objects the loop
reports blocked, by the pixels of its top view.

The checks read the canvas: each kind of mark has a colour of its own (`window.pinnbot.colours`),
so an obstacle is drawn where its footprint's inner points have the obstacle colour, and gone
when none has. The browser is SeleniumLibrary's (the suite imports it beside this library);
outside Robot (a pytest with its own Selenium driver) pass `driver`, a callable that returns the
WebDriver.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import timedelta
from typing import Any

from robot.api import logger
from robot.api.deco import keyword

from .context import Component, LibraryContext

POLL_S = 0.1
COLOUR_TOLERANCE = 3
"""Per channel (0–255): the fills are opaque, so their inner pixels are the colour itself."""

# Inner points of a footprint (the centre, and 40 % and 80 % of the way to its rim or to each of
# its corners: a footprint is convex), in canvas pixels, and the colour of each.
SAMPLE_JS = """
const [footprint, key, tolerance] = arguments, app = window.pinnbot;
const ctx = document.querySelector('#table').getContext('2d');
let centre, rim;
if (footprint.kind === 'circle') {
  centre = footprint.centre;
  rim = [...Array(8).keys()].map(i => [centre[0] + footprint.radius * Math.cos(i * Math.PI / 4),
                                      centre[1] + footprint.radius * Math.sin(i * Math.PI / 4)]);
} else {
  const n = footprint.points.length;
  centre = footprint.points.reduce(([a, b], [x, y]) => [a + x / n, b + y / n], [0, 0]);
  rim = footprint.points;
}
const points = [centre];
for (const [x, y] of rim) for (const f of [0.4, 0.8]) points.push([centre[0] + f * (x - centre[0]), centre[1] + f * (y - centre[1])]);
const want = app.colours[key].match(/[0-9a-f]{2}/gi).map(h => parseInt(h, 16));
return points.filter(([x, y]) => {
  const [px, py] = app.worldToCanvas(x, y);
  const d = ctx.getImageData(Math.floor(px), Math.floor(py), 1, 1).data;
  return d[3] === 255 && want.every((v, i) => Math.abs(d[i] - v) <= tolerance);
}).length / points.length;
"""
# Whether a pixel of the colour is within `radius` canvas pixels of a table point.
NEAR_JS = """
const [x, y, key, radius, tolerance] = arguments, app = window.pinnbot;
const ctx = document.querySelector('#table').getContext('2d');
const [px, py] = app.worldToCanvas(x, y), size = 2 * radius + 1;
const d = ctx.getImageData(Math.round(px) - radius, Math.round(py) - radius, size, size).data;
const want = app.colours[key].match(/[0-9a-f]{2}/gi).map(h => parseInt(h, 16));
for (let i = 0; i < d.length; i += 4) {
  if (d[i + 3] === 255 && want.every((v, j) => Math.abs(d[i + j] - v) <= tolerance)) return true;
}
return false;
"""


class ObstacleError(AssertionError):
    pass


def _numbers(value: Any, name: str, count: int | None = None) -> list[float] | None:
    """`[x, y, z]`, a tuple, or the string `"x, y, z"` (or JSON) → floats; None stays None."""
    if value is None or value == "":
        return None
    if isinstance(value, str):
        value = value.replace("[", " ").replace("]", " ").replace(",", " ").split()
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers, got {value!r}") from None
    if count is not None and len(out) != count:
        raise ValueError(f"{name}: expected {count} numbers, got {value!r}")
    return out


def _seconds(timeout: timedelta | float | str) -> float:
    if isinstance(timeout, timedelta):
        return timeout.total_seconds()
    return float(str(timeout).removesuffix("s").strip())


class ObstacleKeywords(Component):
    def __init__(self, ctx: LibraryContext, driver: Callable[[], Any] | None = None) -> None:
        super().__init__(ctx)
        self._driver_source = driver
        self._footprints: dict[str, dict] = {}
        """obstacle id → its footprint as the page last drew it (to check it gone after)."""

    @property
    def _driver(self):
        if self._driver_source is not None:
            return self._driver_source()
        from robot.libraries.BuiltIn import BuiltIn

        return BuiltIn().get_library_instance("SeleniumLibrary").driver

    def _js(self, script: str, *args: Any) -> Any:
        return self._driver.execute_script(script, *args)

    def _wait(self, what: str, probe, timeout: timedelta | float | str) -> Any:
        deadline = time.monotonic() + _seconds(timeout)
        while True:
            last = probe()
            if last:
                return last
            if time.monotonic() > deadline:
                raise ObstacleError(
                    f"the console did not show {what} within {_seconds(timeout):g} s"
                )
            time.sleep(POLL_S)

    # ------------------------------------------------------------ the API

    @keyword("Declare Obstacle")
    def declare_obstacle(
        self,
        shape: str,
        position: Any,
        size: Any = None,
        radius: float | None = None,
        height: float | None = None,
        orientation: Any = None,
        robot_id: str = "arm0",
    ) -> str:
        """``POST /robots/{robot_id}/obstacles``: a ``box`` of full extents ``size`` (m), a ``sphere``
        of ``radius``, a ``cylinder`` of ``radius`` and ``height``, centred at ``position``
        (x, y, z, m), optionally turned by ``orientation`` (x, y, z, w). Returns its obstacle id."""
        with self._gateway.errors():
            placed = self._api.add_obstacle(
                shape,
                _numbers(position, "position", 3),
                size=_numbers(size, "size", 3),
                radius=None if radius in (None, "") else float(radius),
                height=None if height in (None, "") else float(height),
                orientation=_numbers(orientation, "orientation", 4),
                robot_id=robot_id,
            )
        logger.info(f"obstacle {placed.obstacle_id} declared for {robot_id}: {placed}")
        return placed.obstacle_id

    @keyword("Remove Obstacle")
    def remove_obstacle(self, obstacle_id: str, robot_id: str = "arm0") -> None:
        """``DELETE /robots/{robot_id}/obstacles/{obstacle_id}``."""
        with self._gateway.errors():
            self._api.remove_obstacle(obstacle_id, robot_id=robot_id)
        logger.info(f"obstacle {obstacle_id} of {robot_id} removed")

    @keyword("Remove Obstacle From Console")
    def remove_obstacle_from_console(self, obstacle_id: str) -> None:
        """Clicks the obstacle's remove button in the page's obstacles list (the page sends the
        ``DELETE``)."""
        self._js(
            "document.querySelector(`#obstacles tr[data-obstacle-id='${arguments[0]}'] button`)"
            ".click()",
            obstacle_id,
        )

    # ------------------------------------------------------------ what the page shows

    def _drawn_footprint(self, obstacle_id: str) -> dict | None:
        return self._js(
            "const c = document.querySelector('#table');"
            "if (!c.dataset.obstacles.split(' ').includes(arguments[0])) return null;"
            "if (!document.querySelector(`#obstacles tr[data-obstacle-id='${arguments[0]}']`)) return null;"
            "return (window.pinnbot.scene.obstacles || []).find(o => o.obstacle_id === arguments[0]) || null;",
            obstacle_id,
        )

    def _share(self, footprint: dict, key: str) -> float:
        return float(self._js(SAMPLE_JS, footprint, key, COLOUR_TOLERANCE))

    @keyword("Wait Until Console Draws Obstacle")
    def wait_until_console_draws_obstacle(
        self,
        obstacle_id: str,
        minimum_share: float = 0.6,
        timeout: timedelta | float | str = 10.0,
    ) -> float:
        """Waits until the page lists the obstacle and its top view has the obstacle colour on at
        least ``minimum_share`` of its footprint's inner points (the arm or an object may pass
        over the rest). Returns that share."""

        def drawn():
            footprint = self._drawn_footprint(obstacle_id)
            if footprint is None:
                return None
            share = self._share(footprint, "obstacle")
            return share >= float(minimum_share) and (footprint, share)

        footprint, share = self._wait(f"obstacle {obstacle_id} drawn", drawn, timeout)
        self._footprints[obstacle_id] = footprint
        logger.info(
            f"obstacle {obstacle_id} drawn as a {footprint['kind']}: {share:.0%} of its inner "
            "points have the obstacle colour"
        )
        return share

    @keyword("Wait Until Console Shows No Obstacle")
    def wait_until_console_shows_no_obstacle(
        self, obstacle_id: str, timeout: timedelta | float | str = 10.0
    ) -> None:
        """Waits until the page neither lists the obstacle nor has the obstacle colour anywhere
        on the footprint it drew it with (``Wait Until Console Draws Obstacle`` first)."""
        footprint = self._footprints.get(obstacle_id)
        if footprint is None:
            raise ObstacleError(f"obstacle {obstacle_id} was never seen drawn")

        def gone() -> bool:
            listed = self._js(
                "return document.querySelector('#table').dataset.obstacles.split(' ')"
                ".includes(arguments[0]) || !!document.querySelector("
                "`#obstacles tr[data-obstacle-id='${arguments[0]}']`)",
                obstacle_id,
            )
            return not listed and self._share(footprint, "obstacle") == 0.0

        self._wait(f"obstacle {obstacle_id} gone", gone, timeout)
        logger.info(f"obstacle {obstacle_id} gone from the console")

    @keyword("Wait Until Console Marks Blocked")
    def wait_until_console_marks_blocked(
        self,
        position: Any,
        object_id: str | None = None,
        timeout: timedelta | float | str = 10.0,
    ) -> int:
        """Waits until the top view has the blocked mark at table point ``position`` (x, y, m),
        the robot's state line counts it, and (with ``object_id``) the objects list shows that
        object blocked. Returns the blocked count the state line shows."""
        x, y = _numbers(position, "position", 2)
        row = f"#objects tr[data-object-id='{object_id}'][data-blocked='true']" if object_id else ""

        def marked():
            count = int(
                self._js("return Number(document.querySelector('#robot-state').dataset.blocked)")
            )
            if count < 1 or not self._js(NEAR_JS, x, y, "blocked", 3, COLOUR_TOLERANCE):
                return None
            if row and not self._js("return !!document.querySelector(arguments[0])", row):
                return None
            return count

        count = self._wait(f"the blocked mark at ({x:.3f}, {y:.3f})", marked, timeout)
        logger.info(f"blocked mark at ({x:.3f}, {y:.3f}) m; the state line counts {count} blocked")
        return count

    @keyword("Console State Should Show")
    def console_state_should_show(
        self, timeout: timedelta | float | str = 10.0, **counts: Any
    ) -> dict:
        """Waits until the robot's state line shows these counts (``done``, ``unreachable``,
        ``blocked``, ``obstacles``, ``contacts``), e.g. ``obstacles=1    blocked=0``, and
        ``loop=true`` when it must be the loop's answer (not its absence) that says so."""
        want = {
            k: str(v).lower() if str(v).lower() in ("true", "false") else str(int(v))
            for k, v in counts.items()
        }

        def shown():
            data = self._js("return {...document.querySelector('#robot-state').dataset}")
            return all(data.get(k) == v for k, v in want.items()) and data

        return self._wait(f"the state line with {want}", shown, timeout)
