"""Soak: the embedded stack under sustained load.

    python -m bench.soak [--idle-seconds 10] [--seconds 60] [--http-seconds 30] [--clients 50] [--rate 1000]
    python -m bench.soak --pinn-replicas 2 --json bench/results/soak-2-replicas.json   # the API off the loop's replica

Runs the embedded stack (router + five services as processes, free loopback ports, a fresh data
dir) and, with an object in the camera's view so that the closed loop runs the whole time:

1. the loop idle for `--idle-seconds`: its per-stage latency over that window
   (`GET /robots/arm0/latency?window_s=...`);
2. IK queries over Zenoh (`PINN_IK`) from this process at `--rate` Hz for `--seconds`, open loop
   (one per slot, answered or not the earlier ones, each timed from its slot): round-trip
   p50/p99, errors, the rate achieved and the most queries in flight at once;
3. `--clients` concurrent HTTP clients for `--http-seconds`, half on `GET /robots/arm0/state`,
   half on single-target `POST /infer` (`bench.http_load`, a process of its own at nice 10):
   requests, errors, p50/p99 per route; and the loop's per-stage latency over that window;
4. that every service is still alive, with the same pid, at the end.

Writes `bench/results/soak.json` and `bench/results/soak.md`.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import ask, md_table, pcts, temp_stack
from services.common import keys
from services.common.bus import open_session
from services.common.messages import SceneObject, SceneState
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R

RESULTS = Path(__file__).resolve().parent / "results"
ARM = Planar2R()
STACK_ENV = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500",
    "PINNBOT_PINN_TRAIN_NICE": "0",
}


def place_in_view(session, relative=(0.06, 0.04)) -> SceneObject:
    scene = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state"), {}))
    world = ARM.camera_to_world(np.asarray(relative), np.asarray(scene.joint_positions))
    return SceneObject.model_validate_json(
        ask(session, keys.scene("arm0", "place"), {"position": world.tolist()})
    )


def soak_ik(session, seconds: float, rate_hz: float) -> dict:
    """IK queries at `rate_hz` for `seconds`, open loop: one per slot of 1/rate, whether or not
    earlier ones have been answered (a load generator that waits for each answer sends less when
    the service slows down, and so hides the slowdown). A slot this thread reached late is sent
    at once, and every round trip is timed from its slot, not from when it went out, so the
    generator's own lateness counts as latency rather than vanishing (no coordinated omission).
    A query with no good answer within 1 s is an error."""
    import zenoh

    rng = np.random.default_rng(0)
    period = 1.0 / rate_hz
    querier = session.declare_querier(
        keys.PINN_IK, timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE
    )
    lock = threading.Lock()
    rtts: list[float] = []
    counts = {"sent": 0, "errors": 0, "in_flight": 0, "max_in_flight": 0}

    def send(payload: bytes, t0: float) -> None:
        answered = []

        def on_reply(reply) -> None:
            ok = reply.ok is not None and b'"ok":true' in reply.ok.payload.to_bytes()
            if ok and not answered:
                answered.append(True)
                with lock:
                    rtts.append((time.perf_counter() - t0) * 1e3)

        def on_end() -> None:
            with lock:
                counts["in_flight"] -= 1
                if not answered:
                    counts["errors"] += 1

        with lock:
            counts["sent"] += 1
            counts["in_flight"] += 1
            counts["max_in_flight"] = max(counts["max_in_flight"], counts["in_flight"])
        querier.get(zenoh.handlers.Callback(on_reply, on_end), payload=payload)

    start = time.perf_counter()
    next_t = start
    end = start + seconds
    while True:
        now = time.perf_counter()
        if now >= end:
            break
        if now < next_t:
            # Sleep, never spin: a spinning thread holds the GIL, and the reply callbacks that
            # time the answers would wait for it (up to the 5 ms switch interval).
            time.sleep(next_t - now)
        slot, next_t = next_t, next_t + period
        target = [float(rng.uniform(0.2, 0.6)), float(rng.uniform(0.1, 0.5))]
        send(json.dumps({"robot": "arm0", "targets": [target]}).encode(), slot)
    elapsed = time.perf_counter() - start
    deadline = time.perf_counter() + 2.0
    while counts["in_flight"] and time.perf_counter() < deadline:
        time.sleep(0.05)
    querier.undeclare()
    with lock:
        return {
            "seconds": elapsed,
            "target_rate_hz": rate_hz,
            "achieved_rate_hz": counts["sent"] / elapsed,
            "errors": counts["errors"],
            "max_in_flight": counts["max_in_flight"],
            **pcts(sorted(rtts)),
        }


def soak_http(
    base_url: str, seconds: float, clients: int, nice: int, idle_class: bool = False
) -> dict:
    """`bench.http_load` in a process of its own, at `nice` (and SCHED_IDLE if asked): its JSON result."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.http_load",
            "--base-url",
            base_url,
            "--clients",
            str(clients),
            "--seconds",
            str(seconds),
            "--nice",
            str(nice),
            *(["--idle-class"] if idle_class else []),
        ],
        cwd=Path(__file__).resolve().parents[1],
        capture_output=True,
        text=True,
        timeout=seconds + 120,
        check=True,
        start_new_session=True,  # a scheduling group of its own, whose nice it lowers (services/common/priority.py)
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


class TargetLatency:
    """Image stamp → joint target received by this process (ms), for targets seen while recording.

    Independent of the gateway's ring of recent samples, so that it covers the load phase only;
    it includes one more transport hop (orchestrator → here) than the gateway's end_to_end."""

    def __init__(self, session) -> None:
        self.samples: list[float] = []
        self.recording = False
        self._sub = session.declare_subscriber(keys.joint_targets("arm0"), self._on)

    def _on(self, sample) -> None:
        if not self.recording:
            return
        received = time.time()
        try:
            image_stamp = float(json.loads(sample.payload.to_bytes()).get("image_stamp", 0.0))
        except (ValueError, TypeError, AttributeError):
            return
        if image_stamp > 0:
            self.samples.append((received - image_stamp) * 1e3)

    def close(self) -> None:
        self._sub.undeclare()


def loop_latency(base_url: str, window_s: float | None = None) -> dict:
    from pinnbot_client import Client

    with Client(base_url, timeout=10) as api:
        return api.latency("arm0", window_s=window_s or None).stages


def _stage_rows(idle: dict, loaded: dict) -> list[list[str]]:
    def f(v) -> str:
        return "n/a" if v is None else f"{v:.2f}"

    rows = []
    for stage in dict.fromkeys([*idle, *loaded]):
        a, b = idle.get(stage, {}), loaded.get(stage, {})
        rows.append(
            [stage, f(a.get("p50")), f(a.get("p99")), f(b.get("p50")), f(b.get("p99"))]
            + [f"{a.get('count', 0)} / {b.get('count', 0)}"]
        )
    return rows


def write_markdown(result: dict, path: Path) -> None:
    ik, http = result["ik"], result["http"]

    def f(v) -> str:
        return "n/a" if v is None else f"{v:.2f}"

    lines = [
        "# Soak",
        "",
        f"{result['machine']}; {result['date']}; pinn replicas: {result.get('pinn_replicas', 1)}",
        "",
        f"## IK over Zenoh at {ik['target_rate_hz']:.0f} Hz for {ik['seconds']:.0f} s",
        "",
        md_table(
            ["achieved rate (Hz)", "queries", "errors", "most in flight", "p50 (ms)", "p99 (ms)"]
            + ["max (ms)"],
            [
                [f"{ik['achieved_rate_hz']:.0f}", ik["count"] + ik["errors"], ik["errors"]]
                + [ik.get("max_in_flight", 1), f(ik["p50_ms"]), f(ik["p99_ms"]), f(ik["max_ms"])]
            ],
        ),
        "",
        f"## HTTP: {http['clients']} concurrent clients for {http['seconds']:.0f} s (half GET /robots/arm0/state, half POST /infer; the load generator at nice {result['load_nice']})",
        "",
        f"{http['requests']} requests, {http['throughput_rps']:.0f} req/s, {http['errors']} errors {http['error_kinds'] or ''}",
        "",
        md_table(
            ["route", "requests", "p50 (ms)", "p99 (ms)", "max (ms)"],
            [
                [route, r["count"], f(r["p50_ms"]), f(r["p99_ms"]), f(r["max_ms"])]
                for route, r in http["routes"].items()
            ],
        ),
        "",
        "## The loop: idle against under that HTTP load (its own per-stage latency, `GET /robots/arm0/latency?window_s=`)",
        "",
        (
            f"Idle: the {result['idle_seconds']:.0f} s before any load; loaded: the {http['seconds']:.0f} s of the HTTP load. "
            "Image stamp → joint target received by the soak process during the load (one hop more than "
            f"end_to_end): p50 {f(http['loop_end_to_end_observed']['p50_ms'])} ms, p99 {f(http['loop_end_to_end_observed']['p99_ms'])} ms "
            f"over {http['loop_end_to_end_observed']['count']} targets."
        ),
        "",
        md_table(
            ["stage", "idle p50 (ms)", "idle p99 (ms)", "loaded p50 (ms)", "loaded p99 (ms)"]
            + ["samples idle / loaded"],
            _stage_rows(result["loop_idle"], result["loop_under_http_load"]),
        ),
        "",
        (
            f"Services alive with unchanged pids at the end: {result['services_survived']}; "
            f"resident memory of the stack: {result['stack_rss_gib']:.2f} GiB"
        ),
        "",
    ]
    path.write_text("\n".join(lines))


def stack_rss_gib(pids: dict[str, int]) -> float:
    """Resident memory of the stack's processes and their children (the training worker), GiB."""
    total, seen, todo = 0, set(), list(pids.values())
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.add(pid)
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
            for task in Path(f"/proc/{pid}/task").iterdir():
                todo.extend(int(c) for c in (task / "children").read_text().split())
        except OSError:
            continue
    return total / 2**30


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--idle-seconds", type=float, default=10.0, help="the loop alone before any load (s)"
    )
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="duration of the IK soak (s); 0 skips it"
    )
    parser.add_argument("--rate", type=float, default=1000.0, help="IK query rate (Hz)")
    parser.add_argument(
        "--http-seconds", type=float, default=30.0, help="duration of the HTTP soak (s)"
    )
    parser.add_argument("--clients", type=int, default=50, help="concurrent HTTP clients")
    parser.add_argument(
        "--load-nice", type=int, default=10, help="niceness of the HTTP load generator"
    )
    parser.add_argument(
        "--load-idle-class",
        action="store_true",
        help="run the HTTP load generator under SCHED_IDLE",
    )
    parser.add_argument(
        "--pinn-replicas",
        type=int,
        default=1,
        help="pinn processes (2: the API's IK off the loop's replica)",
    )
    parser.add_argument("--json", type=Path, default=RESULTS / "soak.json")
    args = parser.parse_args(argv)

    with temp_stack("pinnbot-soak-", STACK_ENV, pinn_replicas=args.pinn_replicas) as stack:
        stack.wait_ready(timeout=240)
        pids = dict(stack.pids)
        with open_session(
            ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])
        ) as session:
            place_in_view(session)  # the loop runs during every phase
            time.sleep(2.0)  # the arm settles over it
            print(f"the loop idle for {args.idle_seconds:.0f} s ...", flush=True)
            time.sleep(args.idle_seconds)
            idle = loop_latency(stack.base_url, args.idle_seconds)
            rss = stack_rss_gib(pids)
            ik = {
                "seconds": 0.0,
                "target_rate_hz": args.rate,
                "achieved_rate_hz": 0.0,
                "errors": 0,
                **pcts([]),
            }
            if args.seconds > 0:
                print(
                    f"IK over Zenoh at {args.rate:.0f} Hz for {args.seconds:.0f} s ...",
                    flush=True,
                )
                ik = soak_ik(session, args.seconds, args.rate)
                print(json.dumps(ik), flush=True)
                time.sleep(1.0)
            print(f"{args.clients} HTTP clients for {args.http_seconds:.0f} s ...", flush=True)
            targets = TargetLatency(session)
            targets.recording = True
            http = soak_http(
                stack.base_url,
                args.http_seconds,
                args.clients,
                args.load_nice,
                args.load_idle_class,
            )
            targets.recording = False
            targets.close()
            loaded = loop_latency(stack.base_url, http["seconds"])
            http["loop_end_to_end_observed"] = pcts(targets.samples)
            print(json.dumps(http), flush=True)
            print(
                json.dumps({"idle": idle.get("end_to_end"), "loaded": loaded.get("end_to_end")}),
                flush=True,
            )
        survived = dict(stack.pids) == pids
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
        "idle_seconds": args.idle_seconds,
        "load_nice": args.load_nice,
        "load_idle_class": args.load_idle_class,
        "pinn_replicas": args.pinn_replicas,
        "ik": ik,
        "http": http,
        "loop_idle": idle,
        "loop_under_http_load": loaded,
        "stack_rss_gib": rss,
        "services_survived": survived,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    write_markdown(result, args.json.with_suffix(".md"))
    print(f"wrote {args.json} and {args.json.with_suffix('.md')}")
    return 0 if survived else 1


if __name__ == "__main__":
    sys.exit(main())
