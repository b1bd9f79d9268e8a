"""Soak: the embedded stack under sustained load.

    python -m bench.soak [--seconds 60] [--http-seconds 30] [--clients 50] [--rate 1000]

Runs the embedded stack (router + four services as processes, free loopback ports, a fresh data
dir) and, with an object in the camera's view so that the closed loop runs the whole time:

1. IK queries over Zenoh (`PINN_IK`) from this process at `--rate` Hz for `--seconds`, open loop
   (one per slot, answered or not the earlier ones, each timed from its slot): round-trip
   p50/p99, errors, the rate achieved and the most queries in flight at once;
2. `--clients` concurrent HTTP clients on `POST /infer` for `--http-seconds`: request count,
   error count (non-200 or transport error), p50/p99; and the loop's per-stage latency from
   `GET /robots/arm0/latency` read after that load;
3. that every service is still alive, with the same pid, at the end.

Writes `bench/results/soak.json` and `bench/results/soak.md`.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import ask, free_port
from services.common import keys
from services.common.bus import open_session
from services.common.messages import SceneObject, SceneState
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R
from services.orchestrator.stack import EmbeddedStack

RESULTS = Path(__file__).resolve().parent / "results"
ARM = Planar2R()
STACK_ENV = {"PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60", "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500", "PINNBOT_PINN_TRAIN_NICE": "0"}


def _pcts(samples_ms: list[float]) -> dict[str, float | int | None]:
    if not samples_ms:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "count": 0}
    a = np.asarray(samples_ms)
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "count": int(a.size)}


def place_in_view(session, relative=(0.06, 0.04)) -> SceneObject:
    scene = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state"), {}))
    world = ARM.camera_to_world(np.asarray(relative), np.asarray(scene.joint_positions))
    return SceneObject.model_validate_json(ask(session, keys.scene("arm0", "place"), {"position": world.tolist()}))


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
    querier = session.declare_querier(keys.PINN_IK, timeout=1.0, consolidation=zenoh.ConsolidationMode.NONE)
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
            **_pcts(sorted(rtts)),
        }


def soak_http(base_url: str, seconds: float, clients: int) -> dict:
    import httpx

    lock = threading.Lock()
    latencies: list[float] = []
    errors: dict[str, int] = {}
    stop_at = time.perf_counter() + seconds

    def worker(i: int) -> None:
        rng = np.random.default_rng(i)
        with httpx.Client(base_url=base_url, timeout=10.0) as client:
            while time.perf_counter() < stop_at:
                body = {"target": [float(rng.uniform(0.2, 0.6)), float(rng.uniform(0.1, 0.5))]}
                t0 = time.perf_counter()
                try:
                    r = client.post("/infer", json=body)
                    err = None if r.status_code == 200 else f"http {r.status_code}"
                except httpx.HTTPError as exc:
                    err = type(exc).__name__
                dt = (time.perf_counter() - t0) * 1e3
                with lock:
                    if err is None:
                        latencies.append(dt)
                    else:
                        errors[err] = errors.get(err, 0) + 1

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(clients)]
    t_start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(seconds + 30)
    elapsed = time.perf_counter() - t_start
    n = len(latencies) + sum(errors.values())
    return {
        "seconds": elapsed,
        "clients": clients,
        "requests": n,
        "throughput_rps": n / elapsed,
        "errors": sum(errors.values()),
        "error_kinds": errors,
        **_pcts(latencies),
    }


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


def loop_latency(base_url: str) -> dict:
    import httpx

    r = httpx.get(f"{base_url}/robots/arm0/latency", timeout=10)
    r.raise_for_status()
    return r.json().get("stages", {})


def write_markdown(result: dict, path: Path) -> None:
    ik, http, loop = result["ik"], result["http"], result["loop_latency_under_http_load"]

    def f(v) -> str:
        return "n/a" if v is None else f"{v:.2f}"

    lines = [
        "# Soak",
        "",
        f"{result['machine']}; {result['date']}",
        "",
        f"## IK over Zenoh at {ik['target_rate_hz']:.0f} Hz for {ik['seconds']:.0f} s",
        "",
        "| achieved rate (Hz) | queries | errors | most in flight | p50 (ms) | p99 (ms) | max (ms) |",
        "|---|---|---|---|---|---|---|",
        f"| {ik['achieved_rate_hz']:.0f} | {ik['count'] + ik['errors']} | {ik['errors']} | {ik.get('max_in_flight', 1)} | {f(ik['p50_ms'])} | {f(ik['p99_ms'])} | {f(ik['max_ms'])} |",
        "",
        f"## POST /infer, {http['clients']} concurrent clients for {http['seconds']:.0f} s",
        "",
        "| requests | req/s | errors | p50 (ms) | p99 (ms) | max (ms) |",
        "|---|---|---|---|---|---|",
        f"| {http['requests']} | {http['throughput_rps']:.0f} | {http['errors']} | {f(http['p50_ms'])} | {f(http['p99_ms'])} | {f(http['max_ms'])} |",
        "",
        "The loop during that load, image stamp → joint target received by the soak process "
        f"(one hop more than the gateway's end_to_end): p50 {f(http['loop_end_to_end_observed']['p50_ms'])} ms, "
        f"p99 {f(http['loop_end_to_end_observed']['p99_ms'])} ms over {http['loop_end_to_end_observed']['count']} targets.",
        "",
        "## The loop's latency read after that load (GET /robots/arm0/latency)",
        "",
        "The gateway keeps a ring of the most recent samples per stage, so these span the IK phase too.",
        "",
        "| stage | p50 (ms) | p99 (ms) | count |",
        "|---|---|---|---|",
        *[f"| {stage} | {f(s.get('p50'))} | {f(s.get('p99'))} | {s.get('count')} |" for stage, s in loop.items()],
        "",
        f"Services alive with unchanged pids at the end: {result['services_survived']}",
        "",
    ]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="duration of the IK soak (s)")
    parser.add_argument("--rate", type=float, default=1000.0, help="IK query rate (Hz)")
    parser.add_argument("--http-seconds", type=float, default=30.0, help="duration of the HTTP soak (s)")
    parser.add_argument("--clients", type=int, default=50, help="concurrent HTTP clients on /infer")
    parser.add_argument("--json", type=Path, default=RESULTS / "soak.json")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="pinnbot-soak-") as tmp:
        root = Path(tmp)
        with EmbeddedStack(router_port=free_port(), http_port=free_port(), data_dir=root / "data", log_dir=root / "logs", env=STACK_ENV) as stack:
            stack.wait_ready(timeout=240)
            pids = dict(stack.pids)
            with open_session(ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])) as session:
                place_in_view(session)  # the loop runs during both phases
                print(f"IK over Zenoh at {args.rate:.0f} Hz for {args.seconds:.0f} s ...", flush=True)
                ik = soak_ik(session, args.seconds, args.rate)
                print(json.dumps(ik), flush=True)
                print(f"{args.clients} HTTP clients on /infer for {args.http_seconds:.0f} s ...", flush=True)
                targets = TargetLatency(session)
                targets.recording = True
                http = soak_http(stack.base_url, args.http_seconds, args.clients)
                targets.recording = False
                targets.close()
                http["loop_end_to_end_observed"] = _pcts(targets.samples)
                print(json.dumps(http), flush=True)
                loop = loop_latency(stack.base_url)
                print(json.dumps({"loop": loop}), flush=True)
            survived = dict(stack.pids) == pids
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
        "ik": ik,
        "http": http,
        "loop_latency_under_http_load": loop,
        "services_survived": survived,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    write_markdown(result, args.json.with_suffix(".md"))
    print(f"wrote {args.json} and {args.json.with_suffix('.md')}")
    return 0 if survived else 1


if __name__ == "__main__":
    sys.exit(main())
