"""What the stack benchmarks share: a free loopback port, a throwaway embedded stack, the first
answer of a Zenoh query, latency percentiles, the description of the machine a run was on, and
Markdown tables."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.stack.stack import EmbeddedStack


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def temp_stack(
    prefix: str,
    env: dict[str, str] | None = None,
    *,
    log_dir: Path | None = None,
    **kwargs,
) -> Iterator[EmbeddedStack]:
    """An embedded stack of its own for one run: free loopback ports for the router and the
    gateway, its data in a temporary directory (`prefix`), its logs there too unless `log_dir`
    keeps them elsewhere; `env` and `kwargs` (robots, services, pinn_replicas, ...) go to
    `EmbeddedStack`. Yields it started; on the way out, whatever happened, it is stopped (its own
    `stop`: every process group SIGTERM, SIGKILL after the grace period) and the directory removed.

    It exists because nine benches wrote this block out by hand, and one copy (bench.console)
    removed its directory only when the run succeeded. Readiness stays with the caller: the
    timeouts differ, and several benches time it from the start. Benches whose stacks share or
    pre-seed a data dir (fleet, replicas) build their own.
    """
    # Imported here: the light benches and their tests import bench.common too, and the stack's
    # module takes ~0.3 s to import.
    from services.stack.stack import EmbeddedStack

    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        root = Path(tmp)
        stack = EmbeddedStack(
            router_port=free_port(),
            http_port=free_port(),
            data_dir=root / "data",
            log_dir=log_dir or root / "logs",
            env=env,
            **kwargs,
        )
        # start() stops what it started when a process fails to start; __exit__ stops the rest.
        with stack:
            yield stack


def ask(session, key: str, body: dict | None = None, timeout: float = 5.0) -> bytes:
    """The first reply's payload; RuntimeError naming the key on an error reply or none."""
    for reply in session.get(key, payload=json.dumps(body or {}).encode(), timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise RuntimeError(f"{key}: {reply.err.payload.to_bytes()!r}")
    raise RuntimeError(f"no reply on {key}")


def pcts(samples_ms: list[float]) -> dict[str, float | int | None]:
    """p50, p99 and max (ms) and the count of latency samples; None values for none."""
    import numpy as np

    if not samples_ms:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "count": 0}
    a = np.asarray(samples_ms)
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "count": int(a.size),
    }


def machine(load_before: tuple[float, ...]) -> dict:
    """The machine a run was on, with its 1-minute load average before and after the run."""
    return {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1min": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
    }


def cpu_model() -> str:
    """The processor's model name (/proc/cpuinfo), else what `platform` knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def md_table(headers: list[str], rows: list[list], align: list[str] | None = None) -> str:
    """A Markdown table: one header row, the separator, one row per list, cells as given (already
    formatted; anything else is str()-ed). `align` gives each column "left" (`---`, the default for
    all when None) or "right" (`---:`, for columns of numbers)."""
    marks = {"left": "---|", "right": "---:|"}
    if align is not None and len(align) != len(headers):
        raise ValueError(f"{len(align)} alignments for {len(headers)} columns")
    lines = [
        "| " + " | ".join(headers) + " |",
        "|" + "".join(marks[a] for a in align or ["left"] * len(headers)),
    ]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
