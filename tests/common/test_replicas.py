"""The pure choices of `services.common.replicas`: homes by rendezvous hashing, API turns."""

from __future__ import annotations

from collections import Counter

from services.common.replicas import ApiTurns, home, homes, least_loaded

ROBOTS = [f"arm{i}" for i in range(40)]


def test_no_replica_no_home():
    assert home("arm0", []) is None
    assert least_loaded(["arm0"], []) == []
    assert ApiTurns(["arm0"]).next([]) is None


def test_every_process_computes_the_same_homes_whatever_the_order():
    assert {r: home(r, ["0", "1", "2"]) for r in ROBOTS} == {
        r: home(r, ["2", "0", "1"]) for r in ROBOTS
    }


def test_homes_spread_over_the_replicas():
    counts = homes(ROBOTS, ["0", "1"])
    assert sum(counts.values()) == len(ROBOTS)
    assert min(counts.values()) >= 10, counts  # 40 robots: no replica left nearly idle


def test_a_lost_replica_moves_only_its_own_robots():
    before = {r: home(r, ["0", "1", "2"]) for r in ROBOTS}
    after = {r: home(r, ["0", "2"]) for r in ROBOTS}
    moved = {r for r in ROBOTS if before[r] != after[r]}
    assert moved == {r for r in ROBOTS if before[r] == "1"}
    assert all(after[r] in ("0", "2") for r in ROBOTS)


def test_a_joining_replica_takes_robots_only_for_itself():
    before = {r: home(r, ["0", "1"]) for r in ROBOTS}
    after = {r: home(r, ["0", "1", "2"]) for r in ROBOTS}
    assert all(after[r] in (before[r], "2") for r in ROBOTS)
    assert any(after[r] == "2" for r in ROBOTS)


def test_api_work_goes_to_the_replica_the_loop_does_not_use():
    loop_home = home("arm0", ["0", "1"])
    turns = ApiTurns(["arm0"])
    chosen = {turns.next(["0", "1"]) for _ in range(10)}
    assert chosen == {"0", "1"} - {loop_home}


def test_api_turns_alternate_among_equally_loaded_replicas():
    turns = ApiTurns(["arm0"])
    replicas = ["0", "1", "2"]
    spread = Counter(turns.next(replicas) for _ in range(100))
    assert set(spread) == set(replicas) - {home("arm0", replicas)}
    assert max(spread.values()) - min(spread.values()) <= 1


def test_one_replica_takes_everything():
    assert home("arm0", ["0"]) == "0"
    assert ApiTurns(["arm0"]).next(["0"]) == "0"
