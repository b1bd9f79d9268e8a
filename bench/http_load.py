"""HTTP load on the gateway: `--clients` concurrent clients for `--seconds`, half of them reading
`GET /robots/<robot>/state`, half sending single-target `POST /infer`.

    python -m bench.http_load --base-url http://127.0.0.1:8080 [--clients 50] [--seconds 30] [--nice 10]

Prints one JSON object: requests, errors (non-2xx or transport error, by kind), throughput and
p50/p99 per route. Each client is a `pinnbot_client.Client` (clients/python) on a kept-alive
connection, the token from PINNBOT_API_TOKEN. `bench.soak` runs it as a process of its own at
nice 10: real clients sit on other machines, and on this 2-core box they must not be what starves
the loop.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

import numpy as np

from bench.common import pcts
from services.common.priority import lower_priority


def run(
    base_url: str, seconds: float, clients: int, robot: str = "arm0", token: str | None = None
) -> dict:
    from pinnbot_client import ApiError, Client, PinnbotError

    lock = threading.Lock()
    latencies: dict[str, list[float]] = {"state": [], "infer": []}
    errors: dict[str, int] = {}
    stop_at = time.perf_counter() + seconds

    def worker(i: int) -> None:
        rng = np.random.default_rng(i)
        route = "infer" if i % 2 else "state"
        with Client(base_url, token=token, timeout=10.0, robot_id=robot) as client:
            while time.perf_counter() < stop_at:
                t0 = time.perf_counter()
                try:
                    if route == "infer":
                        client.infer(np.array([rng.uniform(0.2, 0.6), rng.uniform(0.1, 0.5)]))
                    else:
                        client.robot_state()
                    err = None
                except ApiError as exc:
                    err = f"{route}: http {exc.status}"
                except PinnbotError as exc:
                    # A transport error: the kind httpx gave (ReadTimeout, ConnectError, ...).
                    err = f"{route}: {type(exc.__cause__ or exc).__name__}"
                dt = (time.perf_counter() - t0) * 1e3
                with lock:
                    if err is None:
                        latencies[route].append(dt)
                    else:
                        errors[err] = errors.get(err, 0) + 1

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(clients)]
    t_start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(seconds + 30)
    elapsed = time.perf_counter() - t_start
    n = sum(len(v) for v in latencies.values()) + sum(errors.values())
    return {
        "seconds": elapsed,
        "clients": clients,
        "requests": n,
        "throughput_rps": n / elapsed,
        "errors": sum(errors.values()),
        "error_kinds": errors,
        "routes": {route: pcts(v) for route, v in latencies.items()},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base-url", required=True)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--robot", default="arm0")
    parser.add_argument("--nice", type=int, default=10, help="the load generator's own niceness")
    parser.add_argument(
        "--idle-class",
        action="store_true",
        help="run under SCHED_IDLE: only on CPU the rest of the machine leaves over",
    )
    args = parser.parse_args(argv)
    lower_priority(args.nice)
    if args.idle_class:
        # Real clients sit on other machines; here 50 client threads at any nice level still
        # outweigh the loop's handful in the scheduler (weights add up per thread).
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    result = run(
        args.base_url, args.seconds, args.clients, args.robot, os.environ.get("PINNBOT_API_TOKEN")
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
