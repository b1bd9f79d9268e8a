"""N robots in one stack: per-robot latency, reach and CPU, and where this machine runs out.

    python -m bench.fleet                       # N = 1, 2, 4, 8, 12, 16 planar arms, 4 objects each
    python -m bench.fleet --sizes 1,4 --objects 3 --geometries "0.5,0.4 0.4,0.35"

For each N, an embedded stack with N planar arms (`EmbeddedStack(robots=...)`: a sim_robot and a
perception per robot, one orchestrator, pinn and gateway) comes up; then every robot, at the same
time, gets objects placed one after another in its camera's view (the next once the last is
settled or timed out). Measured per robot:

- `end_to_end` p50/p99 of its loop over the measurement window (`GET /robots/{id}/latency?window_s=`);
- objects reached: settled within 1 mm (sim ground truth) for 0.2 s, and the time it took;
- CPU of its own processes (sim_robot.<id> + perception.<id>, from /proc utime + stime), and
  of the shared ones (orchestrator, pinn, gateway, router) and the whole machine over the window
  (the machine is shared: other engineers' load shows there).

The target (issue 14) at N = 4: every robot reaches every object and each robot's end_to_end p50
≤ 2 × the N = 1 p50 of the same run. Writes bench/results/fleet.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pinnbot_client import Client

from bench.common import ask, free_port, md_table
from services.common import keys
from services.common.bus import open_session
from services.common.messages import JointState, SceneObject, SceneState, ServiceStats
from services.common.settings import ServiceSettings
from services.kinematics.planar2r import Planar2R
from services.stack.robots import RobotSpec
from services.stack.stack import EmbeddedStack

RESULTS = Path(__file__).resolve().parent / "results"
SETTLE_TOL_M = 0.001
SETTLE_HOLD_S = 0.2
OBJECT_TIMEOUT_S = 8.0
"""An object not settled on within this long counts as missed (the loop reaches one in ~1 s)."""
DWELL_S = 2.0
"""Each object stays this long at least (the loop keeps centring it), so that every robot's loop
contributes ~60 frames per object to its latency window."""
P50_FACTOR = 2.0
CAMERA_HZ = 30.0
"""sim_robot's default camera rate: each image starts one loop cycle."""
CLK_TCK = os.sysconf("SC_CLK_TCK")
SHARED = ("orchestrator", "pinn", "gateway", "router")


# ---------------------------------------------------------------- /proc


def _tree(pid: int) -> list[int]:
    pids, todo = [], [pid]
    while todo:
        p = todo.pop()
        pids.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                todo.extend(int(c) for c in (task / "children").read_text().split())
            except OSError:
                pass
    return pids


def _cpu_s(pid: int) -> float:
    """utime + stime of `pid` (s); 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def process_cpu(stack: EmbeddedStack) -> dict[str, dict[int, float]]:
    """process name → {pid: CPU seconds so far} of it and its children (pinn's training worker)."""
    return {name: {p: _cpu_s(p) for p in _tree(pid)} for name, pid in stack.pids.items()}


def cpu_between(
    before: dict[str, dict[int, float]], after: dict[str, dict[int, float]], window_s: float
) -> dict[str, float]:
    """process name → cores used over the window: each pid alive at the end, from its start value
    (0 for a pid born in the window; a child that ended in it is not counted)."""
    return {
        name: sum(t - before.get(name, {}).get(pid, 0.0) for pid, t in pids.items()) / window_s
        for name, pids in after.items()
    }


def sim_counters(session, robots: list[RobotSpec]) -> dict[str, dict[str, int]]:
    """robot → its sim_robot's counters (joint_states, images, realtime_skips, ...)."""
    return {
        r.robot_id: ServiceStats.model_validate_json(
            ask(session, keys.stats("sim_robot", r.robot_id))
        ).counters
        for r in robots
    }


def machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of the whole machine since boot, from /proc/stat."""
    values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)
    return float(sum(values) - idle), float(sum(values))


# ---------------------------------------------------------------- one robot's objects


class _Arm:
    """One robot as the bench drives it: its geometry and its end effector (sim ground truth)."""

    def __init__(self, session, robot: str, arm: Planar2R) -> None:
        self.robot = robot
        self.arm = arm
        self._lock = threading.Lock()
        self.history: list[tuple[float, np.ndarray]] = []
        self._sub = session.declare_subscriber(keys.joint_states(robot), self._on)

    def _on(self, sample) -> None:
        s = JointState.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.history.append((time.monotonic(), np.asarray(s.end_effector[:2])))
            del self.history[:-4000]

    def since(self, t: float) -> list[tuple[float, np.ndarray]]:
        with self._lock:
            return [h for h in self.history if h[0] >= t]

    def close(self) -> None:
        self._sub.undeclare()


def _settled_at(
    samples: list[tuple[float, np.ndarray]], target: np.ndarray, t0: float
) -> float | None:
    """Seconds after t0 at which the end effector came within SETTLE_TOL_M and stayed SETTLE_HOLD_S."""
    inside_since = None
    for t, ee in samples:
        if float(np.linalg.norm(ee - target)) <= SETTLE_TOL_M:
            inside_since = t if inside_since is None else inside_since
            if t - inside_since >= SETTLE_HOLD_S:
                return inside_since - t0
        else:
            inside_since = None
    return None


def place_one(session, arm: _Arm, rng: np.random.Generator) -> dict:
    scene = SceneState.model_validate_json(ask(session, keys.scene(arm.robot, "state")))
    q = np.asarray(scene.joint_positions)
    geometry = arm.arm
    for _ in range(200):
        radius, angle = rng.uniform(0.04, 0.10), rng.uniform(-math.pi, math.pi)
        relative = np.array([radius * math.cos(angle), radius * math.sin(angle)])
        world = geometry.camera_to_world(relative, q)
        if geometry.r_min + 0.05 < float(np.hypot(*world)) < geometry.r_max - 0.03:
            break
    obj = SceneObject.model_validate_json(
        ask(session, keys.scene(arm.robot, "place"), {"position": world.tolist()})
    )
    t0 = time.monotonic()
    target = np.asarray(obj.position)
    settle = None
    while time.monotonic() - t0 < OBJECT_TIMEOUT_S:
        time.sleep(0.1)
        settle = _settled_at(arm.since(t0), target, t0)
        if settle is not None and time.monotonic() - t0 >= DWELL_S:
            break
    tail = [float(np.linalg.norm(ee - target)) for _, ee in arm.since(time.monotonic() - 0.1)]
    ask(session, keys.scene(arm.robot, "remove"), {"object_id": obj.object_id})
    return {
        "object": obj.position,
        "settle_time_s": settle,
        "final_error_mm": round(1e3 * float(np.median(tail)), 3) if tail else None,
    }


def drive(session, arm: _Arm, n_objects: int, seed: int, out: dict) -> None:
    rng = np.random.default_rng(seed)
    try:
        out[arm.robot] = [place_one(session, arm, rng) for _ in range(n_objects)]
    except Exception as exc:  # noqa: BLE001 - reported in the result, the other robots go on
        out[arm.robot] = [{"error": f"{type(exc).__name__}: {exc}"}]


# ---------------------------------------------------------------- one stack of N robots


def robots_for(n: int, geometries: list[tuple[float, float]]) -> list[RobotSpec]:
    return [RobotSpec(f"arm{i}", "planar2r", geometries[i % len(geometries)]) for i in range(n)]


def run_size(
    n: int,
    n_objects: int,
    geometries: list[tuple[float, float]],
    seed_registry: Path | None,
    workdir: Path,
) -> dict:
    robots = robots_for(n, geometries)
    data = workdir / f"n{n}" / "data"
    if seed_registry is not None and (seed_registry / "deployments.json").exists():
        shutil.copytree(seed_registry, data / "models", ignore=shutil.ignore_patterns(".tmp-*"))
    env = {"PINNBOT_PINN_TRAIN_NICE": "0", "PINNBOT_PINN_FLEET_POLL_S": "1"}
    stack = EmbeddedStack(
        router_port=free_port(),
        http_port=free_port(),
        data_dir=data,
        log_dir=workdir / f"n{n}" / "logs",
        env=env,
        robots=robots,
    )
    with stack:
        started = time.monotonic()
        stack.wait_ready(timeout=120 + 30 * n)
        ready_s = time.monotonic() - started
        settings = ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])
        with (
            open_session(settings) as session,
            Client(stack.base_url, timeout=30) as api,
        ):
            described = {r.robot_id: r.description for r in api.robots()}
            arms = [
                _Arm(session, r.robot_id, Planar2R(*described[r.robot_id]["link_lengths"]))
                for r in robots
            ]
            time.sleep(1.0)  # the loop's first frames (warm caches) out of the window
            sim0 = sim_counters(session, robots)
            cpu0, machine0, t0 = process_cpu(stack), machine_busy(), time.monotonic()
            placements: dict[str, list[dict]] = {}
            threads = [
                threading.Thread(target=drive, args=(session, a, n_objects, 1000 + i, placements))
                for i, a in enumerate(arms)
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            window = time.monotonic() - t0
            cpu1, machine1 = process_cpu(stack), machine_busy()
            sim1 = sim_counters(session, robots)
            latency = {
                a.robot: api.latency(a.robot, window_s=round(window + 1, 1)).stages for a in arms
            }
            for a in arms:
                a.close()
        if seed_registry is not None and not (seed_registry / "deployments.json").exists():
            shutil.copytree(data / "models", seed_registry, ignore=shutil.ignore_patterns(".tmp-*"))
    cpu = cpu_between(cpu0, cpu1, window)
    busy = (machine1[0] - machine0[0]) / max(1.0, machine1[1] - machine0[1]) * (os.cpu_count() or 1)
    per_robot = {}
    for r in robots:
        runs = placements.get(r.robot_id, [])
        e2e = latency[r.robot_id].get("end_to_end", {})
        rate = {
            k: (sim1[r.robot_id].get(k, 0) - sim0[r.robot_id].get(k, 0))
            for k in ("joint_states", "images", "realtime_skips")
        }
        per_robot[r.robot_id] = {
            "link_lengths": list(r.link_lengths),
            "end_to_end_p50_ms": e2e.get("p50"),
            "end_to_end_p99_ms": e2e.get("p99"),
            "end_to_end_count": e2e.get("count"),
            "reached": sum(1 for p in runs if p.get("settle_time_s") is not None),
            "objects": n_objects,
            "settle_time_s_max": max(
                (p["settle_time_s"] for p in runs if p.get("settle_time_s") is not None),
                default=None,
            ),
            # sim_robot keeps wall-clock time at 200 Hz joint states and 30 Hz images while it gets
            # the CPU it needs; a starved one falls behind and skips ahead (realtime_skips).
            "joint_state_hz": round(rate["joint_states"] / window, 1),
            "camera_hz": round(rate["images"] / window, 1),
            "realtime_skips": rate["realtime_skips"],
            "cpu_cores": round(
                cpu.get(f"sim_robot.{r.robot_id}", 0.0) + cpu.get(f"perception.{r.robot_id}", 0.0),
                3,
            ),
            "cpu_sim_robot": round(cpu.get(f"sim_robot.{r.robot_id}", 0.0), 3),
            "cpu_perception": round(cpu.get(f"perception.{r.robot_id}", 0.0), 3),
            "placements": runs,
        }
    return {
        "n": n,
        "ready_s": round(ready_s, 1),
        "window_s": round(window, 1),
        "robots": per_robot,
        "cpu_shared_cores": {name: round(cpu.get(name, 0.0), 3) for name in SHARED},
        "cpu_stack_cores": round(sum(cpu.values()), 3),
        "cpu_machine_busy_cores": round(busy, 3),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def verdict(sizes: list[dict]) -> dict:
    """Per N: all reached, worst p50 / N = 1's p50, and the first N that fails the target."""
    base = sizes[0]["robots"]
    base_p50 = float(
        np.median(
            [r["end_to_end_p50_ms"] for r in base.values() if r["end_to_end_p50_ms"] is not None]
        )
    )
    rows, first_fail = [], None
    cores = os.cpu_count() or 1
    for s in sizes:
        p50s = [r["end_to_end_p50_ms"] for r in s["robots"].values()]
        worst = max((p for p in p50s if p is not None), default=None)
        all_reached = all(r["reached"] == r["objects"] for r in s["robots"].values())
        ratio = None if worst is None else worst / base_p50
        ok = all_reached and ratio is not None and ratio <= P50_FACTOR
        reasons = []
        if not all_reached:
            missed = sum(r["objects"] - r["reached"] for r in s["robots"].values())
            reasons.append(
                f"{missed} of {sum(r['objects'] for r in s['robots'].values())} objects not settled within 1 mm in {OBJECT_TIMEOUT_S:g} s"
            )
        if ratio is None or ratio > P50_FACTOR:
            reasons.append(
                f"worst end_to_end p50 {worst if worst is None else round(worst, 2)} ms = {ratio if ratio is None else round(ratio, 2)} × N = 1's"
            )
        cams = [r.get("camera_hz") for r in s["robots"].values() if r.get("camera_hz") is not None]
        if cams and min(cams) < 0.9 * CAMERA_HZ:
            reasons.append(
                f"a sim_robot fell behind real time (camera {min(cams):g} Hz of {CAMERA_HZ:g})"
            )
        if s["cpu_machine_busy_cores"] >= 0.9 * cores:
            reasons.append(
                f"the machine was {s['cpu_machine_busy_cores']:.2f} of {cores} cores busy"
            )
        rows.append(
            {
                "n": s["n"],
                "ok": ok,
                "worst_p50_ratio": None if ratio is None else round(ratio, 2),
                "all_reached": all_reached,
                "reasons": reasons,
            }
        )
        if not ok and first_fail is None:
            first_fail = s["n"]
    # The stack's own CPU against N (least squares) over the sizes whose sim_robots all kept real
    # time (a starved stack uses less than it needs): what each robot adds, and where the stack
    # alone would fill the machine's cores.
    fed = [
        s
        for s in sizes
        if all((r.get("camera_hz") or 0) >= 0.9 * CAMERA_HZ for r in s["robots"].values())
    ]
    fed = fed if len(fed) >= 2 else sizes
    ns = np.array([s["n"] for s in fed], dtype=float)
    stack_cpu = np.array([s["cpu_stack_cores"] for s in fed])
    slope, intercept = (
        np.polyfit(ns, stack_cpu, 1) if len(ns) >= 2 else (float("nan"), float("nan"))
    )
    full_at = (cores - intercept) / slope if slope > 0 else None
    return {
        "base_p50_ms": round(base_p50, 3),
        "rows": rows,
        "first_failing_n": first_fail,
        "stack_cores_per_robot": round(float(slope), 3),
        "stack_cores_fixed": round(float(intercept), 3),
        "stack_fills_cores_at_n": None if full_at is None else round(float(full_at), 1),
    }


def run(sizes: list[int], n_objects: int, geometries: list[tuple[float, float]]) -> dict:
    load_before = os.getloadavg()
    results = []
    with tempfile.TemporaryDirectory(prefix="pinnbot-fleet-") as tmp:
        seed = Path(tmp) / "registry-seed"
        for n in sizes:
            print(f"N = {n} ...", flush=True)
            results.append(run_size(n, n_objects, geometries, seed, Path(tmp)))
            r = results[-1]
            print(
                f"  ready {r['ready_s']} s, stack {r['cpu_stack_cores']} cores, machine {r['cpu_machine_busy_cores']} busy; "
                + ", ".join(
                    f"{k}: p50 {v['end_to_end_p50_ms']} ms, {v['reached']}/{v['objects']}"
                    for k, v in r["robots"].items()
                ),
                flush=True,
            )
    return {
        "bench": "fleet",
        "stamp": time.time(),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_average_1min": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        },
        "objects_per_robot": n_objects,
        "geometries": [list(g) for g in geometries],
        "sizes": results,
        "verdict": verdict(results),
        "target": f"at N = 4 every robot reaches every object and each robot's end_to_end p50 <= {P50_FACTOR:g} x the N = 1 p50",
    }


def _f(x, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def markdown(result: dict) -> str:
    m, v = result["machine"], result["verdict"]
    lines = [
        "# N robots in one stack (`python -m bench.fleet`)",
        "",
        (
            f"Planar arms (link lengths {', '.join('+'.join(f'{x:g}' for x in g) + ' m' for g in result['geometries'])}), "
            f"{result['objects_per_robot']} objects each, placed one after another in the camera's view, every robot at the same "
            f"time; reached = settled within 1 mm (sim ground truth) for 0.2 s within {OBJECT_TIMEOUT_S:g} s. "
            f"{m['cpus']} cores, Python {m['python']}; 1-minute load average before/after: {m['load_average_1min'][0]} / "
            f"{m['load_average_1min'][1]} (the machine is shared with other engineers' work: their load is in 'machine busy')."
        ),
        "",
        f"Target: {result['target']}.",
        "",
    ]
    sizes = []
    for s, row in zip(result["sizes"], v["rows"]):
        robots = s["robots"].values()
        p50 = [r["end_to_end_p50_ms"] for r in robots if r["end_to_end_p50_ms"] is not None]
        p99 = [r["end_to_end_p99_ms"] for r in robots if r["end_to_end_p99_ms"] is not None]
        reached = sum(r["reached"] for r in robots)
        total = sum(r["objects"] for r in robots)
        cpu = float(np.median([r["cpu_cores"] for r in robots]))
        cams = [r.get("camera_hz") for r in robots if r.get("camera_hz") is not None]
        cores = [cpu, s["cpu_shared_cores"]["orchestrator"], s["cpu_shared_cores"]["pinn"]]
        cores += [s["cpu_stack_cores"], s["cpu_machine_busy_cores"]]
        sizes.append(
            [s["n"], s["ready_s"]]
            + [f"{_f(float(np.median(p50)) if p50 else None)} / {_f(max(p50) if p50 else None)}"]
            + [_f(max(p99) if p99 else None), _f(row["worst_p50_ratio"]), f"{reached}/{total}"]
            + [_f(min(cams) if cams else None, 1)]
            + [f"{c:.2f}" for c in cores]
            + ["✅" if row["ok"] else "❌ " + "; ".join(row["reasons"])]
        )
    head = ["N", "ready (s)", "end_to_end p50 median / worst (ms)", "worst p99 (ms)"]
    head += ["worst p50 / N=1", "reached", "slowest camera (Hz)", "CPU per robot (cores)"]
    head += ["orchestrator", "pinn", "stack", "machine busy", ""]
    lines += [
        md_table(head, sizes, align=["right"] * 12 + ["left"]),
        "",
        (
            "CPU per robot is its own sim_robot + perception (utime + stime over the window); orchestrator and pinn serve "
            "every robot. 'machine busy' is /proc/stat over the same window, everyone's processes included."
        ),
        "",
        (
            f"First N that misses the target: {v['first_failing_n'] or 'none of those run'}. The stack's own CPU grows by "
            f"{v['stack_cores_per_robot']:.3f} cores per robot (fit over the N whose sim_robots all kept real time; "
            f"{v['stack_cores_fixed']:.2f} fixed): by itself it "
            f"would fill the {m['cpus']} cores at N ≈ {v['stack_fills_cores_at_n']}."
        ),
        "",
        "## Per robot",
        "",
        md_table(
            ["N", "robot", "link lengths (m)", "end_to_end p50 / p99 (ms)", "samples", "reached"]
            + ["slowest settle (s)", "CPU sim / perception (cores)", "joint states / camera (Hz)"]
            + ["realtime skips"],
            [
                [s["n"], robot, "+".join(f"{x:g}" for x in r["link_lengths"])]
                + [f"{_f(r['end_to_end_p50_ms'])} / {_f(r['end_to_end_p99_ms'])}"]
                + [r["end_to_end_count"], f"{r['reached']}/{r['objects']}"]
                + [_f(r["settle_time_s_max"])]
                + [f"{r['cpu_sim_robot']:.2f} / {r['cpu_perception']:.2f}"]
                + [f"{r.get('joint_state_hz', '–')} / {r.get('camera_hz', '–')}"]
                + [r.get("realtime_skips", "–")]
                for s in result["sizes"]
                for robot, r in s["robots"].items()
            ],
            align=["right", "left", "left"] + ["right"] * 7,
        ),
        "",
    ]
    return "\n".join(lines)


def _geometries(text: str) -> list[tuple[float, float]]:
    out = []
    for item in text.split():
        l1, l2 = (float(v) for v in item.split(","))
        out.append((l1, l2))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1,2,4,8,12,16", help="robot counts, comma-separated")
    parser.add_argument(
        "--objects", type=int, default=4, help="objects per robot, one after another"
    )
    parser.add_argument(
        "--geometries",
        default="0.5,0.4",
        help='link lengths the robots cycle through, e.g. "0.5,0.4 0.4,0.35"',
    )
    parser.add_argument("--json", type=Path, default=RESULTS / "fleet.json")
    parser.add_argument("--md", type=Path, default=RESULTS / "fleet.md")
    args = parser.parse_args(argv)
    sizes = [int(v) for v in args.sizes.split(",")]
    result = run(sizes, args.objects, _geometries(args.geometries))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    args.md.write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
