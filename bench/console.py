"""`python -m bench.console`: what the web console costs the loop, measured in one run.

Starts the embedded stack on free ports, places an object beside the end effector so that the
loop acts on every image, then alternates windows without a browser and with headless Chromium
showing the console (camera and top view streaming), `--rounds` times each. After each window it
reads `GET /robots/arm0/latency?window_s=<window>`; during a console window it counts, in the
page, the camera frames drawn and the top-view updates received. It also times `--loads` fresh
loads of the page (the browser's navigation timing: request to the load event) and the CPU time
each process of the stack used per window (from /proc), to show where the console's work runs.

Writes bench/results/console.json and console.md; prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

from pinnbot_client import Client

from bench.common import md_table, temp_stack
from services.stack.stack import EmbeddedStack

RESULTS = Path(__file__).resolve().parent / "results"
STACK_ENV = {"PINNBOT_PINN_TRAIN_NICE": "0"}


def cpu_seconds(pid: int) -> float:
    """utime + stime of the process and its reaped children (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(v) for v in fields[11:15]) / os.sysconf("SC_CLK_TCK")


def open_browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--disable-gpu",
        "--window-size=1400,1300",
    ):
        options.add_argument(arg)
    return webdriver.Chrome(
        options=options, service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver")
    )


def page_load_s(driver, url: str) -> float:
    driver.get("about:blank")
    driver.get(url)
    return driver.execute_script(
        "const n = performance.getEntriesByType('navigation')[0]; return n.loadEventEnd / 1000;"
    )


def counters(driver) -> tuple[int, int]:
    return tuple(driver.execute_script("return [window.pinnbot.frames, window.pinnbot.updates]"))


def place_object_near_end_effector(api: Client) -> str:
    ee = api.robot_state()["end_effector"]
    return api.place_object([ee[0] - 0.05, ee[1] + 0.03]).object_id


def window(api: Client, stack: EmbeddedStack, seconds: float, driver=None) -> dict:
    """One measured window: the loop's latency over it, CPU per process, the page's rates."""
    pids = {name: pid for name, pid in stack.pids.items()}
    cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
    c0, t0 = (counters(driver), time.monotonic()) if driver else (None, time.monotonic())
    time.sleep(seconds)
    elapsed = time.monotonic() - t0
    out: dict = {"console": driver is not None}
    if driver:
        c1 = counters(driver)
        out["camera_fps"] = (c1[0] - c0[0]) / elapsed
        out["top_view_hz"] = (c1[1] - c0[1]) / elapsed
    out["cpu_pct"] = {
        name: round(100 * (cpu_seconds(pid) - cpu0[name]) / elapsed, 1)
        for name, pid in pids.items()
    }
    out["latency_ms"] = api.latency(window_s=seconds).stages
    return out


def run(args: argparse.Namespace) -> dict:
    windows, loads = [], []
    with (
        temp_stack("bench-console-", STACK_ENV) as stack,
        Client(stack.base_url, timeout=10) as api,
    ):
        stack.wait_ready(timeout=240)
        place_object_near_end_effector(api)
        time.sleep(3.0)  # the arm reaches it; from then on the loop acts on every image
        driver = open_browser()
        try:
            for _ in range(args.loads):
                loads.append(page_load_s(driver, f"{stack.base_url}/"))
            for i in range(args.rounds):
                driver.get("about:blank")  # no console: nothing streams
                time.sleep(1.0)
                windows.append(window(api, stack, args.window))
                driver.get(f"{stack.base_url}/")
                time.sleep(2.0)  # the streams start
                windows.append(window(api, stack, args.window, driver))
                print(
                    f"round {i + 1}: e2e p50 without {windows[-2]['latency_ms']['end_to_end']['p50']:.2f} ms, "
                    f"with {windows[-1]['latency_ms']['end_to_end']['p50']:.2f} ms; camera "
                    f"{windows[-1]['camera_fps']:.1f} frames/s",
                    flush=True,
                )
            if args.screenshot:
                screenshot(driver, api, args.screenshot)
        finally:
            driver.quit()
    return summarise(windows, loads, args) if args.rounds else {}


def screenshot(driver, api: Client, path: Path, epochs: int = 300) -> None:
    """The README's picture: the console while the arm moves to an object placed a little away
    (its path drawn), a short training started from the form and its curve drawn; written with 64
    colours (small)."""
    import cv2
    import numpy as np

    for obj in api.robot_state()["objects"]:
        api.remove_object(obj["object_id"])
    driver.set_window_size(1400, 1450)
    driver.get(f"{api.url}/")
    time.sleep(2.0)
    ee = api.robot_state()["end_effector"]
    api.place_object([ee[0] - 0.1, ee[1] + 0.07])
    epochs_field = driver.find_element("css selector", "#train-form input[name='epochs']")
    epochs_field.clear()
    epochs_field.send_keys(str(epochs))
    driver.find_element("css selector", "#train-start").click()
    deadline = time.monotonic() + 180
    while (
        driver.execute_script("return document.querySelector('#job-status').dataset.status")
        != "succeeded"
    ):
        if time.monotonic() > deadline:
            raise RuntimeError("the screenshot's training job did not succeed in 180 s")
        time.sleep(0.5)
    time.sleep(6.0)  # the models list refreshes
    png = np.frombuffer(driver.get_screenshot_as_png(), np.uint8)
    image = cv2.imdecode(png, cv2.IMREAD_COLOR)
    image = cv2.resize(image, None, fx=0.8, fy=0.8, interpolation=cv2.INTER_AREA)
    # 64 colours (k-means) keep the text readable at a fraction of the size of a true-colour PNG.
    pixels = image.reshape(-1, 3).astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 1.0)
    _, _labels, centres = cv2.kmeans(pixels[::7], 64, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    nearest = np.concatenate(
        [
            np.argmin(((chunk[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
            for chunk in np.array_split(pixels, 64)
        ]
    )
    quantised = centres.astype(np.uint8)[nearest].reshape(image.shape)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), quantised, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"screenshot {path}: {path.stat().st_size / 1024:.0f} KiB", flush=True)


def summarise(windows: list[dict], loads: list[float], args: argparse.Namespace) -> dict:
    def med(items, *path):
        values = []
        for w in items:
            v = w
            for p in path:
                v = v.get(p) if isinstance(v, dict) else None
            if isinstance(v, (int, float)):
                values.append(v)
        return statistics.median(values) if values else None

    without = [w for w in windows if not w["console"]]
    with_console = [w for w in windows if w["console"]]
    names = sorted({n for w in windows for n in w["cpu_pct"]})
    return {
        "machine": f"{os.cpu_count()} cores, shared with other engineers' builds and tests (loaded)",
        "command": " ".join(["python -m bench.console", *sys.argv[1:]]),
        "window_s": args.window,
        "rounds": args.rounds,
        "page_load_s": {
            "median": statistics.median(loads),
            "max": max(loads),
            "all": [round(v, 3) for v in loads],
        },
        "camera_fps_in_browser": med(with_console, "camera_fps"),
        "top_view_updates_per_s": med(with_console, "top_view_hz"),
        "end_to_end_p50_ms": {
            "without": med(without, "latency_ms", "end_to_end", "p50"),
            "with": med(with_console, "latency_ms", "end_to_end", "p50"),
        },
        "end_to_end_p99_ms": {
            "without": med(without, "latency_ms", "end_to_end", "p99"),
            "with": med(with_console, "latency_ms", "end_to_end", "p99"),
        },
        "cpu_pct": {
            n: {"without": med(without, "cpu_pct", n), "with": med(with_console, "cpu_pct", n)}
            for n in names
        },
        "windows": windows,
    }


def markdown(r: dict) -> str:
    f = lambda v, d=2: "–" if v is None else f"{v:.{d}f}"
    e50, e99 = r["end_to_end_p50_ms"], r["end_to_end_p99_ms"]
    lines = [
        "# The web console's cost to the loop",
        "",
        f"`{r['command']}` on {r['machine']}; medians of {r['rounds']} windows of {r['window_s']:g} s each way.",
        "",
        md_table(
            ["", "without the console", "with the console streaming"],
            [
                ["loop `end_to_end` p50 (ms)", f(e50["without"]), f(e50["with"])],
                ["loop `end_to_end` p99 (ms)", f(e99["without"]), f(e99["with"])],
                ["camera frames/s drawn in the browser", "", f(r["camera_fps_in_browser"], 1)],
                ["top-view updates/s in the browser", "", f(r["top_view_updates_per_s"], 1)],
            ]
            + [
                [f"CPU of {n} (% of a core)", f(v["without"], 1), f(v["with"], 1)]
                for n, v in r["cpu_pct"].items()
            ],
        ),
        "",
        (
            f"Page load (navigation start → load event): median {r['page_load_s']['median'] * 1e3:.0f} ms, "
            f"max {r['page_load_s']['max'] * 1e3:.0f} ms over {len(r['page_load_s']['all'])} loads. "
            "Chromium itself runs on the same two cores (its CPU is not in the table)."
        ),
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=10.0, help="seconds per measured window")
    parser.add_argument(
        "--rounds", type=int, default=3, help="windows without and with the console, alternating"
    )
    parser.add_argument("--loads", type=int, default=5, help="page loads timed")
    parser.add_argument("--json", type=Path, default=RESULTS / "console.json")
    parser.add_argument("--md", type=Path, default=RESULTS / "console.md")
    parser.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        help="also take the README's screenshot there (e.g. docs/console.png); "
        "with --rounds 0 only that",
    )
    args = parser.parse_args(argv)
    result = run(args)
    if not args.rounds:
        return 0
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    args.md.write_text(markdown(result))
    print(markdown(result))
    e50 = result["end_to_end_p50_ms"]
    return 0 if None not in e50.values() else 1


if __name__ == "__main__":
    sys.exit(main())
