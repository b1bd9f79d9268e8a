"""The computing part of `bench.two_hosts`: where to place an object, when it is reached, whether
the arm held through a cut and when the loop came back, the verdicts and the table. Pure: states
are the dicts `bench.joint_watch` prints (`t`, `position`, `end_effector`, `holding`)."""

from __future__ import annotations

import math

import numpy as np

from services.kinematics.planar2r import Planar2R

ARM = Planar2R()
REACH_TOL_M = 0.002
"""Reached: the end effector within 2 mm of the object (as tests/test_e2e_loop.py)."""
MID_REACH_M = 0.65
HOLD_DRIFT_RAD = 1e-3
"""Held: no joint moves more than this from where the watchdog stopped it, until the link returns."""
RELATIVES = (
    (0.06, 0.04),
    (-0.05, 0.05),
    (0.05, -0.03),
    (0.04, 0.06),
    (-0.06, -0.03),
    (0.03, -0.06),
)


def place_target(q: list[float], relative: tuple[float, float]) -> list[float]:
    """The world (x, y) at `relative` (camera frame, m) from pose `q`: of its four mirror images the
    one nearest mid-reach, so that a run of placements does not walk the arm to its workspace edge."""
    x, y = relative
    qa = np.asarray(q, dtype=float)
    candidates = [
        ARM.camera_to_world(np.asarray(c), qa) for c in ((x, y), (-x, y), (x, -y), (-x, -y))
    ]
    world = min(candidates, key=lambda w: abs(float(np.linalg.norm(w)) - MID_REACH_M))
    return [float(v) for v in world]


def ee_error(state: dict | None, target: list[float]) -> float:
    if state is None:
        return math.inf
    ee = state.get("end_effector") or ARM.fk(np.asarray(state["position"])).tolist()
    return float(np.linalg.norm(np.asarray(ee[:2]) - np.asarray(target[:2])))


def first_reached(states: list[dict], target: list[float], since: float) -> float | None:
    """The receive time of the first state at or after `since` within REACH_TOL_M of `target`."""
    for s in states:
        if s["t"] >= since and ee_error(s, target) < REACH_TOL_M:
            return s["t"]
    return None


def hold_verdict(states: list[dict], cut_t: float, mend_t: float) -> dict:
    """Did the arm hold through the cut [cut_t, mend_t)? The first `holding` state after the cut,
    how long after it that came, and the largest joint drift from there until the link returned."""
    during = [s for s in states if cut_t <= s["t"] < mend_t]
    held = next((s for s in during if s["holding"]), None)
    if held is None:
        return {"held": False, "hold_after_s": None, "drift_rad": None, "states": len(during)}
    q0 = np.asarray(held["position"])
    after = [s for s in during if s["t"] >= held["t"]]
    drift = max(float(np.max(np.abs(np.asarray(s["position"]) - q0))) for s in after)
    still = all(s["holding"] for s in after)
    return {
        "held": drift < HOLD_DRIFT_RAD and still,
        "hold_after_s": held["t"] - cut_t,
        "drift_rad": drift,
        "states": len(during),
    }


def resume_verdict(states: list[dict], mend_t: float, target: list[float]) -> dict:
    """After the link returned at `mend_t`: when the arm was driven again (the first state not
    holding) and when it reached `target`."""
    driven = next((s["t"] for s in states if s["t"] >= mend_t and not s["holding"]), None)
    reached = first_reached(states, target, mend_t)
    return {
        "resumed_after_s": None if driven is None else driven - mend_t,
        "reached_after_s": None if reached is None else reached - mend_t,
    }


def latency_budget_ms(one_host_p50_ms: float, delay_ms: float) -> float:
    """The issue's bound on the two-host end_to_end p50: one-host p50 + 2 x one-way delay + 1 ms."""
    return one_host_p50_ms + 2 * delay_ms + 1.0


def combine(runs: list[dict]) -> dict:
    """Rounds of one layout as one: objects summed, the median across rounds of each round's
    end_to_end p50 and p99 (each round's own are kept), the outages in round order."""
    if not runs:
        return {}
    stat = {
        k: [r["end_to_end"].get(k) for r in runs if r["end_to_end"].get(k) is not None]
        for k in ("p50", "p99")
    }
    return {
        "placed": sum(r["placed"] for r in runs),
        "reached": sum(r["reached"] for r in runs),
        "rounds": len(runs),
        "end_to_end": {k: float(np.median(v)) if v else None for k, v in stat.items()},
        "round_p50s": stat["p50"],
        "outages": [r["outage"] for r in runs if r.get("outage")],
        "stage_p50_ms": {
            stage: float(
                np.median(
                    [
                        r["stage_p50_ms"][stage]
                        for r in runs
                        if (r.get("stage_p50_ms") or {}).get(stage) is not None
                    ]
                )
            )
            for stage in sorted(
                {
                    st
                    for r in runs
                    for st, v in (r.get("stage_p50_ms") or {}).items()
                    if v is not None
                }
            )
        },
    }


def failures(one: dict, two: dict) -> list[str]:
    """What makes the run fail (the exit code): an object not reached on either layout, an arm that
    did not hold through a cut, a loop that did not come back to reach its object after one.
    `one`, `two`: `combine`d rounds."""
    out = []
    for name, run in (("one host", one), ("two hosts", two)):
        if run and run["reached"] < run["placed"]:
            out.append(f"{name}: {run['reached']} of {run['placed']} objects reached")
    for i, outage in enumerate((two or {}).get("outages", []), 1):
        if not outage["hold"]["held"]:
            out.append(f"cut {i}: the arm did not hold through it: {outage['hold']}")
        if outage["resume"]["reached_after_s"] is None:
            out.append(f"cut {i}: the loop did not reach its object after the link returned")
    return out


def _ms(value: float | None) -> str:
    return (
        f"{value:9.2f}" if isinstance(value, (int, float)) and math.isfinite(value) else "        –"
    )


def _s(value: float | None) -> str:
    return "–" if value is None else f"{value:.2f} s"


def table(one: dict | None, two: dict, link: dict) -> str:
    """The lines `python -m bench.two_hosts` prints; `one`, `two`: `combine`d rounds."""
    one = one or {}
    rounds = two.get("rounds", 1)
    median = (
        f" (median of {rounds} rounds' p50 and p99; one host and two hosts alternate)"
        if rounds > 1
        else ""
    )
    lines = [
        f"link: {link['kind']}, {link['delay_ms']:g} ms one way, {link['loss'] * 100:g} % loss per frame each way{median}",
        "                        one host  two hosts",
    ]
    lines.append(
        f"objects reached      {one.get('reached', '–'):>4}/{one.get('placed', '–'):<4} {two['reached']:>4}/{two['placed']:<4}"
    )
    for stat in ("p50", "p99"):
        lines.append(
            f"end_to_end {stat} (ms)  {_ms(one.get('end_to_end', {}).get(stat))}  {_ms(two['end_to_end'].get(stat))}"
        )
    crossing = "detection_transport"  # perception (robot side) to the orchestrator (compute side): the stage that crosses
    if crossing in two.get("stage_p50_ms", {}):
        lines.append(
            f"{crossing} p50 {_ms(one.get('stage_p50_ms', {}).get(crossing))}  {_ms(two['stage_p50_ms'][crossing])}"
        )
    if rounds > 1:
        per_round = lambda run: ", ".join(f"{v:.2f}" for v in run.get("round_p50s", [])) or "–"
        lines.append(f"p50 per round (ms)    one host {per_round(one)}; two hosts {per_round(two)}")
    if (
        one.get("end_to_end", {}).get("p50") is not None
        and two["end_to_end"].get("p50") is not None
    ):
        budget = latency_budget_ms(one["end_to_end"]["p50"], link["delay_ms"])
        verdict = "within" if two["end_to_end"]["p50"] <= budget else "OVER"
        lines.append(
            f"two-host p50 budget   one-host p50 + 2 x {link['delay_ms']:g} ms + 1 ms = {budget:.2f} ms: {verdict}"
        )
    for outage in two.get("outages", []):
        hold, resume = outage["hold"], outage["resume"]
        drift = "–" if hold["drift_rad"] is None else f"{hold['drift_rad'] * 1e3:.3f} mrad"
        lines.append(
            f"outage {outage['cut_s']:g} s          hold {'yes' if hold['held'] else 'NO'} (holding {_s(hold['hold_after_s'])} after the cut,"
            f" drift {drift}, {outage['error_at_mend_m'] * 1e3:.0f} mm from the new object);"
            f" driven again {_s(resume['resumed_after_s'])}, reached {_s(resume['reached_after_s'])} after the link returned"
        )
    return "\n".join(lines)
