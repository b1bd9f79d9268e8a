"""Robot Framework keyword library of pinnbot: drives the gateway over HTTP and its web console
in a browser.

A package of small keyword components composed the way SeleniumLibrary composes its own
(robotlibcore's `DynamicCore`): health, training, a URDF arm's training and checks, models, the
arm and its table, the robots of a fleet, reporting, and the console in a browser, each a class
of its own. They share one `LibraryContext` (one client of the gateway, `pinnbot_client.Client`
from clients/python, and one record of what this run did, from which `Write Summary` builds
`summary.json`), handed to each at construction: no state lives in class attributes.

Robot Framework imports the package by path (`Library    PinnbotLibrary/`), and `make docs` runs
Libdoc on it. The pure parts (`geometry`, `charts`) are importable without Robot Framework running.
"""

from __future__ import annotations

import logging

from robot.api.deco import library
from robotlibcore import DynamicCore

from .arm import RobotKeywords
from .charts import (
    finite_or_none,
    latency_chart_png,
    latency_table_html,
    png_img_html,
    reach_plot_png,
)
from .client import GatewayClient, GatewayError
from .console import ConsoleKeywords
from .context import LibraryContext, RunRecord
from .fleet import FleetKeywords
from .geometry import distance, parse_point, positions_along_line, route_from
from .health import GatewayKeywords
from .models import ModelKeywords
from .obstacles import ObstacleKeywords
from .report import ReportKeywords
from .training import TrainingKeywords
from .urdf_arm import UrdfArmKeywords

__version__ = "0.2.0"

__all__ = [
    "GatewayClient",
    "GatewayError",
    "LibraryContext",
    "PinnbotLibrary",
    "RunRecord",
    "distance",
    "finite_or_none",
    "latency_chart_png",
    "latency_table_html",
    "parse_point",
    "png_img_html",
    "positions_along_line",
    "reach_plot_png",
    "route_from",
]

COMPONENTS = (
    GatewayKeywords,
    TrainingKeywords,
    UrdfArmKeywords,
    ModelKeywords,
    RobotKeywords,
    FleetKeywords,
    ReportKeywords,
    ConsoleKeywords,
    ObstacleKeywords,
)


@library(scope="SUITE", version=__version__, auto_keywords=False)
class PinnbotLibrary(DynamicCore):
    """Keywords that drive pinnbot through its HTTP gateway: train, deploy, reach, report.

    The library talks to the FastAPI gateway (``base_url``, default http://127.0.0.1:8080),
    sending ``Authorization: Bearer <api_token>`` when a token is given (the gateway requires it
    on mutating routes when it was started with ``PINNBOT_API_TOKEN``). It keeps a record of
    what the run did (the training job, the deployed model, every placement and its outcome, the
    latency) so that `Write Summary` can write ``summary.json``. `Robot Ids`, `Robot Description`
    and `Link Lengths Of Robot` read the robots the gateway knows (``GET /robots``), for a run
    over every robot of a fleet (see ``rpa/fleet.robot``).

    Units are SI: positions and tolerances in metres, angles in radians; latency in
    milliseconds. Waiting keywords are named ``Wait Until ...`` and take a ``timeout`` in Robot
    Framework's time format (``30 s``, ``2 min``).

    = Example =

    | ***** Settings *****
    | Library    PinnbotLibrary/    base_url=http://127.0.0.1:8080
    | Suite Setup    Wait Until Gateway Is Ready    timeout=2 min
    |
    | ***** Tasks *****
    | Train, Deploy And Reach
    |     ${job_id}=    Start Training    epochs=2000
    |     Wait Until Training Finishes    ${job_id}    timeout=5 min
    |     Metric Should Be At Least    accuracy_pct    96.2
    |     Deploy Model
    |     ${object}=    Place Object    0.3, 0.35
    |     Wait Until Arm Reaches Object    ${object}    tolerance=0.002    timeout=30 s
    |     Remove Object    ${object}
    |     Write Summary    out/demo/summary.json

    The console keywords (`Open Console`, `Click Table At`, `Deploy Model From Console`, ...)
    drive the gateway's web console in headless Chromium; the suite imports ``SeleniumLibrary``
    beside this library for them (see ``rpa/console.robot``).
    """

    ROBOT_LIBRARY_DOC_FORMAT = "ROBOT"
    ROBOT_LISTENER_API_VERSION = 3

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8080",
        api_token: str | None = None,
        request_timeout: float = 10.0,
    ) -> None:
        """``base_url``: the gateway. ``api_token``: its bearer token, if it runs with one (empty:
        none). ``request_timeout``: seconds for one HTTP request (waits have their own timeouts).
        """
        self._ctx = LibraryContext(GatewayClient(base_url, api_token or None, request_timeout))
        self._gateway, self._run = self._ctx.client, self._ctx.run
        # httpx (under pinnbot_client) logs every request at INFO, which Robot Framework would
        # put into the log: the arm's state alone is read 20 times a second while waiting.
        logging.getLogger("httpx").setLevel(logging.WARNING)
        DynamicCore.__init__(self, [component(self._ctx) for component in COMPONENTS])
        # The library is its own listener, so that its client closes with the suite.
        self.ROBOT_LIBRARY_LISTENER = self

    def close(self) -> None:
        """Listener hook (not a keyword): the library leaves scope."""
        self._gateway.close()
