"""End to end: two pinn replicas behind one embedded stack (`pinn` = instance 0, `pinn-1` = 1).

The loop asks its robot's home replica, the gateway's `/infer` and training go to the other one;
SIGKILL the loop's replica in the middle of a run of placements and the loop goes on with the
other (no object lost, at most one IK miss), `/readyz` stays 200 and says the stack is degraded,
and the killed replica, restarted, joins again. A job runs on exactly one replica, its model is
served by both at once, and a job whose replica dies is failed with the reason.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from services.common import keys
from services.common.messages import IKResponse
from services.stack.stack import pinn_process
from tests.bus_helpers import FAULT_STACK_ENV, fault_stack, reach_new_object, try_ask
from tests.conftest import wait_until

# serial: a SIGKILLed replica's failover within one missed image, and a deployment reaching the
# other replica within 5 s, held on a quiet machine and missed with another stack beside them
# (`make test` runs the rest on two workers first).
pytestmark = [pytest.mark.e2e, pytest.mark.serial, pytest.mark.timeout(400)]

ENV = {**FAULT_STACK_ENV, "PINNBOT_PINN_FLEET_POLL_S": "0.5"}
LINE = {"kind": "line", "n_train": 30, "n_eval": 40, "n_collocation": 64}
TINY_JOB = {"dataset": LINE, "epochs": 40, "hidden": 16, "layers": 2, "deploy": True}
LONG_JOB = {"dataset": LINE, "epochs": 100_000, "hidden": 16, "layers": 2, "deploy": False}
PLACEMENTS = [
    (0.06, 0.04),
    (-0.05, 0.05),
    (0.04, -0.06),
    (-0.06, -0.03),
    (0.05, 0.05),
    (-0.04, 0.06),
]
MISSES = ("ik_unavailable", "ik_error")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with fault_stack(tmp_path_factory, "replicas", ENV, pinn_replicas=2) as s:
        yield s


def loop_home(api) -> str:
    return wait_until(
        lambda: api.get("/robots/arm0/state").json().get("ik_replica"),
        timeout=10,
        what="the loop's replica",
    )


def misses(api) -> int:
    outcomes = api.get("/robots/arm0/state").json()["outcomes"]
    return sum(outcomes.get(m, 0) for m in MISSES)


def replica_answer(bus, instance: str) -> IKResponse | None:
    raw = try_ask(
        bus, keys.pinn_replica(instance, keys.PINN_IK), {"robot": "arm0", "targets": [[0.5, 0.3]]}
    )
    return None if raw is None else IKResponse.model_validate_json(raw)


def replicas_knowing(bus, job_id: str) -> list[str]:
    knowing = []
    for instance in ("0", "1"):
        raw = try_ask(bus, keys.pinn_replica(instance, keys.pinn_jobs("list")))
        if raw is not None and job_id in {j["job_id"] for j in json.loads(raw)}:
            knowing.append(instance)
    return knowing


def wait_job(api, job_id: str, done, timeout: float = 90):
    return wait_until(
        lambda: (j := api.get(f"/train/{job_id}").json()) and done(j) and j,
        timeout=timeout,
        interval=0.1,
        what=f"job {job_id}",
    )


def test_both_replicas_serve_and_the_api_stays_off_the_loops_replica(api):
    ready = api.get("/readyz").json()
    assert ready["ready"] and ready["replicas"]["pinn"] == ["0", "1"] and ready["degraded"] == [], (
        ready
    )
    home = loop_home(api)
    served_by = {
        api.post("/infer", json={"target": [0.5, 0.3]}).json()["replica"] for _ in range(6)
    }
    assert served_by == {"0", "1"} - {home}


def test_sigkill_of_the_loops_replica_mid_run_loses_no_object(api, stack, bus, states):
    home = loop_home(api)
    misses_before = misses(api)
    reached = 0
    for i, relative in enumerate(PLACEMENTS):
        if i == len(PLACEMENTS) // 2:
            stack.kill(pinn_process(home), signal.SIGKILL)
            killed_at = time.monotonic()
        reach_new_object(bus, states, relative, timeout=20, what=f"placement {i}")
        reached += 1
    assert reached == len(PLACEMENTS)
    assert misses(api) - misses_before <= 1, api.get("/robots/arm0/state").json()["outcomes"]
    other = ({"0", "1"} - {home}).pop()
    assert loop_home(api) == other
    ready = api.get("/readyz")
    assert ready.status_code == 200, ready.json()
    assert ready.json()["degraded"] == [f"pinn: 1 of 2 replicas alive ({other})"]
    print(
        f"\nloop's replica killed: next {len(PLACEMENTS) - len(PLACEMENTS) // 2} objects reached, "
        f"{misses(api) - misses_before} IK miss(es), {time.monotonic() - killed_at:.1f} s"
    )

    stack.restart(pinn_process(home))
    wait_until(
        lambda: api.get("/readyz").json()["degraded"] == [],
        timeout=90,
        interval=0.3,
        what="the replica to join again",
    )
    assert loop_home(api) == home  # the same live set, the same home
    reach_new_object(bus, states, (0.05, -0.04), timeout=20, what="after the rejoin")


def test_a_job_runs_on_one_replica_and_its_model_reaches_both(api, bus):
    job_id = api.post("/train", json=TINY_JOB).json()["job_id"]
    done = wait_job(api, job_id, lambda j: j["status"] in ("succeeded", "failed", "cancelled"))
    assert done["status"] == "succeeded", done
    assert len(replicas_knowing(bus, job_id)) == 1
    wait_until(
        lambda: all(
            (a := replica_answer(bus, i)) is not None and a.model_id == done["model_id"]
            for i in ("0", "1")
        ),
        timeout=5,
        what="both replicas to serve the new model",
    )


def test_a_job_whose_replica_dies_is_failed_with_the_reason(api, stack, bus, states):
    job_id = api.post("/train", json=LONG_JOB).json()["job_id"]
    wait_job(api, job_id, lambda j: j["status"] == "running")
    (runner,) = replicas_knowing(bus, job_id)
    assert runner != loop_home(api)  # training stays off the loop's replica
    stack.kill(pinn_process(runner), signal.SIGKILL)
    failed = wait_job(api, job_id, lambda j: j["status"] != "running", timeout=30)
    assert failed["status"] == "failed" and "vanished" in failed["error"], failed
    reach_new_object(bus, states, (0.06, 0.04), timeout=20, what="while the job's replica is down")
    stack.restart(pinn_process(runner))
    wait_until(
        lambda: api.get("/readyz").json()["degraded"] == [],
        timeout=90,
        interval=0.3,
        what="the replica to join again",
    )
