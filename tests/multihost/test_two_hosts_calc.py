"""The pure parts of bench.two_hosts and bench.wire: the wire's delay, loss, order and cut; the
hold and resume verdicts from joint states; the placements; the verdicts that make the exit code."""

from __future__ import annotations

import random

import numpy as np

from bench.two_hosts_calc import (
    ARM,
    MID_REACH_M,
    combine,
    failures,
    first_reached,
    hold_verdict,
    latency_budget_ms,
    place_target,
    resume_verdict,
    table,
)
from bench.wire import Wire


def test_the_wire_delivers_each_frame_after_the_delay_in_order():
    wire = Wire(delay_s=0.001, loss=0.0)
    for i in range(3):
        assert wire.admit(10.0 + i * 1e-4, dst=7, frame=bytes([i]))
    assert wire.due(10.0009) == []
    assert abs(wire.timeout(10.0009) - 0.0001) < 1e-9
    assert [f for _, f in wire.due(10.01)] == [b"\x00", b"\x01", b"\x02"]
    assert wire.forwarded == 3 and wire.timeout(10.01) is None


def test_the_wire_drops_about_its_loss_and_everything_while_cut():
    wire = Wire(delay_s=0.0, loss=0.005, rng=random.Random(1))
    kept = sum(wire.admit(0.0, 1, b"x") for _ in range(100_000))
    assert 0.004 < 1 - kept / 100_000 < 0.006
    wire.cut = True
    assert not any(wire.admit(0.0, 1, b"x") for _ in range(100))
    wire.cut = False
    assert wire.admit(0.0, 1, b"x")


def _state(t, q, holding, ee=None):
    return {
        "t": t,
        "position": list(q),
        "end_effector": ee or ARM.fk(np.asarray(q)).tolist(),
        "holding": holding,
    }


def test_hold_needs_the_watchdog_and_no_drift_until_the_link_returns():
    q = [0.3, 0.9]
    held = [_state(0.0, q, False), _state(1.0, [0.3005, 0.9], False)] + [
        _state(1.5 + i * 0.1, [0.301, 0.9], True) for i in range(20)
    ]
    verdict = hold_verdict(held, cut_t=1.0, mend_t=3.0)
    assert (
        verdict["held"]
        and abs(verdict["hold_after_s"] - 0.5) < 1e-9
        and verdict["drift_rad"] < 1e-9
    )
    drifting = held + [_state(2.8, [0.31, 0.9], True)]
    assert not hold_verdict(drifting, cut_t=1.0, mend_t=3.0)["held"]
    never = [_state(1.0 + i * 0.1, q, False) for i in range(20)]
    assert hold_verdict(never, cut_t=1.0, mend_t=3.0) == {
        "held": False,
        "hold_after_s": None,
        "drift_rad": None,
        "states": 20,
    }


def test_resume_is_the_first_driven_state_and_the_reach_after_the_link_returns():
    q0, q1 = np.array([0.3, 0.9]), np.array([0.5, 0.8])
    target = ARM.fk(q1).tolist()
    states = [
        _state(2.0, q0, True),
        _state(3.5, q0, False),
        _state(3.9, (q0 + q1) / 2, False),
        _state(4.2, q1, False),
    ]
    assert resume_verdict(states, mend_t=3.0, target=target) == {
        "resumed_after_s": 0.5,
        "reached_after_s": 1.2000000000000002,
    }
    assert first_reached(states, target, since=4.3) is None
    assert resume_verdict(states[:1], mend_t=3.0, target=target) == {
        "resumed_after_s": None,
        "reached_after_s": None,
    }


def test_placements_stay_near_mid_reach_and_in_view():
    q = [0.3, 0.9]
    for rel in ((0.06, 0.04), (-0.05, 0.05)):
        world = np.asarray(place_target(q, rel))
        mirrors = [
            ARM.camera_to_world(np.asarray(m), np.asarray(q))
            for m in (rel, (-rel[0], rel[1]), (rel[0], -rel[1]), (-rel[0], -rel[1]))
        ]
        assert any(np.allclose(world, m) for m in mirrors)
        assert abs(np.linalg.norm(world) - MID_REACH_M) == min(
            abs(np.linalg.norm(m) - MID_REACH_M) for m in mirrors
        )


def _run(reached, placed, p50=5.0):
    return {
        "placed": placed,
        "reached": reached,
        "end_to_end": {"p50": p50, "p99": 9.0, "count": 100},
    }


def test_failures_name_an_unreached_object_and_a_bad_outage():
    ok_outage = {
        "cut_s": 3.0,
        "hold": {"held": True, "hold_after_s": 0.0, "drift_rad": 0.0},
        "resume": {"resumed_after_s": 1.0, "reached_after_s": 1.1},
        "error_at_cut_m": 0.07,
        "error_at_mend_m": 0.07,
    }
    assert failures(combine([_run(5, 5)]), combine([{**_run(7, 7), "outage": ok_outage}])) == []
    assert failures(combine([_run(5, 5), _run(4, 5)]), combine([_run(7, 7)])) == [
        "one host: 9 of 10 objects reached"
    ]
    bad = {
        **ok_outage,
        "hold": {"held": False},
        "resume": {"resumed_after_s": None, "reached_after_s": None},
    }
    assert (
        len(
            failures(
                combine([_run(5, 5)]),
                combine([{**_run(7, 7), "outage": ok_outage}, {**_run(7, 7), "outage": bad}]),
            )
        )
        == 2
    )
    lines = table(
        combine([_run(5, 5, 3.8)]),
        combine([{**_run(7, 7, 6.2), "outage": ok_outage}]),
        {"kind": "wire", "delay_ms": 1.0, "loss": 0.005},
    )
    assert "6.80 ms: within" in lines and "hold yes" in lines and "7/7" in lines
    assert latency_budget_ms(3.8, 1.0) == 6.8


def test_rounds_combine_into_sums_and_medians():
    both = combine([_run(5, 5, 3.0), _run(4, 5, 9.0), _run(5, 5, 4.0)])
    assert (both["placed"], both["reached"], both["rounds"]) == (15, 14, 3)
    assert both["end_to_end"]["p50"] == 4.0 and both["round_p50s"] == [3.0, 9.0, 4.0]
    assert "p50 per round (ms)    one host 3.00, 9.00, 4.00" in table(
        both, both, {"kind": "wire", "delay_ms": 1.0, "loss": 0.005}
    )
    assert combine([]) == {}
