"""Two hosts on this machine: the robot side (a router, sim_robot, perception) and the compute
side (a router linked to the robot's, pinn, orchestrator, gateway) in two network namespaces
joined by a link with 1 ms delay and 0.5 % loss each way (`bench.netns`). An object placed
through the gateway is reached across the link; with the link cut for 2 s the arm holds still,
and the loop comes back by itself to reach the object and one more. Every process and namespace
is gone afterwards.

Needs root (network namespaces); skipped, with the reason, only where they are not permitted.
"""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from bench.netns import Hosts, namespaces_permitted
from bench.two_hosts import run_outage, run_placements, start_two_hosts, wait_ready
from bench.two_hosts_calc import HOLD_DRIFT_RAD
from tests.stack.test_launcher import _gone

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

TINY_BOOTSTRAP = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500",
    "PINNBOT_API_TOKEN": "two-hosts-test",
}


def _namespaces() -> set[str]:
    listing = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, check=True
    ).stdout
    return {line.split()[0] for line in listing.splitlines() if line.strip()}


def test_the_loop_reaches_objects_across_a_lossy_link_and_holds_through_a_cut(tmp_path):
    reason = namespaces_permitted()
    if reason:
        pytest.skip(reason)
    prefix = f"pbt{os.getpid()}"
    pids: dict[str, int] = {}
    with Hosts(prefix=prefix, log_dir=tmp_path / "logs") as hosts:
        site = start_two_hosts(
            hosts,
            tmp_path / "data",
            delay_ms=1.0,
            loss=0.005,
            link_kind="auto",
            extra=TINY_BOOTSTRAP,
            token=TINY_BOOTSTRAP["PINNBOT_API_TOKEN"],
        )
        try:
            pids = {p.name: p.pid for p in hosts.processes}
            assert {f"{prefix}r", f"{prefix}c"} <= _namespaces()
            wait_ready(site, timeout=90)

            first = run_placements(site, 1, timeout=15)
            assert first["reached"] == 1, first
            assert first["end_to_end"]["count"], first

            outage = run_outage(site, cut_s=2.0, timeout=15)
            hold, resume = outage["hold"], outage["resume"]
            assert hold["held"] and hold["drift_rad"] < HOLD_DRIFT_RAD, outage
            # Held away from the object: nothing drove the arm while the link was down.
            assert outage["error_at_mend_m"] > 0.01, outage
            assert (
                resume["resumed_after_s"] is not None and resume["reached_after_s"] is not None
            ), outage
            assert outage["next"]["reached"] == 1, outage
        finally:
            site.feed.close()
    assert not ({f"{prefix}r", f"{prefix}c"} & _namespaces())
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not all(_gone(pid) for pid in pids.values()):
        time.sleep(0.1)
    assert all(_gone(pid) for pid in pids.values()), {n: p for n, p in pids.items() if not _gone(p)}
