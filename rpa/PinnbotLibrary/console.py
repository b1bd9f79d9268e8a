"""Keywords: the live web console in a real browser (headless Chromium through SeleniumLibrary).

The suite imports SeleniumLibrary beside this library; these keywords drive its browser and read
what the page shows (`data-*` attributes the page keeps for that: frames drawn, updates received,
each object's state, the job's status), and check the page against the API where it matters.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from datetime import timedelta
from typing import Any

from robot.api import logger
from robot.api.deco import keyword

from .context import Component
from .geometry import distance, parse_point, seconds

POLL_S = 0.1
CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-dev-shm-usage",
    "--disable-gpu",
    "--window-size=1400,1300",
    "--disable-extensions",
    "--no-first-run",
)
"""No sandbox: the tests run as root in a container; no /dev/shm: it is small there."""


class ConsoleError(AssertionError):
    pass


def find_browser() -> tuple[str, str]:
    """(chromium, chromedriver) on PATH; ConsoleError naming `make browser-deps` when missing."""
    browser = (
        shutil.which("chromium")
        or shutil.which("chromium-browser")
        or shutil.which("google-chrome")
    )
    driver = shutil.which("chromedriver")
    if not browser or not driver:
        raise ConsoleError(
            "chromium and chromedriver must be installed: `make browser-deps` "
            "(Debian's chromium and chromium-driver)"
        )
    return browser, driver


class ConsoleKeywords(Component):
    def _selenium(self):
        from robot.libraries.BuiltIn import BuiltIn

        return BuiltIn().get_library_instance("SeleniumLibrary")

    @property
    def _driver(self):
        return self._selenium().driver

    def _js(self, script: str, *args: Any) -> Any:
        return self._driver.execute_script(script, *args)

    def _wait(self, what: str, probe, timeout: timedelta | float) -> Any:
        deadline = time.monotonic() + seconds(timeout)
        last = None
        while True:
            last = probe()
            if last:
                return last
            if time.monotonic() > deadline:
                raise ConsoleError(f"the console did not show {what} within {seconds(timeout):g} s")
            time.sleep(POLL_S)

    def _click(self, selector: str, what: str, timeout: timedelta | float = 10.0) -> None:
        """Clicks the element at `selector`. When the page re-rendered it between the find and
        the click (the objects and models tables are redrawn as the state changes: the objects'
        on every view update, up to 30 times a second), it is found and clicked again inside
        the page, in one step (no redraw can come between). A CI run failed with the object's
        remove button not clicked within 10 s, most likely so: under load a find and a click
        through the driver can take longer than a redraw, try after try."""
        from selenium.common.exceptions import (
            NoSuchElementException,
            StaleElementReferenceException,
        )

        def attempt() -> bool:
            try:
                self._driver.find_element("css selector", selector).click()
                return True
            except NoSuchElementException:
                return False
            except StaleElementReferenceException:
                return bool(
                    self._js(
                        "const e = document.querySelector(arguments[0]);"
                        " if (e) { e.click(); } return e !== null;",
                        selector,
                    )
                )

        self._wait(what, attempt, timeout)

    @keyword("Open Console")
    def open_console(self, url: str | None = None, api_token: str | None = None) -> float:
        """Opens the console (``url``, default the gateway's ``/``) in headless Chromium; returns
        how long the page took to load (s, the browser's navigation timing).

        When the gateway wants a token the page asks for it once: ``api_token`` is typed into
        its dialog (it stays in the tab's session storage, never in a URL).
        """
        from selenium.webdriver import ChromeOptions
        from selenium.webdriver.chrome.service import Service

        browser, driver = find_browser()
        options = ChromeOptions()
        options.binary_location = browser
        for arg in CHROMIUM_ARGS:
            options.add_argument(arg)
        self._selenium().open_browser(
            url or f"{self._gateway.base_url}/", "chrome", options=options, service=Service(driver)
        )
        self._wait(
            "the page started",
            lambda: self._js("return document.body.dataset.ready === 'true'"),
            10,
        )
        load_s = self._js(
            "const n = performance.getEntriesByType('navigation')[0];"
            "return (n.loadEventEnd || n.domContentLoadedEventEnd) / 1000;"
        )
        if self._js("return window.pinnbot.tokenRequired"):
            if not api_token:
                raise ConsoleError("the gateway requires a token and none was given (api_token)")
            self._wait(
                "the token dialog",
                lambda: self._js("return document.querySelector('#token-dialog').open"),
                5,
            )
            field = self._driver.find_element("css selector", "#token-input")
            field.send_keys(api_token)
            self._driver.find_element("css selector", "#token-save").click()
        logger.info(f"console loaded in {load_s * 1e3:.0f} ms")
        return load_s

    @keyword("Capture Console Step")
    def capture_console_step(self, title: str) -> None:
        """Puts a screenshot of the console, titled ``title``, into the log (embedded)."""
        logger.info(f"<b>{title}</b>", html=True)
        self._selenium().capture_page_screenshot("EMBED")

    @keyword("Wait Until Camera Shows Frames")
    def wait_until_camera_shows_frames(
        self, minimum_fps: float = 15, timeout: timedelta = timedelta(seconds=20)
    ) -> int:
        """Waits until the page draws at least ``minimum_fps`` camera frames a second (counted by
        the page over the last second); returns that rate."""
        fps = self._wait(
            f"{minimum_fps:g} camera frames/s",
            lambda: (
                (
                    f := int(
                        self._js("return Number(document.querySelector('#camera-fps').dataset.fps)")
                    )
                )
                >= minimum_fps
                and f
            ),
            timeout,
        )
        logger.info(f"the camera shows {fps} frames/s in the browser")
        return fps

    @keyword("Wait Until Top View Updates")
    def wait_until_top_view_updates(
        self, minimum_rate: float = 20, timeout: timedelta = timedelta(seconds=20)
    ) -> int:
        """Waits until the top view gets at least ``minimum_rate`` updates a second; returns the rate."""
        rate = self._wait(
            f"{minimum_rate:g} top-view updates/s",
            lambda: (
                (
                    r := int(
                        self._js(
                            "return Number(document.querySelector('#events-rate').dataset.rate)"
                        )
                    )
                )
                >= minimum_rate
                and r
            ),
            timeout,
        )
        logger.info(f"the top view gets {rate} updates/s")
        return rate

    @keyword("Point Near End Effector")
    def point_near_end_effector(self, dx: float = -0.06, dy: float = 0.04) -> list[float]:
        """The table point (x, y in m) ``dx``, ``dy`` from where the page shows the end effector: the
        loop acts on what its end-effector camera sees, so a click is best placed near it."""
        ee = self._wait(
            "the end effector",
            lambda: self._js("return window.pinnbot.view && window.pinnbot.view.ee"),
            10,
        )
        return [round(float(ee[0]) + float(dx), 4), round(float(ee[1]) + float(dy), 4)]

    @keyword("Click Table At")
    def click_table_at(self, position: Any, timeout: timedelta = timedelta(seconds=10)) -> str:
        """Clicks the top view at the table point ``position`` (x, y in m); the page places an object
        there. Returns the new object's id once the page lists it."""
        from selenium.webdriver.common.action_chains import ActionChains

        x, y = parse_point(position)
        before = set(self._object_ids())
        canvas = self._driver.find_element("css selector", "#table")
        # Canvas pixels → CSS pixels from the element's centre (what Selenium's offsets are).
        px, py, scale_x, scale_y, w, h = self._js(
            "const c = document.querySelector('#table'), r = c.getBoundingClientRect();"
            "const [px, py] = window.pinnbot.worldToCanvas(arguments[0], arguments[1]);"
            "return [px, py, r.width / c.width, r.height / c.height, r.width, r.height];",
            x,
            y,
        )
        ActionChains(self._driver).move_to_element_with_offset(
            canvas, round(px * scale_x - w / 2), round(py * scale_y - h / 2)
        ).click().perform()
        new = self._wait(
            "the placed object", lambda: [i for i in self._object_ids() if i not in before], timeout
        )
        logger.info(f"clicked the table at ({x:.3f}, {y:.3f}) m: object {new[0]}")
        self._run.objects[new[0]] = [x, y]
        return new[0]

    def _object_ids(self) -> list[str]:
        return self._js(
            "return [...document.querySelectorAll('#objects tbody tr')].map(r => r.dataset.objectId)"
        )

    @keyword("Wait Until Console Shows Object Reached")
    def wait_until_console_shows_object_reached(
        self,
        object_id: str,
        tolerance: float = 0.002,
        timeout: timedelta = timedelta(seconds=30),
        robot_id: str = "arm0",
    ) -> float:
        """Waits until the page marks the object reached, then checks `GET /robots/{robot_id}/state`:
        the end effector within ``tolerance`` (m) of the object. Returns that distance (m)."""
        selector = f"#objects tr[data-object-id='{object_id}'][data-reached='true']"
        self._wait(
            f"object {object_id} reached",
            lambda: self._js("return document.querySelector(arguments[0]) !== null", selector),
            timeout,
        )
        with self._gateway.errors():
            state = self._api.robot_state(robot_id)
        target = next(
            (o["position"] for o in state.get("objects") or [] if o.get("object_id") == object_id),
            None,
        )
        if target is None:
            raise ConsoleError(f"GET /robots/{robot_id}/state does not list object {object_id}")
        error = distance([float(v) for v in state["end_effector"]], [float(v) for v in target])
        if not error <= tolerance:
            raise ConsoleError(
                f"the console shows {object_id} reached, but the state's end effector is "
                f"{error * 1e3:.2f} mm from it (tolerance {tolerance * 1e3:.2f} mm)"
            )
        logger.info(
            f"object {object_id} reached: the state's end effector is {error * 1e3:.2f} mm from it"
        )
        return error

    @keyword("Remove Object From Console")
    def remove_object_from_console(
        self, object_id: str, timeout: timedelta = timedelta(seconds=10)
    ) -> None:
        """Clicks the object's remove button and waits until the page no longer lists it."""
        self._click(
            f"#objects tr[data-object-id='{object_id}'] button.remove",
            f"object {object_id}'s remove button",
            timeout,
        )
        self._wait(f"object {object_id} gone", lambda: object_id not in self._object_ids(), timeout)

    @keyword("Fill Training Form")
    def fill_training_form(self, **fields: Any) -> None:
        """Types each ``name=value`` into the training form (l1, l2, slope, intercept, x_min, x_max,
        epochs, physics_weight)."""
        for name, value in fields.items():
            element = self._driver.find_element("css selector", f"#train-form input[name='{name}']")
            element.clear()
            element.send_keys(str(value))

    @keyword("Start Training From Console")
    def start_training_from_console(
        self, timeout: timedelta = timedelta(seconds=10), **fields: Any
    ) -> str:
        """Fills the training form with ``fields``, starts the job from the page, and returns its id."""
        previous = self._js("return window.pinnbot.job && window.pinnbot.job.job_id")
        self.fill_training_form(**fields)
        self._click("#train-start", "the train button", timeout)
        job_id = self._wait(
            "a new job",
            lambda: (
                (j := self._js("return window.pinnbot.job && window.pinnbot.job.job_id"))
                and j != previous
                and j
            ),
            timeout,
        )
        self._run.job = {"job_id": job_id}
        logger.info(f"training job {job_id} started from the console: {json.dumps(fields)}")
        return job_id

    @keyword("Field Error Should Be Shown")
    def field_error_should_be_shown(
        self, field: str, contains: str = "", timeout: timedelta = timedelta(seconds=10)
    ) -> str:
        """Waits until the form shows an error next to ``field`` (the API's `field`, e.g. ``epochs``);
        returns its text, which must contain ``contains``."""
        text = self._wait(
            f"an error next to {field}",
            lambda: self._js(
                "const e = document.querySelector(`#train-form [data-error-for='${arguments[0]}']`);"
                "return e && e.textContent",
                field,
            ),
            timeout,
        )
        if contains not in text:
            raise ConsoleError(f"the error next to {field} should contain {contains!r}: {text!r}")
        return text

    @keyword("Wait Until Console Job Is")
    def wait_until_console_job_is(
        self,
        status: str = "succeeded",
        timeout: timedelta = timedelta(minutes=2),
        minimum_points: int = 2,
    ) -> dict:
        """Waits until the page shows the job ``status`` with at least ``minimum_points`` points on its
        loss curve; returns the job as `GET /train/{job_id}` answers it (which must agree)."""

        def shown():
            got = self._js(
                "return [document.querySelector('#job-status').dataset.status,"
                " Number(document.querySelector('#loss').dataset.points)]"
            )
            if got[0] in ("failed", "cancelled") and got[0] != status:
                raise ConsoleError(
                    f"the console shows the job {got[0]}: "
                    f"{self._js('return document.querySelector(`#job-progress`).textContent')}"
                )
            return got[0] == status and got[1] >= int(minimum_points) and got

        got = self._wait(f"the job {status} with its loss curve", shown, timeout)
        job_id = self._js("return window.pinnbot.job.job_id")
        with self._gateway.errors():
            job = self._api.job(job_id).body
        if job.get("status") != status:
            raise ConsoleError(
                f"the console shows job {job_id} {status}, the API says {job.get('status')}"
            )
        self._run.job = job
        logger.info(
            f"job {job_id} {status}; its loss curve has {got[1]} points; metrics {json.dumps(job.get('metrics'))}"
        )
        return job

    @keyword("Deploy Model From Console")
    def deploy_model_from_console(
        self,
        model_id: str | None = None,
        robot_id: str = "arm0",
        timeout: timedelta = timedelta(seconds=20),
    ) -> str:
        """Clicks the deploy button of ``model_id`` (default: the model of the job this run trained)
        and waits until the page and `GET /models` both say it serves ``robot_id``."""
        model_id = model_id or (self._run.job or {}).get("model_id")
        if not model_id:
            raise ConsoleError("no model to deploy: no job of this run has finished with one")
        button = f"#models tr[data-model-id='{model_id}'] button.deploy"
        self._wait(
            f"model {model_id} listed",
            lambda: self._js("return document.querySelector(arguments[0]) !== null", button),
            timeout,
        )
        self._click(button, f"model {model_id}'s deploy button", timeout)
        self._wait(
            f"model {model_id} deployed",
            lambda: self._js(
                "return document.querySelector(`#models tr[data-model-id='${arguments[0]}'][data-deployed='true']`) !== null",
                model_id,
            ),
            timeout,
        )
        with self._gateway.errors():
            deployed = self._api.models().deployed.get(robot_id)
        if deployed != model_id:
            raise ConsoleError(
                f"the console shows {model_id} deployed, GET /models says {deployed}"
            )
        self._run.deployed_model = model_id
        logger.info(f"model {model_id} deployed for {robot_id} from the console")
        return model_id

    @keyword("Console Should Show Services Alive")
    def console_should_show_services_alive(
        self, timeout: timedelta = timedelta(seconds=10)
    ) -> list[str]:
        """Waits until the page shows every service alive (from `/readyz`); returns their names."""
        names = self._wait(
            "every service alive",
            lambda: self._js(
                "const b = [...document.querySelectorAll('#services [data-service]')];"
                "return b.length && b.every(s => s.dataset.alive === 'true') && b.map(s => s.dataset.service)"
            ),
            timeout,
        )
        return names

    @keyword("Console Latency Should Include Stage")
    def console_latency_should_include_stage(
        self, stage: str = "end_to_end", timeout: timedelta = timedelta(seconds=10)
    ) -> list[str]:
        """Waits until the page's latency table has a row for ``stage`` with a p50 and p99; returns the row."""
        row = self._wait(
            f"latency of {stage}",
            lambda: self._js(
                "const r = document.querySelector(`#latency tr[data-stage='${arguments[0]}']`);"
                "return r && [...r.cells].map(c => c.textContent)",
                stage,
            ),
            timeout,
        )
        if any(cell == "–" for cell in row[1:3]) or not all(
            math.isfinite(float(c)) for c in row[1:3]
        ):
            raise ConsoleError(f"latency of {stage} should have a p50 and a p99: {row}")
        return row

    @keyword("Close Console")
    def close_console(self) -> None:
        self._selenium().close_all_browsers()
