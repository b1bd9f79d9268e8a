"""Transport tier: two pinn replicas on one shared data dir, in this process, on a loopback router.

One answer per query on the shared keys; each replica on its own keys; a deploy on one replica
served by the other at once (the publication), and by a replica that joins later (the table);
the liveliness token only once the replica serves; the bootstrap lease held by one replica at a
time and taken over when its holder stops; a temporary folder of another replica's writer kept
by a sweep.
"""

from __future__ import annotations

import json
import os
import threading
import time
from contextlib import ExitStack

import pytest
import zenoh

from services.common import keys
from services.common.bus import open_session
from services.common.messages import IKResponse
from services.common.runtime import ServiceRuntime
from services.pinn.config import PinnSettings
from services.pinn.jobs import JobRunner
from services.pinn.lease import FileLease
from services.pinn.node import PinnNode, registry_root
from services.pinn.registry import Registry, tmp_prefix
from tests.conftest import wait_until
from tests.pinn.test_node import tiny_model_ids

pytestmark = pytest.mark.transport

TARGET = {"robot": "arm0", "targets": [[0.5, 0.3]]}


@pytest.fixture
def shared_dir(tmp_path):
    ids = tiny_model_ids(registry_root(tmp_path), 2)
    Registry(registry_root(tmp_path)).deploy("arm0", ids[0])
    return tmp_path, ids


def start_replica(stack: ExitStack, router: str, data_dir, instance: str) -> PinnNode:
    settings = PinnSettings(
        zenoh_connect=[router],
        data_dir=data_dir,
        bootstrap=False,
        instance=instance,
        fleet_poll_s=0.5,
    )
    session = stack.enter_context(open_session(settings))
    runtime = stack.enter_context(ServiceRuntime(session, "pinn", instance, announce=False))
    return stack.enter_context(PinnNode(session, runtime, settings))


def answers(session, key: str, body: dict = TARGET) -> list[IKResponse]:
    replies = session.get(key, payload=json.dumps(body).encode(), timeout=5.0)
    return [
        IKResponse.model_validate_json(r.ok.payload.to_bytes()) for r in replies if r.ok is not None
    ]


def test_one_answer_on_the_shared_key_and_each_replica_on_its_own(
    shared_dir, router_endpoint, session
):
    data_dir, ids = shared_dir
    with ExitStack() as stack:
        start_replica(stack, router_endpoint, data_dir, "a")
        start_replica(stack, router_endpoint, data_dir, "b")
        for key in (keys.PINN_IK, keys.PINN_IK_API):
            for _ in range(20):
                got = answers(session, key)
                assert len(got) == 1 and got[0].ok and got[0].replica in ("a", "b"), got
        for instance in ("a", "b"):
            got = answers(session, keys.pinn_replica(instance, keys.PINN_IK))
            assert [(r.replica, r.model_id) for r in got] == [(instance, ids[0])]


def test_a_deploy_on_one_replica_is_served_by_every_replica(shared_dir, router_endpoint, session):
    data_dir, ids = shared_dir
    with ExitStack() as stack:
        a = start_replica(stack, router_endpoint, data_dir, "a")
        b = start_replica(stack, router_endpoint, data_dir, "b")
        a.deploy("arm0", ids[1])
        # The publication: b serves the new model without a restart (well within a fleet round).
        started = time.monotonic()
        wait_until(
            lambda: answers(session, keys.pinn_replica("b", keys.PINN_IK))[0].model_id == ids[1],
            timeout=5,
            what="b to follow",
        )
        assert time.monotonic() - started < 0.5
        assert b.runtime.stats().counters.get("deploys_followed", 0) >= 1
        # A replica that joins later serves what the table says.
        start_replica(stack, router_endpoint, data_dir, "c")
        assert answers(session, keys.pinn_replica("c", keys.PINN_IK))[0].model_id == ids[1]


def test_a_missed_publication_is_caught_up_from_the_table(shared_dir, router_endpoint, session):
    data_dir, ids = shared_dir
    with ExitStack() as stack:
        start_replica(stack, router_endpoint, data_dir, "a")
        Registry(registry_root(data_dir)).deploy(
            "arm0", ids[1]
        )  # written behind a's back: no notice
        wait_until(
            lambda: answers(session, keys.pinn_replica("a", keys.PINN_IK))[0].model_id == ids[1],
            timeout=5,
            what="a to re-read the table",
        )


def test_the_token_appears_only_once_the_replica_serves(shared_dir, router_endpoint, session):
    """`run`, the service's entry: a client that picks the replica the moment its token appears
    finds it answering (the token used to come before torch was imported and the model loaded)."""
    from services.pinn.node import run

    data_dir, _ = shared_dir
    first_answers: list[list[IKResponse]] = []

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT and not first_answers:
            # Not from the callback's own thread: a blocking get there would hold up Zenoh.
            threading.Thread(
                target=lambda: first_answers.append(
                    answers(session, keys.pinn_replica("late", keys.PINN_IK))
                )
            ).start()

    sub = session.liveliness().declare_subscriber(keys.alive("pinn", "late"), on_token)
    stop = threading.Event()
    settings = PinnSettings(
        zenoh_connect=[router_endpoint], data_dir=data_dir, bootstrap=False, instance="late"
    )
    service = threading.Thread(target=run, args=(settings, stop))
    service.start()
    try:
        wait_until(lambda: first_answers, timeout=30, what="the token, then an answer")
        assert (
            first_answers[0] and first_answers[0][0].ok and first_answers[0][0].replica == "late"
        ), first_answers
    finally:
        stop.set()
        service.join(10)
        sub.undeclare()


def test_the_bootstrap_lease_has_one_holder_and_passes_on(tmp_path):
    first, second = FileLease(tmp_path / "bootstrap.lock"), FileLease(tmp_path / "bootstrap.lock")
    assert first.try_acquire() and first.try_acquire()
    assert not second.try_acquire()
    first.release()
    assert second.try_acquire() and second.held
    second.release()


def test_a_sweep_keeps_another_writers_folder(tmp_path):
    root = tmp_path / "models"
    root.mkdir()
    dead, other = 2_000_000_001, 2_000_000_002  # pids beyond pid_max: nobody's
    (root / f"{tmp_prefix(dead)}m-1").mkdir()
    (root / f"{tmp_prefix(other)}m-2").mkdir()
    stale = root / f"{tmp_prefix(other)}m-3"
    stale.mkdir()
    old = time.time() - 120
    os.utime(stale, (old, old))
    runner = JobRunner(root, publish=lambda progress: None)
    removed = runner.sweep_leftovers(dead_writer=dead)
    assert sorted(removed) == sorted([f"{tmp_prefix(dead)}m-1", stale.name])
    assert (root / f"{tmp_prefix(other)}m-2").is_dir()
