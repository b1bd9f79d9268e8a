"""`make demo` = `python -m services.stack.demo`: the whole pinnbot story in one command.

Starts the embedded stack (a Zenoh router and the five services, the gateway among them) with a fresh data
dir under `out/demo/`, runs the RPA pipeline `rpa/pipeline.robot` against it as a subprocess of
this Python (`python -m robot --rpa --outputdir out/rpa ...`), prints a short summary from
`out/demo/summary.json` (objects reached, final errors, the model's metrics, per-stage latency)
and where the report is, stops the stack, and exits non-zero if any task failed.

The gateway and router take their usual ports (8080, 7447) when free, free ones otherwise, so a
`make up` already running does not stop the demo. Extra `--variable NAME:VALUE` options go to
Robot Framework, e.g. `python -m services.stack.demo --variable EPOCHS:2000`.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from services.stack.stack import PROJECT_ROOT, EmbeddedStack, StackError

PIPELINE = PROJECT_ROOT / "rpa" / "pipeline.robot"
DEFAULT_ROUTER_PORT = 7447
DEFAULT_HTTP_PORT = 8080


def port_or_free(preferred: int) -> int:
    """`preferred` if nothing listens on it on loopback, else a free port."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", preferred))
            return preferred
        except OSError:
            pass
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def robot_command(
    base_url: str,
    output_dir: Path,
    demo_dir: Path,
    variables: list[str] | None = None,
    api_token: str | None = None,
    python: str = sys.executable,
) -> list[str]:
    """The Robot Framework run of the pipeline against `base_url`, writing into the given folders."""
    cmd = [
        python,
        "-m",
        "robot",
        "--rpa",
        "--outputdir",
        str(output_dir),
        "--consolecolors",
        "off",
        # The log opens with the plots, the latency table and the summary shown.
        "--expandkeywords",
        "name:Log *",
        "--expandkeywords",
        "name:Write Summary",
        "--variable",
        f"BASE_URL:{base_url}",
        "--variable",
        f"DEMO_DIR:{demo_dir}",
    ]
    if api_token:
        cmd += ["--variable", f"API_TOKEN:{api_token}"]
    for variable in variables or []:
        cmd += ["--variable", variable]
    return [*cmd, str(PIPELINE)]


def _ms(value: object) -> str:
    return (
        f"{value:8.2f}" if isinstance(value, (int, float)) and math.isfinite(value) else "       –"
    )


def format_summary(summary: dict) -> str:
    """The few lines `make demo` prints from summary.json."""
    lines = []
    metrics = summary.get("metrics") or {}
    if summary.get("model_id"):
        acc, rmse = metrics.get("accuracy_pct"), metrics.get("rmse_deg")
        quality = ", ".join(
            part
            for part in (
                f"accuracy {acc:.1f} %" if isinstance(acc, (int, float)) else "",
                f"RMSE {rmse:.3f}°" if isinstance(rmse, (int, float)) else "",
            )
            if part
        )
        seconds = summary.get("training_seconds")
        took = f" in {seconds:.0f} s" if isinstance(seconds, (int, float)) else ""
        lines.append(
            f"model      {summary['model_id']}{took}: {quality} on the untrained part of the line"
        )
    placements, reached = summary.get("placements", 0), summary.get("reached", 0)
    on_line = (
        (
            f" ({summary.get('line_reached', 0)} of {summary.get('line_placements', 0)} on the line,"
            f" the rest waypoints)"
        )
        if summary.get("line_placements") != placements
        else ""
    )
    lines.append(f"objects    {reached} of {placements} reached{on_line}")
    errors = [e for e in summary.get("final_errors_m") or [] if isinstance(e, (int, float))]
    if errors:
        lines.append(
            f"final err  max {max(errors) * 1e3:.2f} mm, mean {sum(errors) / len(errors) * 1e3:.2f} mm"
        )
    latency = summary.get("latency_ms") or {}
    if latency:
        lines.append("latency    stage                  p50 (ms)  p99 (ms)")
        for stage, v in latency.items():
            lines.append(f"           {stage:<20} {_ms(v.get('p50'))}  {_ms(v.get('p99'))}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=PROJECT_ROOT / "out", help="output root (default out/)"
    )
    parser.add_argument(
        "--router-port", type=int, default=None, help="default 7447, or a free port if taken"
    )
    parser.add_argument(
        "--http-port", type=int, default=None, help="default 8080, or a free port if taken"
    )
    parser.add_argument(
        "--ready-timeout", type=float, default=180.0, help="seconds for the stack to be ready"
    )
    parser.add_argument(
        "--variable",
        action="append",
        default=[],
        metavar="NAME:VALUE",
        help="passed to Robot Framework (e.g. EPOCHS:2000, PLACEMENTS:6)",
    )
    args = parser.parse_args(argv)

    started = time.monotonic()
    demo_dir = (args.out / "demo").resolve()
    rpa_dir = (args.out / "rpa").resolve()
    # A fresh demo each time: the data dir (registry, job store), logs and plots of the last run go.
    shutil.rmtree(demo_dir, ignore_errors=True)
    demo_dir.mkdir(parents=True)
    router_port = args.router_port or port_or_free(DEFAULT_ROUTER_PORT)
    http_port = args.http_port or port_or_free(DEFAULT_HTTP_PORT)
    stack = EmbeddedStack(
        router_port=router_port,
        http_port=http_port,
        data_dir=demo_dir / "data",
        log_dir=demo_dir / "logs",
    )
    print(
        f"pinnbot demo: starting the stack (router tcp/127.0.0.1:{router_port}, gateway {stack.base_url}, "
        f"logs {demo_dir / 'logs'})",
        flush=True,
    )
    rc = 1
    try:
        with stack:
            stack.wait_ready(timeout=args.ready_timeout)
            print(
                f"stack ready after {time.monotonic() - started:.1f} s; running {PIPELINE.relative_to(PROJECT_ROOT)}",
                flush=True,
            )
            print(f"web console {stack.base_url}/ (watch the run live)", flush=True)
            rc = subprocess.call(
                robot_command(stack.base_url, rpa_dir, demo_dir, args.variable), cwd=PROJECT_ROOT
            )
            print("stopping the stack", flush=True)
    except StackError as exc:
        print(f"the stack failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130

    summary_path = demo_dir / "summary.json"
    print()
    if summary_path.exists():
        print(format_summary(json.loads(summary_path.read_text())))
    else:
        print(f"no summary at {summary_path}")
    print(f"report     {rpa_dir / 'report.html'}  (log: {rpa_dir / 'log.html'})")
    print(
        f"summary    {summary_path}; plots {', '.join(sorted(p.name for p in demo_dir.glob('*.png'))) or 'none'}"
    )
    print(
        f"{'PASS' if rc == 0 else 'FAIL'} in {time.monotonic() - started:.0f} s"
        + (
            ""
            if rc == 0
            else f" (robot exit code {rc}: {rc} task(s) failed)"
            if rc < 250
            else f" (robot exit code {rc})"
        )
    )
    return 0 if rc == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
