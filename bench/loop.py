"""The closed loop's latency, reach and footprint, beside the paper's Table 1 latencies.

    python -m bench.loop --json bench/results/loop.json [--placements 10]
    python -m bench.loop --arm kuka_iiwa        # or franka_panda: bench/results/loop_<arm>.{json,md}
    python -m bench.loop --urdf tests/data/arms/five_axis_gripper_arm.urdf --tip tool0
        # a user's arm given as its URDF (or xacro, `--xacro-args "a:=1 b:=2"`):
        # bench/results/loop_<file stem>.{json,md}

Runs the embedded stack (router + four services as processes, free loopback ports, a fresh data
dir), places objects one after another in the camera's view, and measures:

- per-stage latency p50/p99 of the loop (the orchestrator's tracker, from the trace stamps);
- the IK query round trip over Zenoh from this process (client via the router, and as a peer
  talking to the pinn service directly, which is how the orchestrator reaches it);
- for each placement, the settled end-effector error and the time to settle (within 1 mm); for a
  spatial arm the end effector is the camera's view centre (where its optical axis meets the
  table), brought onto the object;
- the resident memory of the whole stack (sum of RSS of its processes and their children);
- that only the pinn process (and its training worker) mapped libtorch.

Writes the JSON and `bench/results/loop.md`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import ask, machine, md_table, temp_stack
from services.common import keys
from services.common.bus import open_session
from services.common.messages import (
    JointState,
    RobotDescription,
    SceneObject,
    SceneState,
    ServiceStats,
)
from services.common.robots import know_arm
from services.common.settings import ServiceSettings
from services.kinematics import tool_camera, workspace
from services.kinematics.planar2r import Planar2R
from services.kinematics.rotations import matrix_quaternion
from services.orchestrator.latency import percentile
from services.sim_robot.config import SimRobotSettings
from services.stack.robots import RobotSpec, parse_robot
from services.stack.stack import PROJECT_ROOT, EmbeddedStack

RESULTS = Path(__file__).resolve().parent / "results"
ARM = Planar2R()
SETTLE_TOL_M = 0.001
SETTLE_HOLD_S = 0.2
"""Settled = within SETTLE_TOL_M for this long without leaving."""
OBSERVE_S = 2.5
IDLE_WINDOW_S = 5.0
"""How long the stack's CPU is measured with nothing in view, before the first placement."""
REACH_MARGIN_M = 0.02
"""A spatial arm's objects go this far inside its described object ring."""
PLACE_NEAREST_M, PLACE_FARTHEST_M = 0.04, 0.12
"""How far from the camera's view centre an object is placed (m; at most `PLACE_IN_VIEW` of the
view's half width, for a camera that looks from low)."""
PLACE_IN_VIEW = 0.8
URDF_READY_TIMEOUT_S = 300
"""pinn bootstraps a URDF arm's model from its description alone at first start (~150 s here)."""

PAPER_MS = {
    "detection": 25.0,
    "bridge": 12.0,
    "ik": 2.0,
    "publish": 1.5,
    "end_to_end": 40.5,
}
# The loop's goals of issue 30 (idle, on this kind of machine); the back-to-back RTT's of issue 1.
TARGETS = {
    "end_to_end_p50_ms": 2.5,
    "end_to_end_p99_ms": 6.0,
    "ik_in_loop_p50_ms": 0.5,
    "ik_rtt_p50_ms": 0.5,
    "rss_gib": 1.5,
    "settle_error_m": 0.001,
    "settle_time_s": 1.0,
}


class ArmView:
    """What the bench needs of an arm: where its end effector is over the table, where a
    camera-frame point lies on the table, where objects may go, and a typical IK request."""

    def __init__(self, name: str, description: RobotDescription | None = None) -> None:
        self.name = name
        self.spatial = name != "planar2r"
        self.description = description
        """A URDF arm's (read from the bus once the stack is up; its `arm` is the key)."""
        self.reach: tuple[float, float] = (
            tuple(description.object_reach_m) if description is not None else (0.0, math.inf)
        )
        """[near, far] of a spatial arm's described object ring (m), set once it is read."""

    @classmethod
    def described(cls, description: RobotDescription) -> ArmView:
        """A URDF arm, made known in this process from its description."""
        know_arm(description)
        return cls(description.arm, description)

    def view_xy(self, q: np.ndarray) -> np.ndarray:
        """Where the loop has brought the arm: the planar arm's end effector; the table point a
        spatial arm's camera centres (its optical axis meets the table there)."""
        if not self.spatial:
            return ARM.fk(q)
        return self.world_of(np.zeros(2), q)

    def view_error(self, q: np.ndarray, target: np.ndarray) -> float:
        """How far `view_xy` is from `target` (m); inf where the camera does not look at the
        table at all (an arm that looks from whatever side it can may turn it away)."""
        try:
            return float(np.linalg.norm(self.view_xy(q) - target))
        except ValueError:
            return math.inf

    def world_of(self, relative: np.ndarray, q: np.ndarray) -> np.ndarray:
        if not self.spatial:
            return ARM.camera_to_world(relative, q)
        eye, rotation = tool_camera.camera_pose(self.name, q)
        return tool_camera.table_point(
            eye, rotation, relative, tool_camera.camera_depth(eye, rotation)
        )[:2]

    def view_half_width(self, q: np.ndarray) -> float:
        """Half the width of the table a spatial arm's camera sees at joints q (m; the sim's
        default field of view): an object placed farther from the view centre is out of view."""
        if not self.spatial:
            return math.inf
        eye, rotation = tool_camera.camera_pose(self.name, q)
        depth = tool_camera.camera_depth(eye, rotation)
        return depth * math.tan(math.radians(SimRobotSettings().fov_deg) / 2)

    def placeable(self, world: np.ndarray) -> bool:
        r = float(np.hypot(*world))
        if not self.spatial:
            return ARM.r_min + 0.05 < r < ARM.r_max - 0.03
        # the ring the arm's description gives (sim_robot plans it from the chain), a margin in
        near, far = self.reach
        headings = self.description.object_headings_rad if self.description else []
        arc = (headings[0], headings[1]) if len(headings) == 2 else None
        return near + REACH_MARGIN_M < r < far - REACH_MARGIN_M and workspace.within_headings(
            arc, float(world[0]), float(world[1])
        )

    def ik_payload(self, q_ready: np.ndarray | None) -> bytes:
        if not self.spatial:
            return json.dumps({"targets": [[0.45, 0.35]], "joint_positions": [0.3, 0.9]}).encode()
        chain = tool_camera.arm_chain(self.name)
        q = chain.mid_pose() if q_ready is None else q_ready
        if self.description is not None:
            return self._urdf_ik_payload(chain, np.asarray(q, dtype=float))
        goal = tool_camera.tip_pose_for_camera(self.name, [0.5, 0.1, 0.35], 0.2)
        pose = {"position": goal[:3, 3].tolist(), "orientation": matrix_quaternion(goal[:3, :3])}
        return json.dumps({"poses": [pose], "joint_positions": np.asarray(q).tolist()}).encode()

    def _urdf_ik_payload(self, chain, q: np.ndarray) -> bytes:
        """The camera looking straight down from the described view height over a table point
        in the middle of the described reach, on the ready camera's heading from the base; an
        arm of fewer than six joints aims (only the tool z axis must be met), as the loop asks."""
        d = self.description
        eye, rotation = tool_camera.camera_pose(self.name, q)
        near, far = d.object_reach_m if len(d.object_reach_m) == 2 else (0.4, 0.75)
        heading = math.atan2(eye[1], eye[0]) if np.hypot(eye[0], eye[1]) > 1e-6 else 0.0
        radius = 0.5 * (near + far)
        height = d.view_height_m if d.view_height_m > 0 else 0.35
        point = [radius * math.cos(heading), radius * math.sin(heading), 0.0]
        try:
            yaw = tool_camera.camera_yaw(rotation)
        except ValueError:
            yaw = heading
        if d.look_distance_m > 0:  # as the loop asks an arm that aims its camera nowhere
            mount = np.asarray(d.camera_in_tip, dtype=float)
            return json.dumps(
                {
                    "poses": [{"position": point}],
                    "joint_positions": q.tolist(),
                    "tool_point_m": tool_camera.look_point(mount, d.look_distance_m).tolist(),
                }
            ).encode()
        goal = tool_camera.tip_pose_viewing(self.name, point, height, d.view_tilt_rad, yaw)
        pose = {"position": goal[:3, 3].tolist(), "orientation": matrix_quaternion(goal[:3, :3])}
        request = {"poses": [pose], "joint_positions": q.tolist()}
        if chain.dof < 6:
            request["aim"] = True
        return json.dumps(request).encode()


# ---------------------------------------------------------------- /proc


def _children(pid: int) -> list[int]:
    out = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            text = (task / "children").read_text().split()
            out.extend(int(c) for c in text)
    except OSError:
        pass
    return out


def _tree(pid: int) -> list[int]:
    pids, todo = [], [pid]
    while todo:
        p = todo.pop()
        pids.append(p)
        todo.extend(_children(p))
    return pids


def _rss_bytes(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _maps_torch(pid: int) -> bool:
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _cpu_ticks(pid: int) -> int:
    """utime + stime of one process and of its children it has reaped (cutime + cstime: a
    training worker that ends within the window keeps its share), clock ticks; 0 when gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return sum(int(f) for f in fields[11:15])


def idle_cpu(stack: EmbeddedStack, seconds: float) -> dict:
    """The CPU the stack spends with nothing in view (the camera running, the loop idle): per
    service and in total, as a percentage of one core, over `seconds`."""

    def ticks() -> dict[str, int]:
        return {name: sum(_cpu_ticks(p) for p in _tree(pid)) for name, pid in stack.pids.items()}

    before, t0 = ticks(), time.monotonic()
    time.sleep(seconds)
    after, elapsed = ticks(), time.monotonic() - t0
    hz = os.sysconf("SC_CLK_TCK")
    per = {n: round(100.0 * (after[n] - before.get(n, 0)) / hz / elapsed, 1) for n in after}
    return {"window_s": round(elapsed, 2), "percent_of_one_core": per, "total": sum(per.values())}


def footprint(stack: EmbeddedStack) -> dict:
    per_service = {}
    torch_in = []
    for name, pid in stack.pids.items():
        tree = _tree(pid)
        per_service[name] = sum(_rss_bytes(p) for p in tree)
        if any(_maps_torch(p) for p in tree):
            torch_in.append(name)
    total = sum(per_service.values())
    return {
        "rss_mib": {k: round(v / 2**20, 1) for k, v in per_service.items()},
        "rss_total_gib": round(total / 2**30, 3),
        "torch_loaded_in": sorted(torch_in),
        "only_pinn_has_torch": torch_in == ["pinn"],
    }


# ---------------------------------------------------------------- the bus


class _States:
    def __init__(self, session) -> None:
        self._lock = threading.Lock()
        self.history: list[tuple[float, np.ndarray]] = []
        self._sub = session.declare_subscriber(keys.joint_states("arm0"), self._on)

    def _on(self, sample) -> None:
        s = JointState.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.history.append((time.time(), np.asarray(s.position)))
            del self.history[:-5000]

    def since(self, t: float) -> list[tuple[float, np.ndarray]]:
        with self._lock:
            return [h for h in self.history if h[0] >= t]

    def close(self) -> None:
        self._sub.undeclare()


def ik_rtt(session, n: int, payload: bytes) -> dict:
    import zenoh

    querier = session.declare_querier(
        keys.PINN_IK, timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE
    )
    times = []
    for i in range(n + 50):
        t0 = time.perf_counter()
        for reply in querier.get(payload=payload):
            assert reply.ok is not None and b'"ok":true' in reply.ok.payload.to_bytes()
            break
        if i >= 50:  # warm-up
            times.append((time.perf_counter() - t0) * 1e3)
    querier.undeclare()
    times.sort()
    return {"p50_ms": percentile(times, 0.5), "p99_ms": percentile(times, 0.99), "n": n}


def place_and_settle(session, states: _States, rng: np.random.Generator, arm: ArmView) -> dict:
    scene = SceneState.model_validate_json(ask(session, keys.scene("arm0", "state")))
    q = np.asarray(scene.joint_positions)
    # 4-12 cm from the view centre, within the view: an arm planned to look from low (a random
    # 7-joint chain: 9 cm, ±5 cm of table in view) gets its objects nearer the centre
    try:
        farthest = min(PLACE_FARTHEST_M, PLACE_IN_VIEW * arm.view_half_width(q))
    except ValueError as exc:  # the optical axis points away from the table
        raise RuntimeError(f"the camera does not look at the table: {exc}") from None
    nearest = min(PLACE_NEAREST_M, farthest / 3)
    for _ in range(100):
        radius, angle = rng.uniform(nearest, farthest), rng.uniform(-math.pi, math.pi)
        relative = np.array([radius * math.cos(angle), radius * math.sin(angle)])
        try:
            world = arm.world_of(relative, q)
        except ValueError:  # that point's ray misses the table: the camera looks past it
            continue
        if arm.placeable(world):
            break
    else:  # e.g. a camera that looks past the arm's reach (an arm planned by position only)
        near, far = arm.reach
        raise RuntimeError(
            f"no point {nearest:.3g}-{farthest:.3g} m from the camera's view centre lies "
            f"{near + REACH_MARGIN_M:.3g}-{far - REACH_MARGIN_M:.3g} m from the base, where "
            "objects are reached: the camera does not look at the table within the arm's reach"
        )
    obj = SceneObject.model_validate_json(
        ask(session, keys.scene("arm0", "place"), {"position": world.tolist()})
    )
    t0 = time.time()
    time.sleep(OBSERVE_S)
    samples = states.since(t0)
    ask(session, keys.scene("arm0", "remove"), {"object_id": obj.object_id})
    target = np.asarray(obj.position)
    times = np.array([t - t0 for t, _ in samples])
    errors = np.array([arm.view_error(p, target) for _, p in samples])
    settle = None
    for i in range(len(times)):
        window = (times >= times[i]) & (times <= times[i] + SETTLE_HOLD_S)
        if times[-1] >= times[i] + SETTLE_HOLD_S and np.all(errors[window] <= SETTLE_TOL_M):
            settle = float(times[i])
            break
    tail = errors[times >= OBSERVE_S - 0.3]
    return {
        "object": obj.position,
        "relative": relative.tolist(),
        "joints_at_placement": q.tolist(),
        "joints_at_end": np.asarray(samples[-1][1]).tolist() if samples else None,
        "initial_error_m": float(errors[0]) if len(errors) else None,
        "settled_error_m": float(np.median(tail)) if len(tail) else None,
        "settled_error_max_m": float(np.max(tail)) if len(tail) else None,
        "settle_time_s": settle,
    }


def wake_penalty(samples: int = 60) -> dict:
    """The served single-target solve (pinn's in-process work per loop frame), back to back and
    after sleeping as long as a service sleeps between camera frames: on a VM whose vCPUs are
    descheduled when idle, the same work runs much slower right after a sleep, and every stage
    of the loop pays that on each frame."""
    import torch

    from services.common.messages import TrainConfig, WorkspaceDataset
    from services.pinn.planar import HybridSolver, train

    torch.set_num_threads(1)
    config = TrainConfig(dataset=WorkspaceDataset(n_train=300, n_eval=50), epochs=20)
    solver = HybridSolver(train(config, make_plots=False, polish_iterations=5).model)
    target, current = np.array([[0.5, 0.3]]), np.array([0.3, 0.9])

    def solve_us() -> float:
        t0 = time.perf_counter()
        solver.solve(target, current)
        return (time.perf_counter() - t0) * 1e6

    back_to_back = [solve_us() for _ in range(300)][50:]
    out = {"back_to_back_us": float(np.median(back_to_back))}
    for gap_ms in (1, 5, 33):
        after = []
        for _ in range(samples):
            time.sleep(gap_ms / 1e3)
            after.append(solve_us())
        out[f"after_{gap_ms}ms_sleep_us"] = float(np.median(after))
    return out


def stage_table(orchestrator: ServiceStats) -> dict:
    out = {}
    for stage, samples in orchestrator.latency_ms.items():
        values = sorted(samples)
        out[stage] = {
            "p50_ms": percentile(values, 0.5),
            "p99_ms": percentile(values, 0.99),
            "count": len(values),
        }
    return out


def urdf_robot(urdf: Path, tip: str = "", xacro_args: str = "") -> RobotSpec:
    """Robot arm0 of a user's URDF (or xacro) file, as the launcher's `--robot` takes it; the file
    read and checked here (ValueError naming what is wrong)."""
    args = ",".join(xacro_args.split())
    return parse_robot(f"arm0={urdf}" + (f":{tip}" if tip else "") + (f"?{args}" if args else ""))


def described_arm(session, robot: RobotSpec) -> tuple[ArmView, RobotDescription]:
    """The URDF arm as its sim_robot describes it on the bus, made known in this process."""
    description = RobotDescription.model_validate_json(ask(session, keys.description("arm0")))
    if description.arm != robot.arm:
        raise RuntimeError(f"arm0 describes arm {description.arm}, its file gave {robot.arm}")
    return ArmView.described(description), description


def urdf_record(robot: RobotSpec, description: RobotDescription, shown: str) -> dict:
    return {
        "path": shown,
        "file": Path(robot.urdf).name,
        "tip": description.tip_link,
        "xacro_args": robot.xacro_args,
        "joints": len(description.joint_names),
        "joint_names": description.joint_names,
        "object_reach_m": description.object_reach_m,
        "placed_within_m": [
            description.object_reach_m[0] + REACH_MARGIN_M,
            description.object_reach_m[1] - REACH_MARGIN_M,
        ]
        if len(description.object_reach_m) == 2
        else None,
        "view_height_m": description.view_height_m,
        "view_tilt_rad": description.view_tilt_rad,
        "look_distance_m": description.look_distance_m,
        "aim": len(description.joint_names) < 6,
    }


def run(
    placements: int,
    seed: int,
    rtt_n: int,
    arm_name: str = "planar2r",
    robot: RobotSpec | None = None,
    shown_path: str = "",
    log_dir: Path | None = None,
    extra_env: dict[str, str] | None = None,
    idle_s: float = IDLE_WINDOW_S,
) -> dict:
    """`robot`: a URDF arm (`urdf_robot`) instead of the named `arm_name`; `log_dir`: where the
    services' logs stay (default: with the data, deleted after the run); `extra_env`: more
    environment for the stack's processes (`bench.loop_ab` compares two); `idle_s`: how long the
    idle CPU is measured (0: not)."""
    rng = np.random.default_rng(seed)
    arm = ArmView(arm_name)
    load_before = os.getloadavg()
    # pinn's default bootstrap for a URDF arm (no PINNBOT_PINN_BOOTSTRAP_SPATIAL_S): the bench
    # measures the model a user's first start serves.
    env = {} if robot is not None else {"PINNBOT_ARM": arm_name}
    env.update(extra_env or {})
    robots = [robot] if robot is not None else None
    urdf = None
    with temp_stack("pinnbot-bench-", env, log_dir=log_dir, robots=robots) as stack:
        t_start = time.monotonic()
        stack.wait_ready(timeout=180 if robot is None else URDF_READY_TIMEOUT_S)
        ready_s = time.monotonic() - t_start
        client_settings = ServiceSettings(
            zenoh_mode="client", zenoh_connect=[stack.router_endpoint]
        )
        with open_session(client_settings) as session:
            if robot is not None:
                arm, description = described_arm(session, robot)
                arm_name = description.arm
                urdf = urdf_record(robot, description, shown_path or robot.urdf)
            elif arm.spatial:
                arm.reach = tuple(
                    RobotDescription.model_validate_json(
                        ask(session, keys.description("arm0"))
                    ).object_reach_m
                )
            states = _States(session)
            time.sleep(0.5)
            idle = idle_cpu(stack, idle_s) if idle_s > 0 else None
            ready = np.asarray(
                SceneState.model_validate_json(
                    ask(session, keys.scene("arm0", "state"))
                ).joint_positions
            )
            payload = arm.ik_payload(ready)
            place_and_settle(session, states, rng, arm)  # warm-up (first detections, caches)
            ask(session, keys.stats("orchestrator", "0"))
            runs, stopped = [], None
            for _ in range(placements):
                try:
                    runs.append(place_and_settle(session, states, rng, arm))
                except RuntimeError as exc:  # the camera left the table: no placement is in view
                    stopped = str(exc)
                    break
            orchestrator = ServiceStats.model_validate_json(
                ask(session, keys.stats("orchestrator", "0"))
            )
            # A robot the stack is given by spec runs its sim_robot as instance <robot id>.
            sim_instance = "0" if robot is None else robot.robot_id
            sim = ServiceStats.model_validate_json(
                ask(session, keys.stats("sim_robot", sim_instance))
            )
            pinn = ServiceStats.model_validate_json(ask(session, keys.stats("pinn", "0")))
            rtt_client = ik_rtt(session, rtt_n, payload)
            states.close()
        peer_settings = ServiceSettings(
            zenoh_mode="peer",
            zenoh_connect=[stack.router_endpoint],
            zenoh_listen=["tcp/127.0.0.1:0"],
        )
        with open_session(peer_settings) as peer:
            time.sleep(1.0)  # the direct link to pinn comes up through gossip
            rtt_peer = ik_rtt(peer, rtt_n, payload)
        mem = footprint(stack)
    wake = wake_penalty() if arm_name == "planar2r" else None
    stages = stage_table(orchestrator)
    for name, stat in (
        ("joint_target_transit", sim),
        ("ik_solve", pinn),
        ("loop_target_out", pinn),
    ):
        values = sorted(stat.latency_ms.get(name, []))
        if values:
            stages[name] = {
                "p50_ms": percentile(values, 0.5),
                "p99_ms": percentile(values, 0.99),
                "count": len(values),
            }
    settled = [r for r in runs if r["settle_time_s"] is not None]
    out = {
        "bench": "loop",
        "arm": arm_name,
        "locator": os.environ.get("PINNBOT_PERCEPTION_LOCATOR", "blob"),
        "stamp": time.time(),
        "machine": machine(load_before),
        "stack_ready_s": round(ready_s, 2),
        "placements": runs,
        "settled": f"{len(settled)}/{placements}",
        "stopped": stopped,
        "settle_time_s_max": max((r["settle_time_s"] for r in settled), default=None),
        "settled_error_m_max": max(
            (r["settled_error_m"] for r in runs if r["settled_error_m"] is not None), default=None
        ),
        "stages": stages,
        "ik_rtt_client_via_router": rtt_client,
        "ik_rtt_peer_direct": rtt_peer,
        "memory": mem,
        "idle_cpu": idle,
        "wake_penalty": wake,
        "targets": TARGETS,
        "paper_ms": PAPER_MS,
        "counters": {
            "orchestrator": orchestrator.counters,
            "sim_robot": {k: v for k, v in sim.counters.items() if k != "joint_states"},
        },
    }
    if urdf is not None:
        out["urdf"] = urdf
        out["counters"]["pinn"] = pinn.counters
    return out


def _fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


LOCATORS = {
    "blob": "a colour blob locator",
    "cnn": "the CNN locator, `PINNBOT_PERCEPTION_LOCATOR=cnn`,",
}


def urdf_command(result: dict) -> str:
    u = result["urdf"]
    command = f"python -m bench.loop --urdf {u['path']} --tip {u['tip']}"
    if u.get("xacro_args"):
        command += f' --xacro-args "{" ".join(u["xacro_args"].split(","))}"'
    if len(result["placements"]) != 10:
        command += f" --placements {len(result['placements'])}"
    return command


def urdf_what(result: dict) -> str:
    u = result["urdf"]
    near, far = u["placed_within_m"] or (float("nan"), float("nan"))
    asks = (
        f'aims (`"aim": true`: only the tool z axis of the pose is to be met; {u["joints"]} '
        "joints cannot also hold the camera's turn about its axis)"
        if u["aim"]
        else "full tool poses"
    )
    if u.get("look_distance_m", 0.0) > 0:
        asks = (
            f"positions of the point {u['look_distance_m']:.3g} m along the camera's optical axis "
            f'(`"tool_point_m"`: {u["joints"]} joints aim the camera at nothing; it looks at '
            "each object from that far, from whatever side the joints allow)"
        )
    return (
        f"a user's arm given as its URDF, `{u['file']}` ({u['joints']} joints: "
        f"{', '.join(u['joint_names'])}; tip `{u['tip']}`; key `{result['arm']}`). The end "
        f"effector is the camera's view centre, brought onto each object {_viewed(u)}; "
        "objects are placed "
        f"{near:.3g}–{far:.3g} m from the base (the described reach, less "
        f"{REACH_MARGIN_M * 100:g} cm each side); the loop's IK requests are {asks}. The "
        "model is the one pinn bootstraps from the description at first start (default time)"
    )


def _viewed(u: dict) -> str:
    look, tilt = u.get("look_distance_m", 0.0), u.get("view_tilt_rad", 0.0)
    if look > 0:
        return f"viewed from {look:.3g} m along the optical axis"
    if tilt <= 0:
        return f"viewed from {u['view_height_m']:.3g} m above it, looking straight down"
    return (
        f"viewed from {u['view_height_m']:.3g} m above it, looking {math.degrees(tilt):.0f}° "
        "off the vertical, away from the base"
    )


def ik_in_loop_row(stages: dict) -> list[str]:
    """The IK's share of the loop: query sent → joint target on the bus when pinn publishes it
    (`ik_target`), else the round trip the orchestrator publishes after (`ik` + `publish`)."""
    goal = TARGETS["ik_in_loop_p50_ms"]
    if "ik_target" in stages:
        label, p50 = (
            "IK in the loop p50 (query sent → pinn's target on the bus)",
            stages["ik_target"]["p50_ms"],
        )
    else:
        label = "IK in the loop p50 (round trip + the orchestrator's publish)"
        p50 = stages.get("ik", {}).get("p50_ms", 1e9) + stages.get("publish", {}).get("p50_ms", 0.0)
    return [label, f"{_fmt(p50)} ms", f"≤ {goal:g} ms", "✅" if p50 <= goal else "❌"]


def markdown(result: dict) -> str:
    st = result["stages"]

    def cell(stage: str, key: str) -> str:
        return _fmt(st.get(stage, {}).get(key))

    rows = [
        ("render (sim camera)", "render", "–"),
        ("image transport (sim → perception)", "image_transport", "–"),
        ("object detection (perception)", "detection", f"{PAPER_MS['detection']:g}"),
        (
            "bridge: detection → orchestrator",
            "detection_transport",
            f"{PAPER_MS['bridge']:g} (RPA bridge, Python → ROS)",
        ),
        ("orchestrator queue", "queue", "–"),
        ("IK query (Zenoh round trip + PINN solve)", "ik", f"{PAPER_MS['ik']:g} (PINN inference)"),
        ("  of which solve inside pinn", "ik_solve", "–"),
        ("IK query sent → joint target on the bus (pinn publishes it)", "ik_target", "–"),
        ("  of which inside pinn (query in → target out)", "loop_target_out", "–"),
        (
            "publish joint target (by the orchestrator)",
            "publish",
            f"{PAPER_MS['publish']:g} (ROS publish to servo)",
        ),
        ("joint target transit (pinn or orchestrator → sim)", "joint_target_transit", "–"),
        ("**end to end (image → joint target)**", "end_to_end", f"**{PAPER_MS['end_to_end']:g}**"),
    ]
    arm = result.get("arm", "planar2r")
    command = "python -m bench.loop" + ("" if arm == "planar2r" else f" --arm {arm}")
    what = (
        "the paper's planar 2R arm"
        if arm == "planar2r"
        else f"the spatial arm `{arm}` (7 joints; the end effector is the camera's view centre, brought onto each "
        "object looking straight down; IK requests are full tool poses)"
    )
    if result.get("urdf"):
        command, what = urdf_command(result), urdf_what(result)
    lines = [
        f"# Closed-loop latency, reach and footprint (`{command}`)",
        "",
        f"Arm: {what}.",
        "",
        (
            f"Embedded stack: Zenoh router + sim_robot + perception + pinn + orchestrator as processes on "
            f"{result['machine']['cpus']} cores (Python {result['machine']['python']}); services are Zenoh peers "
            f"(direct links, routed discovery). Stack ready after {result['stack_ready_s']} s (includes training the default model). "
            f"1-minute load average before/after the run: {result['machine']['load_average_1min'][0]} / {result['machine']['load_average_1min'][1]} "
            "(the box is shared: other processes' load shows in the tails)."
        ),
        "",
        "## Per-stage latency (ms) beside the paper's Table 1",
        "",
        md_table(
            ["stage", "pinnbot p50", "pinnbot p99", "samples", "paper"],
            [
                [label, cell(stage, "p50_ms"), cell(stage, "p99_ms")]
                + [st.get(stage, {}).get("count", "–"), paper]
                for label, stage, paper in rows
            ],
            align=["left", "right", "right", "right", "left"],
        ),
    ]
    e2e = st.get("end_to_end", {})
    c, p = result["ik_rtt_client_via_router"], result["ik_rtt_peer_direct"]
    mem = result["memory"]
    ok = lambda cond: "✅" if cond else "❌"
    settle_max = result["settle_time_s_max"]
    err_max = result["settled_error_m_max"]
    targets = [
        ["end to end p50", f"{_fmt(e2e.get('p50_ms'))} ms", f"≤ {TARGETS['end_to_end_p50_ms']:g} ms", ok((e2e.get("p50_ms") or 1e9) <= TARGETS["end_to_end_p50_ms"])],
        ["end to end p99", f"{_fmt(e2e.get('p99_ms'))} ms", f"≤ {TARGETS['end_to_end_p99_ms']:g} ms", ok((e2e.get("p99_ms") or 1e9) <= TARGETS["end_to_end_p99_ms"])],
        ik_in_loop_row(st),
        ["IK query RTT p50, peer (direct, as the loop)", f"{_fmt(p['p50_ms'], 3)} ms (p99 {_fmt(p['p99_ms'], 3)})", f"≤ {TARGETS['ik_rtt_p50_ms']:g} ms", ok(p["p50_ms"] <= TARGETS["ik_rtt_p50_ms"])],
        ["IK query RTT p50, client via the router", f"{_fmt(c['p50_ms'], 3)} ms (p99 {_fmt(c['p99_ms'], 3)})", "–", ""],
        ["resident memory of the stack", f"{mem['rss_total_gib']:.3f} GiB", f"≤ {TARGETS['rss_gib']:g} GiB", ok(mem["rss_total_gib"] <= TARGETS["rss_gib"])],
        ["torch loaded only in pinn", ", ".join(mem["torch_loaded_in"]) or "none", "pinn", ok(mem["only_pinn_has_torch"])],
        ["placements settled within 1 mm", result["settled"], "all", ok(result["settled"].split("/")[0] == result["settled"].split("/")[1])],
        ["time to settle (max)", f"{_fmt(settle_max)} s", f"≤ {TARGETS['settle_time_s']:g} s", ok(settle_max is not None and settle_max <= TARGETS["settle_time_s"])],
        ["settled end-effector error (max of medians)", f"{_fmt(err_max * 1e3 if err_max is not None else None, 3)} mm", "≤ 1 mm", ok(err_max is not None and err_max <= TARGETS["settle_error_m"])],
    ]  # fmt: skip
    lines += [
        "",
        (
            "End to end runs from the image stamp (render finished) to the joint target put on the bus; the render "
            "itself is listed apart. The paper's stages are matched by role: its detection is a CNN (ours is "
            f"{LOCATORS.get(result.get('locator', 'blob'), result.get('locator'))} on a 128×128 image), its 12 ms bridge "
            "is Robot Framework → ROS in the real-time path (ours is a Zenoh publication; Robot Framework supervises "
            "outside the loop)."
        ),
        "",
        "## Targets",
        "",
        md_table(
            ["quantity", "measured", "target", ""],
            targets,
            align=["left", "right", "right", "left"],
        ),
        "",
        "RSS by process (MiB, children included): "
        + ", ".join(f"{k} {v}" for k, v in mem["rss_mib"].items()),
        "",
    ]
    idle = result.get("idle_cpu")
    if idle:
        lines += [
            f"Idle CPU (nothing in view, the camera running, {idle['window_s']:g} s): "
            f"{idle['total']:.1f} % of one core in all, "
            + ", ".join(f"{k} {v}" for k, v in idle["percent_of_one_core"].items())
            + ".",
            "",
        ]
    lines += [
        (
            "The IK round trip is measured twice: back to back from this process (a warm path: the target "
            "above), and inside the loop (the `ik` stage), where one query comes per camera frame (30 Hz) and "
            "both processes wake from idle for it — on this box that wake-up costs about as much again as the "
            "round trip itself."
        ),
        "",
    ]
    wake = result.get("wake_penalty")
    if wake:
        lines += [
            (
                "Why every stage costs more in the loop than back to back: the served single-target solve in this "
                f"process took a median {wake['back_to_back_us']:.0f} µs back to back, {wake['after_1ms_sleep_us']:.0f} µs "
                f"after a 1 ms sleep, {wake['after_5ms_sleep_us']:.0f} µs after 5 ms and {wake['after_33ms_sleep_us']:.0f} µs "
                "after 33 ms (one camera frame): the same instructions, run by a process that has just woken on a VM "
                "whose idle vCPUs the host deschedules. Each service of the loop sleeps a frame between images."
            ),
            "",
        ]
    placements = []
    for i, r in enumerate(result["placements"], 1):
        obj = ", ".join(f"{v:.3f}" for v in r["object"])
        rel = ", ".join(f"{v:.3f}" for v in r["relative"])
        init = r["initial_error_m"] * 1e3 if r["initial_error_m"] is not None else None
        sett = r["settled_error_m"] * 1e3 if r["settled_error_m"] is not None else None
        placements.append(
            [i, f"({obj})", f"({rel})", _fmt(init, 1), _fmt(sett, 3), _fmt(r["settle_time_s"])]
        )
    head = ["#", "object (m)", "seen at (camera, m)", "initial error (mm)", "settled error (mm)"]
    head += ["time to settle (s)"]
    align = ["right", "left", "left"] + ["right"] * 3
    lines += ["## Placements", "", md_table(head, placements, align=align), ""]
    if result.get("stopped"):
        lines += [f"Stopped after {len(placements)}: {result['stopped']}.", ""]
    return "\n".join(lines)


def _shown_path(path: Path) -> str:
    """The file as the command that reproduces the run names it: relative to the project root
    when inside it (the bench runs from there)."""
    try:
        return str(path.resolve().relative_to(PROJECT_ROOT))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--arm", choices=("planar2r", "kuka_iiwa", "franka_panda"), default="planar2r"
    )
    parser.add_argument(
        "--urdf", type=Path, default=None, help="a user's arm: its .urdf or .xacro file (not --arm)"
    )
    parser.add_argument(
        "--tip", default="", help="with --urdf: the tip link (default: the chain's)"
    )
    parser.add_argument(
        "--xacro-args", default="", help='with a .xacro: its arguments, "a:=1 b:=2"'
    )
    parser.add_argument(
        "--json", type=Path, default=None, help="default bench/results/loop[_<arm>].json"
    )
    parser.add_argument(
        "--md", type=Path, default=None, help="default bench/results/loop[_<arm>].md"
    )
    parser.add_argument("--placements", type=int, default=10)
    parser.add_argument("--rtt-queries", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--log-dir", type=Path, default=None, help="keep the services' logs here (default: deleted)"
    )
    args = parser.parse_args(argv)
    robot, shown = None, ""
    if args.urdf is not None:
        if args.arm != "planar2r":
            parser.error("--urdf names the arm: give it or --arm, not both")
        try:
            robot = urdf_robot(args.urdf, args.tip, args.xacro_args)
        except ValueError as exc:
            parser.error(str(exc))
        shown = _shown_path(Path(robot.urdf))
        stem = "loop_" + Path(robot.urdf).name.removesuffix(".xacro").removesuffix(".urdf")
    elif args.tip or args.xacro_args:
        parser.error("--tip and --xacro-args go with --urdf")
    else:
        stem = "loop" if args.arm == "planar2r" else f"loop_{args.arm}"
    args.json = args.json or RESULTS / f"{stem}.json"
    args.md = args.md or RESULTS / f"{stem}.md"
    result = run(args.placements, args.seed, args.rtt_queries, args.arm, robot, shown, args.log_dir)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    args.md.parent.mkdir(parents=True, exist_ok=True)
    args.md.write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
