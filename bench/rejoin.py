"""Rejoin: does the loop come back after a service was frozen past its Zenoh lease?

    python -m bench.rejoin [--cycles 3] [--freeze 12] [--services pinn,sim_robot,perception,orchestrator]
                           [--no-router-restart] [--stall-restart-s 5]

Runs the embedded stack with an object in the camera's view. Each cycle kills and restarts the
router (what first provoked the failure), then stops each service in turn with SIGSTOP for
`--freeze` seconds (beyond the 10 s lease, so that its peers drop it), resumes it with SIGCONT and
times how long until the loop runs again: the first joint target after SIGCONT from which targets
come steadily for 2 s, never 0.2 s apart (the camera runs at 30 Hz). A cycle that does not recover within
`--timeout` seconds counts as a failure. `--stall-restart-s 0` turns the services' in-place
restart after a stall off (services/common/stall.py), which shows what it is for.

Writes `bench/results/rejoin.json` and `bench/results/rejoin.md`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import signal
import statistics
import threading
import time
from pathlib import Path

from bench.common import md_table, temp_stack
from bench.soak import STACK_ENV, place_in_view
from services.common import keys
from services.common.bus import open_session
from services.common.messages import SceneState
from services.common.settings import ServiceSettings
from services.stack.stack import SERVICES

RESULTS = Path(__file__).resolve().parent / "results"
STEADY_S = 2.0
MAX_GAP_S = 0.2
"""The camera runs at 30 Hz: a running loop sends a joint target every ~33 ms."""


class TargetArrivals:
    """Wall times at which joint targets for arm0 arrive on the bus."""

    def __init__(self, session) -> None:
        self.times: list[float] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.joint_targets("arm0"), self._on)

    def _on(self, _sample) -> None:
        with self._lock:
            self.times.append(time.monotonic())

    def since(self, t: float) -> list[float]:
        with self._lock:
            return [x for x in self.times if x >= t]

    def close(self) -> None:
        self._sub.undeclare()


def _object_in_view(session) -> None:
    """An object in view unless the scene has one (a restarted sim starts with an empty table)."""
    with contextlib.suppress(Exception):  # sim not back yet: the caller polls
        for reply in session.get(keys.scene("arm0", "state"), timeout=0.5):
            if (
                reply.ok is not None
                and not SceneState.model_validate_json(reply.ok.payload.to_bytes()).objects
            ):
                place_in_view(session)
            return


def recovered_at(arrivals: list[float], t0: float) -> float | None:
    """The first arrival after `t0` from which targets come steadily for STEADY_S: no gap longer
    than MAX_GAP_S (a burst of queued work just after SIGCONT, then the restart's pause, is not
    a running loop)."""
    for i, t in enumerate(arrivals):
        if t < t0:
            continue
        j = i
        while j + 1 < len(arrivals) and arrivals[j + 1] - arrivals[j] <= MAX_GAP_S:
            j += 1
            if arrivals[j] - t >= STEADY_S:
                return t
    return None


def freeze_and_time(
    stack, session, targets: TargetArrivals, name: str, freeze_s: float, timeout_s: float
) -> float | None:
    stack.kill(name, signal.SIGSTOP)
    time.sleep(freeze_s)
    stack.kill(name, signal.SIGCONT)
    t_cont = time.monotonic()
    while time.monotonic() - t_cont < timeout_s:
        _object_in_view(session)
        t = recovered_at(targets.since(t_cont), t_cont)
        if t is not None:
            return t - t_cont
        time.sleep(0.25)
    return None


def write_markdown(result: dict, path: Path) -> None:
    lines = [
        "# Rejoin after a freeze (`python -m bench.rejoin`)",
        "",
        (
            f"{result['date']} on {result['machine']}; {result['cycles']} cycles, each: "
            f"{'router killed and restarted, then ' if result['router_restart'] else ''}every service in turn SIGSTOPped "
            f"{result['freeze_s']:g} s and resumed; `PINNBOT_STALL_RESTART_S={result['stall_restart_s']:g}`."
        ),
        "",
    ]
    rows = []
    for name, times in result["services"].items():
        ok = [t for t in times if t is not None]
        cells = ", ".join("—" if t is None else f"{t:.2f}" for t in times)
        median = f"{statistics.median(ok):.2f}" if ok else "—"
        rows.append([name, f"{len(ok)}/{len(times)}", cells, median])
    head = ["service", "recovered", "time to a running loop (s), per cycle", "median (s)"]
    lines += [
        md_table(head, rows, align=["left", "right", "left", "right"]),
        "",
        "— : the loop did not run again within the timeout (it stays so until a restart).",
        "",
    ]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3)
    parser.add_argument(
        "--freeze", type=float, default=12.0, help="seconds each service stays stopped"
    )
    parser.add_argument(
        "--timeout", type=float, default=30.0, help="seconds to wait for the loop after SIGCONT"
    )
    parser.add_argument(
        "--services", default=",".join(SERVICES), help="comma-separated, frozen in this order"
    )
    parser.add_argument("--no-router-restart", dest="router_restart", action="store_false")
    parser.add_argument(
        "--stall-restart-s", type=float, default=5.0, help="the services' PINNBOT_STALL_RESTART_S"
    )
    parser.add_argument("--json", type=Path, default=RESULTS / "rejoin.json")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.services.split(",") if n.strip()]
    times: dict[str, list[float | None]] = {n: [] for n in names}
    env = {**STACK_ENV, "PINNBOT_STALL_RESTART_S": str(args.stall_restart_s)}

    with temp_stack("pinnbot-rejoin-", env) as stack:
        stack.wait_ready(timeout=240)
        peer = ServiceSettings(
            zenoh_mode="peer",
            zenoh_connect=[stack.router_endpoint],
            zenoh_listen=["tcp/127.0.0.1:0"],
        )
        with open_session(peer) as session:
            targets = TargetArrivals(session)
            place_in_view(session)
            for cycle in range(args.cycles):
                if args.router_restart:
                    stack.kill("router", signal.SIGKILL)
                    time.sleep(1.5)
                    stack.restart("router")
                    time.sleep(5.0)
                for name in names:
                    took = freeze_and_time(stack, session, targets, name, args.freeze, args.timeout)
                    times[name].append(took)
                    print(
                        f"cycle {cycle}: {name} frozen {args.freeze:g} s -> "
                        + ("no loop" if took is None else f"loop again after {took:.2f} s"),
                        flush=True,
                    )
            targets.close()
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
        "cycles": args.cycles,
        "freeze_s": args.freeze,
        "router_restart": args.router_restart,
        "stall_restart_s": args.stall_restart_s,
        "services": times,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    write_markdown(result, args.json.with_suffix(".md"))
    print(args.json.with_suffix(".md").read_text())
    failures = sum(1 for ts in times.values() for t in ts if t is None)
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
