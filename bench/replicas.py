"""pinn replicas: failover in a running loop, and IK throughput over Zenoh with one and two replicas.

    python -m bench.replicas                          # both parts
    python -m bench.replicas --placements 20 --kill-at 10 --seconds 8

Failover (issue 15): an embedded stack with two pinn replicas; objects are placed one after another
in arm0's view (the next once the last is settled on within 1 mm for 0.2 s, or after 8 s); before
placement `--kill-at` the loop's replica (its home, `GET /robots/arm0/state` `ik_replica`) is
SIGKILLed. Counted: objects reached, the loop's IK misses (`ik_unavailable` + `ik_error`
outcomes), `/readyz` after the kill (200 and degraded, or not).

Throughput: a stack of the router and pinn replicas only (the model the failover stack trained).
Closed loop first: two generator processes of `--threads` threads each, every thread sending IK
queries back to back for `--seconds`: to the one replica; to two replicas in turn (their own keys,
as the gateway does); and to the shared key with two replicas (Zenoh's choice: one replica takes
everything). Then open loop (`bench.ik_load`, the issue's measure): queries offered on a clock at
rising rates (multiples of one replica's closed-loop rate) to one replica and to two in turn; a
stack's capacity is the highest rate it answers whole with no standing queue (`bench.ik_load`). With 1, 64 and
1024 targets per query. Reported: both, the ratio of two replicas to one, and the cores each
process used (2 cores in all: where they run out).
Writes bench/results/replicas.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pinnbot_client import Client

from bench.common import ask, free_port, machine, md_table
from bench.fleet import _Arm, cpu_between, place_one, process_cpu
from bench.ik_load import CAPACITY_ANSWERED, CAPACITY_P50_MS, CAPACITY_SENT, offer, run_generators
from services.common import keys
from services.common.bus import open_session
from services.common.messages import LoopState
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R
from services.stack.stack import EmbeddedStack, pinn_process

RESULTS = Path(__file__).resolve().parent / "results"
STACK_ENV = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500",
    "PINNBOT_GATEWAY_READY_DEBOUNCE_S": "0.5",
}
MISSES = ("ik_unavailable", "ik_error")
BATCHES = (1, 64, 1024)
"""Targets per query: at 1024 the solve, not the generator or the router, is most of the CPU."""
LADDER = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5)
"""Open-loop offers, as multiples of one replica's closed-loop rate at the same batch."""
OPEN_SECONDS = 4.0


def loop_state(session) -> LoopState:
    return LoopState.model_validate_json(ask(session, keys.loop("arm0", "state")))


# ---------------------------------------------------------------- failover


def failover(workdir: Path, placements: int, kill_at: int, seed: int) -> dict:
    data = workdir / "data"
    with EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=data,
        log_dir=workdir / "logs",
        env=STACK_ENV,
        pinn_replicas=2,
    ) as stack:
        stack.wait_ready(timeout=240)
        with open_session(
            ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])
        ) as session:
            arm = _Arm(session, "arm0", Planar2R())
            deadline = time.monotonic() + 10
            while (home := loop_state(session).ik_replica) is None and time.monotonic() < deadline:
                time.sleep(0.1)
            before = loop_state(session).outcomes
            rng = np.random.default_rng(seed)
            objects, ready_after_kill, killed_at = [], None, None
            for i in range(placements):
                if i == kill_at and home is not None:
                    stack.kill(pinn_process(home), signal.SIGKILL)
                    killed_at = time.monotonic()
                objects.append(place_one(session, arm, rng))
                if killed_at is not None and ready_after_kill is None:
                    with Client(stack.base_url, timeout=10) as api:
                        r = api.ready()
                    ready_after_kill = {
                        "status": 200 if r.ready else 503,  # /readyz answers 200 exactly when ready
                        "degraded": r.degraded,
                        "missing": r.missing,
                    }
            after = loop_state(session)
            arm.close()
    reached = sum(1 for o in objects if o.get("settle_time_s") is not None)
    return {
        "placements": placements,
        "killed_before_placement": kill_at,
        "killed_replica": home,
        "home_after": after.ik_replica,
        "reached": reached,
        "lost": placements - reached,
        "ik_misses": sum(after.outcomes.get(m, 0) - before.get(m, 0) for m in MISSES),
        "readyz_after_kill": ready_after_kill,
        "objects": objects,
    }


# ---------------------------------------------------------------- throughput


def load_worker(
    endpoint: str, targets_keys: list[str], seconds: float, threads: int, batch: int
) -> dict:
    """One generator process: `threads` threads sending IK queries back to back."""
    payload = json.dumps({"robot": "arm0", "targets": [[0.5, 0.3]] * batch}).encode()
    counts = [[0, 0] for _ in range(threads)]
    with open_session(ServiceSettings(zenoh_mode="client", zenoh_connect=[endpoint])) as session:
        start = threading.Barrier(threads + 1)
        stop_at = [0.0]

        def run(i: int) -> None:
            start.wait()
            n = i
            while time.monotonic() < stop_at[0]:
                key = targets_keys[n % len(targets_keys)]
                n += 1
                ok = any(r.ok is not None for r in session.get(key, payload=payload, timeout=2.0))
                counts[i][0 if ok else 1] += 1

        workers = [threading.Thread(target=run, args=(i,)) for i in range(threads)]
        for w in workers:
            w.start()
        stop_at[0] = time.monotonic() + seconds
        start.wait()
        for w in workers:
            w.join()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "answered": sum(c[0] for c in counts),
        "failed": sum(c[1] for c in counts),
        "cpu_s": usage.ru_utime + usage.ru_stime,
    }


def load(
    stack: EmbeddedStack,
    key_list: list[str],
    seconds: float,
    threads: int,
    batch: int,
    generators: int = 2,
) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "bench.replicas",
        "--load-worker",
        stack.router_endpoint,
        ",".join(key_list),
        str(seconds),
        str(threads),
        str(batch),
    ]
    cpu_before = process_cpu(stack)
    t0 = time.monotonic()
    outs = run_generators(cmd, generators, seconds + 60)
    window = time.monotonic() - t0
    cores = cpu_between(cpu_before, process_cpu(stack), window)
    cores["generators"] = sum(o["cpu_s"] for o in outs) / window
    answered = sum(o["answered"] for o in outs)
    return {
        "queries_per_s": answered / seconds,
        "targets_per_s": answered * batch / seconds,
        "failed": sum(o["failed"] for o in outs),
        "cores": {name: round(c, 2) for name, c in cores.items()},
    }


def hop_latency(stack: EmbeddedStack, n: int = 2000) -> dict:
    """Sequential single-target IK round trips (`bench.loop.ik_rtt`): as a client (every query
    through the router) and as a peer (straight to pinn's own listener, learnt from the router's
    gossip): the difference is what one router hop costs here."""
    from bench.loop import ik_rtt

    payload = json.dumps({"robot": "arm0", "targets": [[0.5, 0.3]]}).encode()
    out = {}
    for mode in ("client", "peer"):
        settings = ServiceSettings(
            zenoh_mode=mode,
            zenoh_connect=[stack.router_endpoint],
            zenoh_listen=["tcp/127.0.0.1:0"] if mode == "peer" else [],
        )
        with open_session(settings) as session:
            time.sleep(1.0)  # the peer's direct link to pinn
            out[mode] = ik_rtt(session, n, payload)
    return out


def sweep(
    stack: EmbeddedStack, key_list: list[str], base_per_s: float, batch: int, seconds: float
) -> dict:
    """Open-loop offers (`bench.ik_load`) at `LADDER` × `base_per_s`, up to two rates past capacity;
    the capacity is the highest rate answered whole and in time, with the cores each process used."""
    steps = []
    for factor in LADDER:
        before, t0 = process_cpu(stack), time.monotonic()
        step = offer(stack.router_endpoint, key_list, seconds, base_per_s * factor, batch)
        cores = cpu_between(before, process_cpu(stack), time.monotonic() - t0)
        step["cores"] = {
            **{name: round(c, 2) for name, c in cores.items()},
            "generators": round(step.pop("generator_cores"), 2),
        }
        steps.append(step)
        print(
            f"  offered {step['offered_per_s']:.0f}/s: answered {step['answered_per_s']:.0f}/s "
            f"({step['answered_share']:.1%}), p99 {step['latency']['p99_ms'] or 0:.1f} ms",
            flush=True,
        )
        if len(steps) >= 2 and not any(s["within_capacity"] for s in steps[-2:]):
            break
    within = [s for s in steps if s["within_capacity"]]
    return {
        "steps": steps,
        "capacity_per_s": max((s["offered_per_s"] for s in within), default=0.0),
    }


def throughput(data: Path, workdir: Path, seconds: float, threads: int) -> dict:
    """Closed loop first (`threads` × 2 queries in flight, back to back): its one-replica rate is the
    base of the open-loop ladder that both stacks are then offered."""
    out: dict[str, dict] = {"closed": {}, "open": {}}
    base: dict[int, float] = {}
    for replicas in (1, 2):
        # The first stack trains pinn's default model when the data dir has none (--skip-failover).
        bootstrap = "true" if not (data / "models" / "deployments.json").exists() else "false"
        with EmbeddedStack(
            router_port=free_port(),
            http_port=free_port(),
            data_dir=data,
            log_dir=workdir / f"logs-{replicas}",
            env={**STACK_ENV, "PINNBOT_PINN_BOOTSTRAP": bootstrap},
            services=("pinn",),
            pinn_replicas=replicas,
        ) as stack:
            stack.wait_ready(timeout=120)
            if replicas == 1:
                out["hops"] = hop_latency(stack)
            own = [keys.pinn_replica(str(i), keys.PINN_IK) for i in range(replicas)]
            modes = {f"{replicas} replica{'s' if replicas > 1 else ''}, own keys in turn": own}
            if replicas > 1:
                modes["2 replicas, the shared key"] = [keys.PINN_IK]
            for mode, key_list in modes.items():
                for batch in BATCHES:
                    print(f"closed loop: {mode}, {batch} target(s)/query ...", flush=True)
                    row = {
                        "mode": mode,
                        "batch": batch,
                        **load(stack, key_list, seconds, threads, batch),
                    }
                    out["closed"][f"{mode} | {batch}"] = row
                    base.setdefault(batch, row["queries_per_s"])
            for batch in BATCHES:
                print(
                    f"open loop: {replicas} replica(s), own keys in turn, {batch} target(s)/query ...",
                    flush=True,
                )
                out["open"][f"{replicas} | {batch}"] = {
                    "replicas": replicas,
                    "batch": batch,
                    **sweep(stack, own, base[batch], batch, OPEN_SECONDS),
                }
    return out


# ---------------------------------------------------------------- report


def _cores(c: dict) -> str:
    """The tables' last cell: cores used by pinn, pinn-1, the router and the generators."""
    return ", ".join(f"{c.get(name, 0):.2f}" for name in ("pinn", "pinn-1", "router", "generators"))


def markdown(result: dict) -> str:
    lines = [
        "# pinn replicas",
        "",
        f"`python -m bench.replicas` on {result['date']}; {json.dumps(result['machine'])}",
        "",
    ]
    f = result.get("failover")
    if f:
        readyz = f["readyz_after_kill"]
        cells = [
            f[k] for k in ("placements", "killed_before_placement", "killed_replica", "reached")
        ]
        cells += [f["lost"], f["ik_misses"]]
        cells.append(
            f"{readyz['status'] if readyz else '–'} {readyz['degraded'] if readyz else ''}"
        )
        head = ["placements", "killed before", "killed replica", "reached", "lost", "IK misses"]
        head += ["/readyz after the kill"]
        lines += ["## Failover (the loop's replica SIGKILLed)", "", md_table(head, [cells]), ""]
    t = result.get("throughput")
    if t:
        lines += [
            "## IK throughput over Zenoh, open loop (`bench.ik_load`: 2 generator processes, queries on a clock)",
            "",
            (
                f"Within capacity: ≥ {CAPACITY_SENT:.0%} of the offered rate sent on time, ≥ {CAPACITY_ANSWERED:.0%} of it answered, "
                f"median latency ≤ {CAPACITY_P50_MS:.0f} ms (past capacity a queue builds). "
                "Rates are multiples of one replica's closed-loop rate at the same batch."
            ),
            "",
        ]
        for batch in BATCHES:
            one, two = t["open"].get(f"1 | {batch}"), t["open"].get(f"2 | {batch}")
            if not (one and two):
                continue
            lines += [
                f"### {batch} target(s) per query",
                "",
            ]
            steps = []
            for sweep_ in (one, two):
                for st in sweep_["steps"]:
                    c, lat = st["cores"], st["latency"]
                    latency = (
                        f"{lat['p50_ms']:.1f} / {lat['p99_ms']:.1f}"
                        if lat["p50_ms"] is not None
                        else "–"
                    )
                    mark = "" if st["within_capacity"] else " (over)"
                    steps.append(
                        [f"{st['offered_per_s']:.0f}", sweep_["replicas"]]
                        + [f"{st['sent_per_s']:.0f}", f"{st['answered_per_s']:.0f}"]
                        + [f"{st['answered_share']:.1%}{mark}", latency, _cores(c)]
                    )
            head = ["offered /s", "replicas", "sent /s", "answered /s", "answered", "p50 / p99 ms"]
            head += ["cores (pinn, pinn-1, router, generators)"]
            lines.append(md_table(head, steps))
            ratio = (
                two["capacity_per_s"] / one["capacity_per_s"]
                if one["capacity_per_s"]
                else float("nan")
            )
            lines += [
                "",
                (
                    f"Capacity: one replica {one['capacity_per_s']:.0f} queries/s, two {two['capacity_per_s']:.0f}: "
                    f"two / one = **{ratio:.2f}×**"
                ),
                "",
            ]
        closed = [
            [row["mode"], row["batch"], f"{row['queries_per_s']:.0f}"]
            + [f"{row['targets_per_s']:.0f}", row["failed"], _cores(row["cores"])]
            for row in t["closed"].values()
        ]
        head = ["mode", "targets/query", "queries/s", "targets/s", "failed"]
        head += ["cores used (pinn, pinn-1, router, generators)"]
        lines += [
            "## IK throughput over Zenoh, closed loop (2 generator processes, back-to-back queries)",
            "",
            md_table(head, closed),
        ]
        for batch in BATCHES:
            one = t["closed"].get(f"1 replica, own keys in turn | {batch}")
            two = t["closed"].get(f"2 replicas, own keys in turn | {batch}")
            if one and two and one["queries_per_s"]:
                lines.append(
                    f"\n{batch} target(s)/query, closed loop: two replicas / one = {two['queries_per_s'] / one['queries_per_s']:.2f}×"
                )
        hops = t.get("hops")
        if hops:
            lines += [
                "",
                "## One router hop (sequential single-target IK round trips, one replica)",
                "",
                md_table(
                    ["session", "p50 (ms)", "p99 (ms)"],
                    [
                        [label, f"{hops[k]['p50_ms']:.3f}", f"{hops[k]['p99_ms']:.3f}"]
                        for k, label in (
                            ("client", "client (through the router)"),
                            ("peer", "peer (straight to pinn)"),
                        )
                    ],
                ),
            ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--load-worker":
        endpoint, key_list, seconds, threads, batch = sys.argv[2:7]
        print(
            json.dumps(
                load_worker(endpoint, key_list.split(","), float(seconds), int(threads), int(batch))
            )
        )
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--placements", type=int, default=20)
    parser.add_argument("--kill-at", type=int, default=10)
    parser.add_argument(
        "--seconds", type=float, default=8.0, help="each throughput measurement (s)"
    )
    parser.add_argument("--threads", type=int, default=16, help="threads per generator process")
    parser.add_argument("--seed", type=int, default=15)
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--skip-failover", action="store_true")
    parser.add_argument("--json", type=Path, default=RESULTS / "replicas.json")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="pinnbot-replicas-") as tmp:
        root = Path(tmp)
        result: dict = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        if not args.skip_failover:
            print(
                f"failover: {args.placements} placements, the loop's replica killed before placement {args.kill_at} ...",
                flush=True,
            )
            result["failover"] = failover(
                root / "failover", args.placements, args.kill_at, args.seed
            )
            print(
                json.dumps({k: v for k, v in result["failover"].items() if k != "objects"}),
                flush=True,
            )
        if not args.skip_throughput:
            data = root / "throughput-data"
            if not args.skip_failover:
                shutil.copytree(
                    root / "failover" / "data" / "models",
                    data / "models",
                    ignore=shutil.ignore_patterns(".tmp-*"),
                )
            result["throughput"] = throughput(data, root / "throughput", args.seconds, args.threads)
    result["machine"] = machine(load_before)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    args.json.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    f = result.get("failover")
    return 0 if f is None or (f["lost"] == 0 and f["ik_misses"] <= 1) else 1


if __name__ == "__main__":
    sys.exit(main())
