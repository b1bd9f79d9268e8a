"""The loop in a cell with obstacles: every reachable object reached, and the arm touching nothing.

    python -m bench.loop_obstacles [--arm kuka_iiwa] [--objects 10] [--obstacles 5] [--seed 0]

Runs the embedded stack with a spatial arm (its default bootstrap model), declares `--obstacles`
pillars, boxes and balls on the table around the camera's first view — where the objects will
go, so that the arm works between them — then places objects one at a time in the camera's
view, each at least `CLEARANCE_M` beyond every obstacle's footprint, and watches what the loop
does with each:

- **reached**: the camera eye over the object within `REACH_TOL_M` (2 mm), held `HOLD_S`;
- **blocked**: the loop's state lists it (every solution, or the straight joint-space way to
  every solution, collides), and the loop went on;
- **missed**: neither within `TIMEOUT_S`.

At the end the simulator's count of arm contacts with obstacles (`SceneState.arm_contacts`, a
PyBullet contact query every step) must be 0. `--baseline` runs the same cell again (same
seed: the same obstacles, objects drawn the same way) with the loop ignoring them
(`PINNBOT_ORCHESTRATOR_AVOID_COLLISIONS=false`), to show what the guard keeps the arm from.
Writes `bench/results/loop_obstacles_<arm>.{json,md}`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import ask, machine, md_table, temp_stack
from bench.loop import ArmView, _States
from services.common import keys
from services.common.bus import open_session
from services.common.messages import LoopState, Obstacle, RobotDescription, SceneObject, SceneState
from services.common.settings import ServiceSettings

RESULTS = Path(__file__).resolve().parent / "results"
REACH_TOL_M = 0.002
HOLD_S = 0.3
TIMEOUT_S = 15.0
"""The first guarded answer waits for pinn to build the arm's collision model (seconds)."""
CLEARANCE_M = 0.05
"""An object lies this far outside every obstacle's footprint (the camera must see it)."""
SPACING_M = 0.14
"""Obstacles' centres at least this far apart, so that objects fit between them."""
PILLAR_HEIGHT_M = (0.15, 0.45)
"""Some lower than the camera's height over an object (0.35 m), some taller: the arm works over
the low ones and must come down beside the tall ones."""
VIEW_RING_M = (0.10, 0.30)
"""Obstacles go this far from the camera's first view centre: around where objects appear."""


def obstacles_around(centre: np.ndarray, arm: ArmView, n: int, rng) -> list[dict]:
    """`n` obstacles on the table in a ring around `centre` (x, y), inside the arm's object ring:
    pillars (cylinders), boxes turned about z, and balls held above the table."""
    out: list[dict] = []
    for _ in range(2000):
        if len(out) == n:
            break
        r, a = rng.uniform(*VIEW_RING_M), rng.uniform(-math.pi, math.pi)
        xy = centre + r * np.array([math.cos(a), math.sin(a)])
        if not arm.placeable(xy) or any(
            np.hypot(*(xy - o["position"][:2])) < SPACING_M for o in out
        ):
            continue
        kind = ("cylinder", "box", "sphere")[len(out) % 3]
        if kind == "cylinder":
            h = rng.uniform(*PILLAR_HEIGHT_M)
            shape = {"radius": rng.uniform(0.025, 0.04), "height": h}
            z = h / 2
        elif kind == "box":
            size = [rng.uniform(0.04, 0.07), rng.uniform(0.04, 0.07), rng.uniform(*PILLAR_HEIGHT_M)]
            yaw = rng.uniform(-math.pi, math.pi)
            shape = {"size": size, "orientation": [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]}
            z = size[2] / 2
        else:
            shape = {"radius": rng.uniform(0.03, 0.045)}
            z = rng.uniform(0.15, 0.3)
        out.append({"shape": kind, "position": [float(xy[0]), float(xy[1]), z], **shape})
    if len(out) < n:
        raise RuntimeError(f"only {len(out)} of {n} obstacles fit around the first view")
    return out


def footprint_radius(o: Obstacle) -> float:
    """The radius of a circle on the table that holds the obstacle's footprint."""
    if o.shape == "box":
        return 0.5 * math.hypot(o.size[0], o.size[1])
    return float(o.radius)


def clear_of(world: np.ndarray, obstacles: list[Obstacle]) -> bool:
    return all(
        np.hypot(*(world - np.asarray(o.position[:2]))) > footprint_radius(o) + CLEARANCE_M
        for o in obstacles
    )


def place_clear(session, arm: ArmView, obstacles: list[Obstacle], rng) -> SceneObject:
    """An object in the camera's view, inside the arm's ring and clear of every obstacle."""
    scene = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state")))
    q = np.asarray(scene.joint_positions)
    for _ in range(500):
        radius, angle = rng.uniform(0.03, 0.12), rng.uniform(-math.pi, math.pi)
        world = arm.world_of(np.array([radius * math.cos(angle), radius * math.sin(angle)]), q)
        if arm.placeable(world) and clear_of(world, obstacles):
            body = {"position": world.tolist()}
            return SceneObject.model_validate_json(ask(session, keys.scene("arm0", "place"), body))
    raise RuntimeError("no place in view clear of the obstacles")


def watch(session, states: _States, arm: ArmView, obj: SceneObject) -> dict:
    """What the loop did with one object: reached, blocked or missed, and when."""
    target = np.asarray(obj.position)
    t0 = time.time()
    within_since = None
    while time.time() - t0 < TIMEOUT_S:
        time.sleep(0.05)
        history = states.since(time.time() - 0.1)
        if history:
            error = float(np.linalg.norm(arm.eye_xy(history[-1][1]) - target))
            if error < REACH_TOL_M:
                within_since = within_since or time.time()
                if time.time() - within_since >= HOLD_S:
                    return {"outcome": "reached", "after_s": within_since - t0, "error_m": error}
            else:
                within_since = None
        loop = LoopState.model_validate_json(ask(session, keys.loop("arm0", "state")))
        if any(np.hypot(*(np.asarray(b) - target)) < 0.01 for b in loop.blocked):
            return {"outcome": "blocked", "after_s": time.time() - t0, "error_m": None}
    return {"outcome": "missed", "after_s": None, "error_m": None}


def run(
    arm_name: str,
    n_objects: int,
    n_obstacles: int,
    seed: int,
    guarded: bool = True,
    clearance_m: float | None = None,
) -> dict:
    """One run; `guarded` false: the loop ignores the obstacles (the baseline); `clearance_m`:
    pinn's `path_clearance_m` (None: its default)."""
    rng = np.random.default_rng(seed)
    arm = ArmView(arm_name)
    load_before = os.getloadavg()
    env = {"PINNBOT_ARM": arm_name}
    if clearance_m is not None:
        env["PINNBOT_PINN_PATH_CLEARANCE_M"] = str(clearance_m)
    if not guarded:
        env["PINNBOT_ORCHESTRATOR_AVOID_COLLISIONS"] = "false"
    with temp_stack("pinnbot-bench-", env) as stack:
        stack.wait_ready(timeout=300)
        settings = ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])
        with open_session(settings) as session:
            description = RobotDescription.model_validate_json(
                ask(session, keys.description("arm0"))
            )
            arm.reach = tuple(description.object_reach_m)
            states = _States(session)
            time.sleep(0.5)
            scene = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state")))
            centre = arm.world_of(np.zeros(2), np.asarray(scene.joint_positions))
            declared = [
                Obstacle.model_validate_json(ask(session, keys.scene("arm0", "obstacle_add"), body))
                for body in obstacles_around(centre, arm, n_obstacles, rng)
            ]
            runs = []
            for _ in range(n_objects):
                obj = place_clear(session, arm, declared, rng)
                outcome = watch(session, states, arm, obj)
                ask(session, keys.scene("arm0", "remove"), {"object_id": obj.object_id})
                time.sleep(0.3)  # the loop sees it gone before the next one appears
                now = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state")))
                runs.append({"object": obj.position, **outcome, "contacts": now.arm_contacts})
            scene = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state")))
            loop = LoopState.model_validate_json(ask(session, keys.loop("arm0", "state")))
            states.close()
    counts = {k: sum(r["outcome"] == k for r in runs) for k in ("reached", "blocked", "missed")}
    return {
        "bench": "loop_obstacles",
        "arm": arm_name,
        "guarded": guarded,
        "path_clearance_m": clearance_m,
        "seed": seed,
        "stamp": time.time(),
        "machine": machine(load_before),
        "obstacles": [o.model_dump(mode="json") for o in declared],
        "objects": runs,
        **counts,
        "arm_contacts": scene.arm_contacts,
        "loop_outcomes": loop.outcomes,
    }


def markdown(r: dict, baseline: dict | None = None) -> str:
    n = len(r["objects"])
    reachable = n - r["blocked"]
    after = [o["after_s"] for o in r["objects"] if o["outcome"] == "reached"]
    lines = [
        f"# The loop among obstacles: {r['arm']}",
        "",
        (
            f"`python -m bench.loop_obstacles --arm {r['arm']} --objects {n} "
            f"--obstacles {len(r['obstacles'])} --seed {r['seed']}`; {r['machine']['cpus']} CPUs, "
            f"load {r['machine']['load_average_1min'][0]} before, "
            f"{r['machine']['load_average_1min'][1]} after; the way to each solution checked "
            "with "
            + (
                f"{r['path_clearance_m'] * 100:g} cm"
                if r.get("path_clearance_m") is not None
                else "pinn's default clearance (`PINNBOT_PINN_PATH_CLEARANCE_M`, 1 cm)"
            )
            + " from the obstacles and the table."
        ),
        "",
        md_table(
            ["", "measured", "goal", "met"],
            [
                [
                    "reachable objects reached (2 mm, held)",
                    f"{r['reached']}/{reachable}",
                    "all",
                    "✅" if r["reached"] == reachable and reachable > 0 else "❌",
                ],
                ["blocked (every way collides), skipped", str(r["blocked"]), "reported", ""],
                ["missed (neither within 15 s)", str(r["missed"]), "0", _ok(r["missed"] == 0)],
                [
                    "arm contacts with obstacles",
                    str(r["arm_contacts"]),
                    "0",
                    _ok(not r["arm_contacts"]),
                ],
                [
                    "time to reach, median",
                    f"{np.median(after):.2f} s" if after else "–",
                    "",
                    "",
                ],
            ],
        ),
        "",
        "Obstacles: "
        + ", ".join(
            f"{o['shape']} at ({o['position'][0]:.2f}, {o['position'][1]:.2f})"
            for o in r["obstacles"]
        )
        + ".",
        "",
    ]
    if baseline is not None:
        lines += [
            (
                "The same cell (same seed, objects drawn the same way) with the loop ignoring the obstacles "
                "(`PINNBOT_ORCHESTRATOR_AVOID_COLLISIONS=false`, `--baseline`): "
                f"{baseline['reached']}/{len(baseline['objects'])} reached, "
                f"{baseline['arm_contacts']} arm contacts with obstacles."
            ),
            "",
        ]
    return "\n".join(lines)


def _ok(met: bool) -> str:
    return "✅" if met else "❌"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arm", choices=("kuka_iiwa", "franka_panda"), default="kuka_iiwa")
    parser.add_argument("--objects", type=int, default=10)
    parser.add_argument("--obstacles", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--baseline", action="store_true", help="also run the loop ignoring the obstacles"
    )
    parser.add_argument(
        "--clearance", type=float, default=None, help="pinn's path clearance, m (default its own)"
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--md", type=Path, default=None)
    args = parser.parse_args(argv)
    result = run(args.arm, args.objects, args.obstacles, args.seed, clearance_m=args.clearance)
    baseline = None
    if args.baseline:
        baseline = run(args.arm, args.objects, args.obstacles, args.seed, guarded=False)
        result["baseline"] = baseline
    json_path = args.json or RESULTS / f"loop_obstacles_{args.arm}.json"
    md_path = args.md or RESULTS / f"loop_obstacles_{args.arm}.md"
    json_path.write_text(json.dumps(result, indent=2))
    md_path.write_text(markdown(result, baseline))
    print(markdown(result, baseline))
    met = result["missed"] == 0 and result["arm_contacts"] == 0 and result["reached"] > 0
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
