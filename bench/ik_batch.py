"""Batch IK over HTTP: JSON vs Apache Arrow vs pinn's own solve, on a real stack.

    python -m bench.ik_batch [--json bench/results/ik_batch.json] [--repeats 3] [--pinn-replicas 1]

Starts an embedded stack for the planar arm (and then one for the KUKA iiwa), and times, each the
median of `--repeats` calls on a kept-alive connection, encoding and decoding on the client side
included: `POST /infer` through `pinnbot_client.Client.infer` (`arrow=True` for Arrow,
`arrow=False` for JSON), against the same solve in this process (`ik_requests.answer_batch` on
the model the stack serves, loaded from its registry):

- 65,536 planar targets: JSON, Arrow, and Arrow written by hand (the reference the client's own
  encoding is measured against: issue 29 asks the client within 10 % of it), and in process;
- 1,048,576 planar targets: Arrow (chunked by the gateway over the pinn replicas) and in process;
- 10,000 spatial poses (7 joints): JSON, Arrow and in process.

Prints targets/s of each and the ratio of each HTTP time to the in-process one (issue 29's goal:
binary within 1.5× of the solver's own time), and writes the JSON (and a markdown beside it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pyarrow as pa
from pinnbot_client import Client
from pyarrow import ipc

from services.common import ik_wire
from services.common.ik_wire import IKBatch

ARROW = "application/vnd.apache.arrow.stream"
RESULTS = Path(__file__).resolve().parent / "results"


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


def row(name: str, n: int, seconds: float, solver_s: float | None) -> dict:
    out = {"case": name, "targets": n, "seconds": seconds, "targets_per_s": n / seconds}
    if solver_s is not None:
        out["ratio_to_solver"] = seconds / solver_s
    return out


def planar(stack, repeats: int) -> list[dict]:
    from services.kinematics.planar2r import Planar2R
    from services.pinn import ik_requests

    arm = Planar2R()
    rng = np.random.default_rng(0)
    models = served(stack)
    rows = []
    arrow, json_only = clients(stack)
    with arrow, json_only, httpx.Client(base_url=stack.base_url, timeout=300) as http:
        for n in (65_536, 1_048_576):
            angle = rng.uniform(-np.pi, np.pi, n)
            radius = rng.uniform(arm.r_min + 0.02, arm.r_max - 0.02, n)
            targets = np.c_[radius * np.cos(angle), radius * np.sin(angle)]
            solve_s, q_in = timed(
                lambda t=targets: (
                    ik_requests.answer_batch(
                        IKBatch(ik_wire.TARGETS, t), models, "bench"
                    ).joint_positions
                ),
                repeats,
            )
            rows.append(row(f"planar {n} in process", n, solve_s, None))
            arrow_s, q_arrow = timed(lambda t=targets: arrow.infer(t).joint_positions, repeats)
            assert np.allclose(q_arrow, q_in, atol=1e-9), "Arrow answered other joints"
            rows.append(row(f"planar {n} HTTP Arrow", n, arrow_s, solve_s))
            if n <= 65_536:
                hand_s, q_hand = timed(
                    lambda t=targets: post_arrow(http, {"x": t[:, 0], "y": t[:, 1]}), repeats
                )
                assert np.array_equal(q_hand, q_arrow), "the client's Arrow differs from by hand"
                rows.append(row(f"planar {n} HTTP Arrow by hand", n, hand_s, solve_s))
                rows[-2]["ratio_to_hand_written"] = arrow_s / hand_s
                json_s, q_json = timed(
                    lambda t=targets: json_only.infer(t).joint_positions, repeats
                )
                assert np.allclose(q_json, q_in, atol=1e-9), "JSON answered other joints"
                rows.append(row(f"planar {n} HTTP JSON", n, json_s, solve_s))
    return rows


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


def stack_for(root: Path, env: dict[str, str], replicas: int):
    from services.stack.stack import EmbeddedStack
    from tests.conftest import free_port

    return EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=root / "data",
        log_dir=root / "logs",
        env=env,
        pinn_replicas=replicas,
    )


def markdown(result: dict) -> str:
    lines = [
        "# Batch IK over HTTP (`python -m bench.ik_batch`)",
        "",
        f"pinn replicas: {result['pinn_replicas']}, chunk {result['chunk_rows']} rows, median of {result['repeats']}",
        "",
        "| case | targets | s | targets/s | × in-process |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        ratio = f"{r['ratio_to_solver']:.2f}" if "ratio_to_solver" in r else ""
        lines.append(
            f"| {r['case']} | {r['targets']:,} | {r['seconds']:.3f} | {r['targets_per_s']:,.0f} | {ratio} |"
        )
    lines += [
        "",
        "HTTP rows through `pinnbot_client` (its encoding and decoding included); "
        + ", ".join(
            f"{r['case']}: ×{r['ratio_to_hand_written']:.2f} of the request by hand"
            for r in result["rows"]
            if "ratio_to_hand_written" in r
        ),
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=RESULTS / "ik_batch.json")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pinn-replicas", type=int, default=1)
    parser.add_argument("--chunk-rows", type=int, default=65_536)
    parser.add_argument("--no-spatial", action="store_true")
    args = parser.parse_args(argv)
    base_env = {
        "PINNBOT_GATEWAY_INFER_CHUNK_ROWS": str(args.chunk_rows),
        "PINNBOT_PINN_TRAIN_NICE": "0",
    }
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="ik-batch-") as tmp:
        with stack_for(Path(tmp) / "planar", base_env, args.pinn_replicas) as stack:
            stack.wait_ready(timeout=300)
            rows += planar(stack, args.repeats)
        if not args.no_spatial:
            env = {**base_env, "PINNBOT_ARM": "kuka_iiwa", "PINNBOT_PINN_BOOTSTRAP_SPATIAL_S": "20"}
            with stack_for(Path(tmp) / "spatial", env, args.pinn_replicas) as stack:
                stack.wait_ready(timeout=300)
                rows += spatial(stack, args.repeats)
    result = {
        "pinn_replicas": args.pinn_replicas,
        "chunk_rows": args.chunk_rows,
        "repeats": args.repeats,
        "rows": rows,
    }
    for r in rows:
        ratio = f"  ×{r['ratio_to_solver']:.2f} of in-process" if "ratio_to_solver" in r else ""
        if "ratio_to_hand_written" in r:
            ratio += f", ×{r['ratio_to_hand_written']:.2f} of by hand"
        print(f"{r['case']:<32} {r['seconds'] * 1e3:9.1f} ms {r['targets_per_s']:12,.0f}/s{ratio}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    args.json.with_suffix(".md").write_text(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
