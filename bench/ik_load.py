"""Open-loop IK load over Zenoh: queries sent on a clock, whatever the answers do.

A closed-loop generator (N threads, each waiting for its answer before the next query) measures
how fast N queries in flight come back; it slows down with the server and never overloads it.
An open-loop one offers a rate: query i leaves at t0 + i / rate, answered or not, and what is
measured is how much of that rate comes back, and how late. A server's capacity is then the
highest offered rate it still answers (almost) whole and in time (`CAPACITY_*` below).

    python -m bench.ik_load --worker <endpoint> <key,key,...> <seconds> <rate> <targets> <timeout_s>

is one generator process (bench.replicas starts two, each offering half the rate); it prints one
JSON line of counts and latencies.
"""

from __future__ import annotations

import gc
import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time

import zenoh

from bench.common import pcts
from services.common.bus import open_session
from services.common.settings import ServiceSettings

MAX_IN_FLIGHT = 1024
"""Queries beyond this many unanswered are not sent but counted `shed`: the generator's own memory
stays bounded when the server falls far behind (the offered rate is still counted in full)."""
CAPACITY_ANSWERED = 0.99
CAPACITY_SENT = 0.97
CAPACITY_P50_MS = 20.0
"""A rate is within capacity when the generators sent ≥ 97 % of it on time (they did not run out
of CPU themselves), ≥ 99 % of the queries were answered, and the median latency stayed ≤ 20 ms:
past its capacity a server queues, and the median grows without bound (the p99 of a shared
2-core machine moves with whatever else runs, so it is reported, not used)."""


def worker(
    endpoint: str, key_list: list[str], seconds: float, rate: float, targets: int, timeout_s: float
) -> dict:
    """Offer `rate` IK queries/s of `targets` targets each for `seconds`, to `key_list` in turn."""
    payload = json.dumps({"robot": "arm0", "targets": [[0.5, 0.3]] * targets}).encode()
    lock = threading.Lock()
    counts = {"offered": 0, "answered": 0, "failed": 0, "shed": 0, "in_flight": 0}
    latencies_ms: list[float] = []
    last_answer = [0.0]

    def send(session, key: str) -> None:
        sent = time.monotonic()
        answered = [False]

        def on_reply(reply) -> None:
            if reply.ok is not None:
                answered[0] = True

        def on_done() -> None:  # after the last reply, or at the timeout
            with lock:
                counts["in_flight"] -= 1
                if answered[0]:
                    counts["answered"] += 1
                    last_answer[0] = time.monotonic()
                    latencies_ms.append((last_answer[0] - sent) * 1e3)
                else:
                    counts["failed"] += 1

        # indirect=False: the callbacks run on the Zenoh thread that got the reply, with no hand-over
        # to a Python thread (a third less of the generator's CPU per query, measured).
        session.get(
            key,
            payload=payload,
            timeout=timeout_s,
            handler=zenoh.handlers.Callback(on_reply, on_done, indirect=False),
        )

    with open_session(ServiceSettings(zenoh_mode="client", zenoh_connect=[endpoint])) as session:
        time.sleep(0.3)  # the session's routes
        t0 = time.monotonic()
        n_total = int(seconds * rate)
        for i in range(n_total):
            due = t0 + i / rate
            wait = due - time.monotonic()
            if (
                wait > 0.0005
            ):  # within half a millisecond a query goes now: sleeping per query costs more CPU than it paces
                time.sleep(
                    wait
                )  # and a late one goes at once: the schedule, not the answers, sets the pace
            counts["offered"] += 1
            with lock:
                full = counts["in_flight"] >= MAX_IN_FLIGHT
                if not full:
                    counts["in_flight"] += 1
            if full:
                counts["shed"] += 1
                continue
            send(session, key_list[i % len(key_list)])
        sent_for_s = time.monotonic() - t0
        drain_until = time.monotonic() + timeout_s + 1.0
        while counts["in_flight"] > 0 and time.monotonic() < drain_until:
            time.sleep(0.01)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {
        **{k: v for k, v in counts.items() if k != "in_flight"},
        "sent_for_s": sent_for_s,
        "answered_for_s": max(last_answer[0] - t0, sent_for_s),
        "latency": pcts(latencies_ms),
        "latencies_ms": latencies_ms,
        "cpu_s": usage.ru_utime + usage.ru_stime,
    }


def run_generators(cmd: list[str], count: int, timeout_s: float) -> list[dict]:
    """`count` generator processes of `cmd`, each in its own process group, run to their end:
    the JSON line each printed last. Any still running after `timeout_s` is killed by its group."""
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, start_new_session=True)
        for _ in range(count)
    ]
    try:
        return [
            json.loads(p.communicate(timeout=timeout_s)[0].strip().splitlines()[-1]) for p in procs
        ]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


def offer(
    endpoint: str,
    key_list: list[str],
    seconds: float,
    rate: float,
    targets: int,
    generators: int = 2,
    timeout_s: float = 1.0,
) -> dict:
    """`rate` queries/s offered by `generators` processes together; their counts summed, their
    latencies pooled; `within_capacity` as defined above."""
    cmd = [
        sys.executable,
        "-m",
        "bench.ik_load",
        "--worker",
        endpoint,
        ",".join(key_list),
        str(seconds),
        str(rate / generators),
        str(targets),
        str(timeout_s),
    ]
    outs = run_generators(cmd, generators, seconds + timeout_s + 60)
    total = {k: sum(o[k] for o in outs) for k in ("offered", "answered", "failed", "shed")}
    latency = pcts([ms for o in outs for ms in o["latencies_ms"]])
    answered_share = total["answered"] / total["offered"] if total["offered"] else 0.0
    sent_per_s = (total["offered"] - total["shed"]) / max(o["sent_for_s"] for o in outs)
    return {
        "offered_per_s": rate,
        # What the generators actually sent per second: below `rate` when they themselves run out of CPU.
        "sent_per_s": sent_per_s,
        # Answers over the time from the first query to the last answer: a server that falls behind
        # answers the backlog after the sending stopped, at its own rate.
        "answered_per_s": total["answered"] / max(o["answered_for_s"] for o in outs),
        "answered_share": answered_share,
        **total,
        "latency": latency,
        "generator_cores": sum(o["cpu_s"] for o in outs) / (seconds + 0.3),
        "within_capacity": (
            answered_share >= CAPACITY_ANSWERED
            and sent_per_s >= CAPACITY_SENT * rate
            and (latency["p50_ms"] or 1e9) <= CAPACITY_P50_MS
        ),
    }


def main() -> int:
    if len(sys.argv) == 8 and sys.argv[1] == "--worker":
        endpoint, key_list, seconds, rate, targets, timeout_s = sys.argv[2:8]
        # The generator process's start-up heap out of the collector's full passes, as the
        # services' (services.common.heap): a 50-100 ms pause here would count as the server's.
        gc.collect()
        gc.freeze()
        print(
            json.dumps(
                worker(
                    endpoint,
                    key_list.split(","),
                    float(seconds),
                    float(rate),
                    int(targets),
                    float(timeout_s),
                )
            )
        )
        return 0
    print(__doc__.strip().splitlines()[0], file=sys.stderr)
    print(
        "usage: python -m bench.ik_load --worker <endpoint> <keys> <seconds> <rate> <targets> <timeout_s>",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    sys.exit(main())
