"""`make bench`: every benchmark in turn; JSON and markdown under bench/results/."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

# (module, extra args). Each writes bench/results/<name>.json and <name>.md itself.
BENCHMARKS = [
    ("bench.paper", ["--json", str(RESULTS / "paper.json")]),
    ("bench.ik_speed", ["--json", str(RESULTS / "ik_speed.json")]),
    ("bench.loop", ["--json", str(RESULTS / "loop.json")]),
    ("bench.ik_spatial", []),
]


def main() -> int:
    RESULTS.mkdir(parents=True, exist_ok=True)
    failed = []
    for module, args in BENCHMARKS:
        print(f"== {module}", flush=True)
        rc = subprocess.call([sys.executable, "-m", module, *args])
        if rc != 0:
            failed.append(module)
    if failed:
        print("failed:", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
