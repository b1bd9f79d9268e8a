"""One change to the loop measured A against B in the same run: `bench.loop` in turn, A B, B A, ...

    python -m bench.loop_ab --b 'ZENOH_RUNTIME=(tx: (handover: rx))' [--a 'NAME=VALUE'] \\
        [--rounds 3] [--placements 4] [--arm planar2r] [--json FILE]

Each round runs the whole `bench.loop` (a fresh embedded stack) once with the environment of A and
once with B's, the order swapped every round, so that the machine's drift over the run falls on
both alike. It prints, per figure, each side's median over the rounds and the median of the
per-round ratios B/A (below 1: B is faster), beside the load average before and after each run.
The figures: the loop's end to end p50 and p99, the IK query inside the loop (p50), the IK round
trip back to back (peer, p50) and the stack's idle CPU (% of one core).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from bench import loop
from bench.common import md_table

FIGURES = {
    "end to end p50 (ms)": lambda r: r["stages"]["end_to_end"]["p50_ms"],
    "end to end p99 (ms)": lambda r: r["stages"]["end_to_end"]["p99_ms"],
    "IK in the loop p50 (ms)": lambda r: r["stages"]["ik"]["p50_ms"],
    "IK back to back p50 (ms)": lambda r: r["ik_rtt_peer_direct"]["p50_ms"],
    "idle CPU (% of a core)": lambda r: r["idle_cpu"]["total"],
}


def parse_env(items: list[str]) -> dict[str, str]:
    env = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"expected NAME=VALUE, got {item!r}")
        env[name] = value
    return env


def compare(
    a_env: dict, b_env: dict, rounds: int, placements: int, arm: str, log_dir: Path | None = None
) -> dict:
    runs: dict[str, list[dict]] = {"A": [], "B": []}
    for i in range(rounds):
        order = ("A", "B") if i % 2 == 0 else ("B", "A")
        for side in order:
            env = a_env if side == "A" else b_env
            logs = None if log_dir is None else log_dir / f"round{i + 1}_{side}"
            result = loop.run(placements, i, 200, arm, log_dir=logs, extra_env=env)
            runs[side].append(result)
            print(
                f"round {i + 1} {side}: e2e p50 {FIGURES['end to end p50 (ms)'](result):.2f} ms, "
                f"load {result['machine']['load_average_1min']}",
                flush=True,
            )
    rows = {}
    for name, get in FIGURES.items():
        a = [get(r) for r in runs["A"]]
        b = [get(r) for r in runs["B"]]
        rows[name] = {
            "A": a,
            "B": b,
            "A_median": statistics.median(a),
            "B_median": statistics.median(b),
            "ratio_B_over_A": statistics.median(y / x for x, y in zip(a, b) if x),
        }
    return {
        "bench": "loop_ab",
        "arm": arm,
        "a_env": a_env,
        "b_env": b_env,
        "rounds": rounds,
        "placements": placements,
        "figures": rows,
        "loads": {s: [r["machine"]["load_average_1min"] for r in runs[s]] for s in runs},
    }


def markdown(r: dict) -> str:
    def env(e: dict) -> str:
        return " ".join(f"`{k}={v}`" for k, v in e.items()) or "(as is)"

    table = md_table(
        ["figure", "A median", "B median", "B/A (median of rounds)", "A rounds", "B rounds"],
        [
            [
                name,
                f"{f['A_median']:.2f}",
                f"{f['B_median']:.2f}",
                f"{f['ratio_B_over_A']:.2f}",
                ", ".join(f"{v:.2f}" for v in f["A"]),
                ", ".join(f"{v:.2f}" for v in f["B"]),
            ]
            for name, f in r["figures"].items()
        ],
    )
    return "\n".join(
        [
            f"# bench.loop A/B ({r['arm']}, {r['rounds']} rounds, {r['placements']} placements)",
            "",
            f"A: {env(r['a_env'])}; B: {env(r['b_env'])}.",
            "",
            table,
            "",
            f"Load (1 min, before/after each run): A {r['loads']['A']}, B {r['loads']['B']}.",
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", action="append", default=[], help="NAME=VALUE for A (repeat)")
    parser.add_argument("--b", action="append", default=[], help="NAME=VALUE for B (repeat)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--placements", type=int, default=4)
    parser.add_argument(
        "--arm", choices=("planar2r", "kuka_iiwa", "franka_panda"), default="planar2r"
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument(
        "--log-dir", type=Path, default=None, help="keep each run's service logs under it"
    )
    args = parser.parse_args(argv)
    try:
        a_env, b_env = parse_env(args.a), parse_env(args.b)
    except ValueError as exc:
        parser.error(str(exc))
    result = compare(a_env, b_env, args.rounds, args.placements, args.arm, args.log_dir)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
