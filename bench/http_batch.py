"""Batch IK over HTTP: JSON vs Apache Arrow vs pinn's own solve, and one target at a time, on a
real stack; issue 29's goals checked against the numbers of the same run.

    python -m bench.http_batch [--json bench/results/http_batch.json] [--repeats 5]
        [--pinn-replicas 2] [--chunk-rows 65536] [--single 1000] [--no-spatial]

Starts an embedded stack for the planar arm (one per `--pinn-replicas` count, e.g. `1,2`: the
1,048,576-row batch is cut into chunks over every live replica), then one for the KUKA iiwa, and
times, each the median of `--repeats` calls on a kept-alive connection, encoding and decoding on
the client side included: `POST /infer` through `pinnbot_client.Client.infer` (`arrow=True` for
Arrow, `arrow=False` for JSON), against the same solve in this process (`ik_requests.answer_batch`
on the model the stack serves, loaded from its registry, on one torch thread as pinn runs it):

- 65,536 planar targets: JSON, Arrow, and Arrow written by hand (the reference the client's own
  encoding is measured against), and in process;
- 1,048,576 planar targets: Arrow and in process;
- one planar target, `--single` sequential calls each way, interleaved in blocks: through
  `pinnbot_client` and as a hand-written httpx request (`{"target": [x, y]}`): p50 and p99;
- 10,000 spatial poses (7 joints): JSON, Arrow and in process.

Prints each row and each goal (met / not met), and writes the JSON and a markdown beside it, with
the machine's 1-minute load average before and after (the machine is shared: quote medians and
same-run ratios) and whether the gateway runs uvloop and httptools.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pyarrow as pa
from pinnbot_client import Client
from pyarrow import ipc

from bench.common import cpu_model, machine, md_table, pcts, temp_stack
from services.common import ik_wire
from services.common.ik_wire import IKBatch

ARROW = "application/vnd.apache.arrow.stream"
RESULTS = Path(__file__).resolve().parent / "results"
BIG = 1_048_576


def timed(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """(median seconds, the last result) of `repeats` calls after one warm-up."""
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def arrow_body(columns: dict[str, np.ndarray]) -> bytes:
    table = pa.Table.from_arrays([pa.array(v) for v in columns.values()], names=list(columns))
    sink = pa.BufferOutputStream()
    with ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


def post_arrow(http: httpx.Client, columns: dict[str, np.ndarray]) -> np.ndarray:
    """A hand-written Arrow request: the reference of the client's own encoding."""
    response = http.post(
        "/infer", content=arrow_body(columns), headers={"content-type": ARROW, "accept": ARROW}
    )
    response.raise_for_status()
    table = ipc.open_stream(response.content).read_all()
    dof = sum(1 for c in table.column_names if c[0] == "q" and c[1:].isdigit())
    return np.stack([table.column(f"q{i}").to_numpy() for i in range(dof)], axis=1)


def clients(stack):
    """(Arrow client, JSON client) of the stack's gateway."""
    return (
        Client(stack.base_url, timeout=300, arrow=True),
        Client(stack.base_url, timeout=300, arrow=False),
    )


def served(stack):
    from services.pinn.node import registry_root
    from services.pinn.registry import Registry
    from services.pinn.serving import ServedModels

    return ServedModels(Registry(registry_root(stack.data_dir)))


def row(name: str, n: int, seconds: float, solver_s: float | None, **extra) -> dict:
    out = {"case": name, "targets": n, "seconds": seconds, "targets_per_s": n / seconds, **extra}
    out["load_1min"] = round(os.getloadavg()[0], 2)  # the machine is shared: as it was measured
    if solver_s is not None:
        out["ratio_to_solver"] = seconds / solver_s
    return out


def planar_targets(n: int, rng: np.random.Generator) -> np.ndarray:
    from services.kinematics.planar2r import Planar2R

    arm = Planar2R()
    angle = rng.uniform(-np.pi, np.pi, n)
    radius = rng.uniform(arm.r_min + 0.02, arm.r_max - 0.02, n)
    return np.c_[radius * np.cos(angle), radius * np.sin(angle)]


def planar(stack, repeats: int, replicas: int) -> list[dict]:
    from services.pinn import ik_requests

    rng = np.random.default_rng(0)
    models = served(stack)
    rows = []
    tag = f"{replicas} pinn"
    arrow, json_only = clients(stack)
    with arrow, json_only, httpx.Client(base_url=stack.base_url, timeout=300) as http:
        for n in (65_536, BIG):
            targets = planar_targets(n, rng)
            solve_s, q_in = timed(
                lambda t=targets: (
                    ik_requests.answer_batch(
                        IKBatch(ik_wire.TARGETS, t), models, "bench"
                    ).joint_positions
                ),
                repeats,
            )
            rows.append(row(f"planar {n} in process", n, solve_s, None, replicas=replicas))
            arrow_s, q_arrow = timed(lambda t=targets: arrow.infer(t).joint_positions, repeats)
            assert np.allclose(q_arrow, q_in, atol=1e-9), "Arrow answered other joints"
            rows.append(
                row(f"planar {n} HTTP Arrow, {tag}", n, arrow_s, solve_s, replicas=replicas)
            )
            if n < BIG:
                hand_s, q_hand = timed(
                    lambda t=targets: post_arrow(http, {"x": t[:, 0], "y": t[:, 1]}), repeats
                )
                assert np.array_equal(q_hand, q_arrow), "the client's Arrow differs from by hand"
                rows.append(
                    row(
                        f"planar {n} HTTP Arrow by hand, {tag}",
                        n,
                        hand_s,
                        solve_s,
                        replicas=replicas,
                    )
                )
                rows[-2]["ratio_to_hand_written"] = arrow_s / hand_s
                json_s, q_json = timed(
                    lambda t=targets: json_only.infer(t).joint_positions, repeats
                )
                assert np.allclose(q_json, q_in, atol=1e-9), "JSON answered other joints"
                rows.append(
                    row(f"planar {n} HTTP JSON, {tag}", n, json_s, solve_s, replicas=replicas)
                )
    return rows


def single(stack, calls: int, replicas: int, block: int = 100) -> list[dict]:
    """One target per call, sequential on a kept-alive connection, the client's call, the
    hand-written one and `GET /healthz` (the floor of any call through uvicorn and FastAPI) taking
    turns every `block` calls, so that all see the same load. The hand-written call's answer says
    where its time went: `elapsed_ms` (the gateway's bus round trip) and `solve_ms` (pinn's)."""
    targets = planar_targets(256, np.random.default_rng(2))
    samples: dict[str, list[float]] = {
        "pinnbot_client": [],
        "httpx by hand": [],
        "GET /healthz": [],
    }
    bus: list[float] = []
    solve: list[float] = []
    with (
        Client(stack.base_url, timeout=30) as client,
        httpx.Client(base_url=stack.base_url, timeout=30) as http,
    ):

        def by_hand(t: np.ndarray) -> None:
            response = http.post("/infer", json={"target": [float(t[0]), float(t[1])]})
            response.raise_for_status()
            answer = response.json()
            bus.append(answer["elapsed_ms"])
            solve.append(answer["solve_ms"])

        calls_of = {
            "pinnbot_client": client.infer,
            "httpx by hand": by_hand,
            "GET /healthz": lambda t: http.get("/healthz").raise_for_status(),
        }
        for fn in calls_of.values():
            for t in targets[:50]:
                fn(t)  # warm-up
        bus.clear()
        solve.clear()
        for start in range(0, calls, block):
            for name, fn in calls_of.items():
                for i in range(start, min(calls, start + block)):
                    t0 = time.perf_counter()
                    fn(targets[i % len(targets)])
                    samples[name].append((time.perf_counter() - t0) * 1e3)
    load = round(os.getloadavg()[0], 2)
    out = [
        {"case": f"1 planar target, {name}, {replicas} pinn", "replicas": replicas, **pcts(s)}
        for name, s in samples.items()
    ]
    for r in out:
        r["load_1min"] = load
    out[-1]["case"] = f"GET /healthz (no bus), {replicas} pinn"
    out.append(
        {
            "case": f"  by hand, the gateway's bus round trip (elapsed_ms), {replicas} pinn",
            **pcts(bus),
        }
    )
    out.append({"case": f"  by hand, pinn's solve (solve_ms), {replicas} pinn", **pcts(solve)})
    return out


def spatial(stack, repeats: int, n: int = 10_000) -> list[dict]:
    from services.kinematics.rotations import matrix_quaternion
    from services.pinn import ik_requests

    models = served(stack)
    model_id = wait_deployed(models)
    solver = models.solver(model_id)
    rng = np.random.default_rng(1)
    q = rng.uniform(solver.ik.lower, solver.ik.upper, (n, solver.ik.dof))
    poses = solver.ik.fk_batch(q)
    rows7 = np.array([[*p[:3, 3], *matrix_quaternion(p[:3, :3])] for p in poses])
    out = []
    arrow, json_only = clients(stack)
    with arrow, json_only:
        solve_s, _ = timed(
            lambda: (
                ik_requests.answer_batch(IKBatch(ik_wire.POSES, rows7), models, "b").joint_positions
            ),
            repeats,
        )
        out.append(row(f"spatial {n} in process", n, solve_s, None))
        arrow_s, q_arrow = timed(lambda: arrow.infer(rows7).joint_positions, repeats)
        out.append(row(f"spatial {n} HTTP Arrow", n, arrow_s, solve_s))
        json_s, q_json = timed(lambda: json_only.infer(rows7).joint_positions, repeats)
        out.append(row(f"spatial {n} HTTP JSON", n, json_s, solve_s))
        same = float(np.mean(np.all(np.isclose(q_arrow, q_json, atol=1e-9), axis=1)))
        out[-1]["rows_equal_to_arrow"] = same
    return out


def wait_deployed(models, robot: str = "arm0", timeout: float = 60) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        model_id = models.registry.deployed(robot)
        if model_id:
            return model_id
        time.sleep(0.5)
    raise RuntimeError("no model deployed")


def gateway_runtime(stack) -> dict[str, bool]:
    """Whether the gateway's process has uvloop's and httptools' extensions loaded."""
    try:
        maps = Path(f"/proc/{stack.pids['gateway']}/maps").read_text()
    except (KeyError, OSError):
        return {}
    return {"uvloop": "uvloop/loop." in maps, "httptools": "httptools/parser/" in maps}


def goals(rows: list[dict]) -> list[dict]:
    """Issue 29's goals, each from the rows of this run (one per pinn replica count)."""
    by = {r["case"]: r for r in rows}
    out = []
    for r in rows:
        if r["case"].startswith(f"planar {BIG} HTTP Arrow"):
            out.append(goal(f"{r['case']}: ≥ 1 M targets/s", r["targets_per_s"], ">=", 1e6))
            out.append(
                goal(f"{r['case']}: ≥ 0.7 × in-process rate", 1 / r["ratio_to_solver"], ">=", 0.7)
            )
        elif r["case"].startswith("planar 65536 HTTP Arrow,") and "ratio_to_hand_written" in r:
            out.append(
                goal(
                    f"{r['case']}: the client within 10 % of by hand",
                    r["ratio_to_hand_written"],
                    "<=",
                    1.10,
                )
            )
        elif r["case"].startswith("1 planar target"):
            out.append(goal(f"{r['case']}: p50 ≤ 2 ms", r["p50_ms"], "<=", 2.0))
    if "spatial 10000 HTTP Arrow" in by:
        r = by["spatial 10000 HTTP Arrow"]
        out.append(
            goal(
                "spatial 10000 HTTP Arrow: ≤ 1.3 × in-process time", r["ratio_to_solver"], "<=", 1.3
            )
        )
    return out


def goal(name: str, value: float, op: str, bound: float) -> dict:
    met = value >= bound if op == ">=" else value <= bound
    return {"goal": name, "value": value, "bound": f"{op} {bound:g}", "met": bool(met)}


def markdown(result: dict) -> str:
    batch = [r for r in result["rows"] if "seconds" in r]
    one = [r for r in result["rows"] if "p50_ms" in r]
    load = result["machine"]["load_average_1min"]
    header = (
        f"{result['machine']['cpus']} CPUs ({result['cpu']}), load average (1 min) {load[0]} "
        f"before, {load[1]} after; chunks of {result['chunk_rows']:,} rows, median of "
        f"{result['repeats']}; the gateway's extensions loaded: {result['gateway_runtime']}"
    )
    batch_rows = [
        [
            r["case"],
            f"{r['targets']:,}",
            f"{r['seconds']:.3f}",
            f"{r['targets_per_s']:,.0f}",
            f"{r['ratio_to_solver']:.2f}" if "ratio_to_solver" in r else "",
            r["load_1min"],
        ]
        for r in batch
    ]
    single_rows = [
        [r["case"], r["count"], f"{r['p50_ms']:.2f}", f"{r['p99_ms']:.2f}", r.get("load_1min", "")]
        for r in one
    ]
    goal_rows = [
        [g["goal"], f"{g['value']:,.3f}", g["bound"], "met" if g["met"] else "NOT met"]
        for g in result["goals"]
    ]
    note = (
        "HTTP rows through `pinnbot_client` (its encoding and decoding included) but for the rows "
        "by hand; the in-process rows are `ik_requests.answer_batch` in the benchmark's process on "
        "one torch thread, as pinn runs it, while the stack is up."
    )
    parts = [
        "# Batch IK over HTTP (`python -m bench.http_batch`)",
        header,
        md_table(["case", "targets", "s", "targets/s", "× in-process", "load"], batch_rows),
        md_table(
            ["one target, sequential, kept alive", "calls", "p50 ms", "p99 ms", "load"], single_rows
        ),
        md_table(["goal (issue 29)", "value", "bound", ""], goal_rows),
        note,
    ]
    return "\n\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=RESULTS / "http_batch.json")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--pinn-replicas", default="2", help="e.g. 2, or 1,2 for a stack of each")
    parser.add_argument("--chunk-rows", type=int, default=65_536)
    parser.add_argument("--single", type=int, default=1000, help="single-target calls each way")
    parser.add_argument("--no-spatial", action="store_true")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as pinn solves: more threads only spin on a busy 2-core box
    load_before = os.getloadavg()
    base_env = {
        "PINNBOT_GATEWAY_INFER_CHUNK_ROWS": str(args.chunk_rows),
        "PINNBOT_PINN_TRAIN_NICE": "0",
    }
    rows: list[dict] = []
    runtime: dict[str, bool] = {}
    for replicas in (int(r) for r in args.pinn_replicas.split(",")):
        prefix = f"http-batch-planar-{replicas}-"
        with temp_stack(prefix, base_env, pinn_replicas=replicas) as stack:
            stack.wait_ready(timeout=300)
            runtime = gateway_runtime(stack)
            rows += planar(stack, args.repeats, replicas)
            rows += single(stack, args.single, replicas)
    if not args.no_spatial:
        env = {**base_env, "PINNBOT_ARM": "kuka_iiwa", "PINNBOT_PINN_BOOTSTRAP_SPATIAL_S": "20"}
        with temp_stack("http-batch-spatial-", env, pinn_replicas=replicas) as stack:
            stack.wait_ready(timeout=300)
            rows += spatial(stack, args.repeats)
    result = {
        "machine": machine(load_before),
        "cpu": cpu_model(),
        "pinn_replicas": args.pinn_replicas,
        "chunk_rows": args.chunk_rows,
        "repeats": args.repeats,
        "gateway_runtime": runtime,
        "rows": rows,
        "goals": goals(rows),
    }
    for r in rows:
        if "p50_ms" in r:
            print(f"{r['case']:<56} p50 {r['p50_ms']:6.2f} ms  p99 {r['p99_ms']:7.2f} ms")
            continue
        ratio = f"  ×{r['ratio_to_solver']:.2f} of in-process" if "ratio_to_solver" in r else ""
        if "ratio_to_hand_written" in r:
            ratio += f", ×{r['ratio_to_hand_written']:.2f} of by hand"
        print(
            f"{r['case']:<44} {r['seconds'] * 1e3:9.1f} ms {r['targets_per_s']:12,.0f}/s{ratio}"
            f"  (load {r['load_1min']})"
        )
    for g in result["goals"]:
        print(
            f"{'met' if g['met'] else 'NOT met':>8}  {g['goal']}: {g['value']:,.3f} ({g['bound']})"
        )
    print("load average (1 min) before, after:", result["machine"]["load_average_1min"])
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    args.json.with_suffix(".md").write_text(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
