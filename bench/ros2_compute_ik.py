"""`/compute_ik` (moveit_msgs/srv/GetPositionIK) round trip from the ROS side, pinn answering,
for a 7-joint arm (issue 27's goal: p50 ≤ 1 ms).

    python -m bench.ros2_compute_ik [--calls 500] [--client sdk|wire|both] [--seed 0]
                                    [--host bridge|pinn] [--json bench/results/ros2_compute_ik.json]

`--host`: which process serves `/compute_ik` (`PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST`): the bridge,
asking pinn over the bus (the default), or pinn itself (`services/pinn/ros_compute_ik.py`).

Runs the embedded stack's router, pinn, sim_robot (the KUKA iiwa, PyBullet DIRECT) and the ROS 2
bridge as processes on free loopback ports with a fresh data dir (pinn bootstraps its model for
the arm first). The poses are reachable by construction: random joint configurations within the
URDF limits, through the chain's forward kinematics, as the tip link's pose in the robot's root
frame. A ROS client calls `/compute_ik` with them one after another, each call timed from
building the request to the decoded response:

- `sdk`: zenoh-ros2-sdk's `ROS2ServiceClient` (an rmw_zenoh implementation nobody here wrote;
  a peer session as rmw_zenoh's, handed the service's type hash: its own is wrong for
  GetPositionIK, see tests/ros2_bridge/test_services_transport.py);
- `wire`: rmw_zenoh_cpp's client as the bridge's wire code makes it (a querier on the service
  key, ALL_COMPLETE, no consolidation, the 33-byte attachment, rosbags' CDR), on a peer session.

A call succeeds when the answer is SUCCESS and the solution's forward kinematics puts the tip
within 1 mm and 0.01 rad of the pose. From the bridge's stats: its whole handling (the query in,
before its CDR is decoded → the reply sent) is `compute_ik`, the part of it spent waiting for pinn
(asked on `ik_api` → answered) `compute_ik_pinn`, the rest, its own work, `compute_ik_own`; pinn's
solve is pinn's `ik_solve`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import ask, machine, md_table, temp_stack
from services.common import keys
from services.common.bus import open_session
from services.common.messages import ServiceStats
from services.common.settings import ServiceSettings
from services.kinematics import arms
from services.kinematics.rotations import matrix_quaternion
from services.orchestrator.latency import percentile
from services.ros2_bridge import ros_keys
from services.ros2_bridge.interfaces import default
from services.ros2_bridge.wire import GET_POSITION_IK, Attachment, Codec

RESULTS = Path(__file__).resolve().parent / "results"
ARM = "kuka_iiwa"
SERVICES = ("pinn", "sim_robot", "ros2_bridge")
GOAL_P50_MS = 1.0
SUCCESS = 1
WARMUP = 20
POSITION_TOL_M, ANGLE_TOL_RAD = 1e-3, 1e-2


def reachable_poses(n: int, seed: int) -> list[np.ndarray]:
    """4×4 tip poses in the root frame, of random joint configurations within the limits."""
    chain = arms.get(ARM).chain
    rng = np.random.default_rng(seed)
    return [chain.fk(rng.uniform(chain.lower, chain.upper)) for _ in range(n)]


def reaches(joints: list[float], pose: np.ndarray) -> bool:
    reached = arms.get(ARM).chain.fk(np.asarray(joints))
    position = float(np.linalg.norm(reached[:3, 3] - pose[:3, 3]))
    cos = (np.trace(reached[:3, :3].T @ pose[:3, :3]) - 1.0) / 2.0
    return position <= POSITION_TOL_M and float(np.arccos(np.clip(cos, -1, 1))) <= ANGLE_TOL_RAD


class WireClient:
    """A GetPositionIK client as rmw_zenoh_cpp's `ClientData` makes one."""

    def __init__(self, router: str) -> None:
        self.codec = Codec("jazzy")
        self.session = open_session(
            ServiceSettings(
                zenoh_mode="peer", zenoh_connect=[router], zenoh_listen=["tcp/127.0.0.1:0"]
            )
        )
        import zenoh

        key = ros_keys.topic_key(
            0, "/compute_ik", GET_POSITION_IK, self.codec.type_hash(GET_POSITION_IK)
        )
        self.querier = self.session.declare_querier(
            key,
            target=zenoh.QueryTarget.ALL_COMPLETE,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=10.0,
        )
        self.gid, self.seq = os.urandom(16), 0

    def call(self, pose: np.ndarray) -> tuple[int, list[float]]:
        store = self.codec.store
        ik = default(store, "moveit_msgs/msg/PositionIKRequest", group_name=ARM)
        _fill(ik.pose_stamped.pose, pose)
        ik.timeout.sec = 2
        request = default(store, f"{GET_POSITION_IK}_Request", ik_request=ik)
        self.seq += 1
        attachment = Attachment(self.seq, time.time_ns(), self.gid).encode()
        for reply in self.querier.get(payload=self.codec.serialize(request), attachment=attachment):
            if reply.ok is None:
                return 0, []
            body = self.codec.deserialize(
                reply.ok.payload.to_bytes(), f"{GET_POSITION_IK}_Response"
            )
            return int(body.error_code.val), [float(v) for v in body.solution.joint_state.position]
        return 0, []

    def close(self) -> None:
        self.querier.undeclare()
        self.session.close()


class SdkClient:
    """zenoh-ros2-sdk's service client, the definitions handed over as files."""

    def __init__(self, router: str, msgs: Path) -> None:
        from zenoh_ros2_sdk import ROS2ServiceClient
        from zenoh_ros2_sdk.message_registry import get_registry

        get_registry(str(msgs))
        ip, port = router.removeprefix("tcp/").rsplit(":", 1)
        self.client = ROS2ServiceClient(
            "/compute_ik",
            GET_POSITION_IK,
            router_ip=ip,
            router_port=int(port),
            node_name="bench_compute_ik",
            timeout=10.0,
            type_hash=Codec("jazzy").type_hash(GET_POSITION_IK),
        )
        self.store = self.client.session_mgr.store

    def _zero(self, type_name: str, **fields: Any) -> Any:
        """A message with every field its default (the SDK's classes take them all)."""
        values = {}
        for name, (kind, rest) in self.store.fielddefs[type_name][1]:
            if name in fields:
                values[name] = fields[name]
            elif kind.name == "NAME":
                values[name] = self._zero(rest)
            elif kind.name == "BASE":
                values[name] = "" if rest[0] == "string" else (False if rest[0] == "bool" else 0)
            else:
                n = rest[1] if kind.name == "ARRAY" else 0
                values[name] = np.zeros(n) if rest[0][0].name == "BASE" else []
        return self.store.types[type_name](**values)

    def call(self, pose: np.ndarray) -> tuple[int, list[float]]:
        stamped = self._zero("geometry_msgs/msg/PoseStamped")
        _fill(stamped.pose, pose)
        timeout = self._zero("builtin_interfaces/msg/Duration", sec=2)
        ik = self._zero(
            "moveit_msgs/msg/PositionIKRequest",
            group_name=ARM,
            pose_stamped=stamped,
            timeout=timeout,
        )
        response = self.client.call(ik_request=ik)
        if response is None:
            return 0, []
        return int(response.error_code.val), [
            float(v) for v in response.solution.joint_state.position
        ]

    def close(self) -> None:
        from zenoh_ros2_sdk import ZenohSession

        self.client.close()
        if ZenohSession._instance is not None:
            ZenohSession._instance.close()
            ZenohSession._instance = None


def _fill(message: Any, pose: np.ndarray) -> None:
    """A geometry_msgs/Pose (of either type store) set to a 4×4 pose."""
    x, y, z = (float(v) for v in pose[:3, 3])
    qx, qy, qz, qw = matrix_quaternion(pose[:3, :3])
    message.position.x, message.position.y, message.position.z = x, y, z
    o = message.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw


def measure(client: Any, poses: list[np.ndarray]) -> dict:
    """Warm-up calls (discovery, caches) until the first SUCCESS and `WARMUP` more, then each pose once."""
    deadline = time.monotonic() + 60
    while client.call(poses[0])[0] != SUCCESS:
        if time.monotonic() > deadline:
            raise RuntimeError("/compute_ik never answered SUCCESS")
        time.sleep(0.2)
    for pose in poses[1 : WARMUP + 1]:
        client.call(pose)
    ms, codes, verified = [], {}, 0
    for pose in poses:
        t0 = time.perf_counter()
        code, joints = client.call(pose)
        ms.append((time.perf_counter() - t0) * 1e3)
        codes[code] = codes.get(code, 0) + 1
        verified += code == SUCCESS and reaches(joints, pose)
    ms.sort()
    return {
        "calls": len(poses),
        "p50_ms": percentile(ms, 0.5),
        "p90_ms": percentile(ms, 0.9),
        "p99_ms": percentile(ms, 0.99),
        "max_ms": ms[-1],
        "codes": {str(k): v for k, v in sorted(codes.items())},
        "success": codes.get(SUCCESS, 0),
        "verified": verified,
        "success_rate": verified / len(poses),
    }


def _quantiles(values: list[float]) -> dict:
    values = sorted(values)
    if not values:
        return {}
    return {
        "p50_ms": percentile(values, 0.5),
        "p90_ms": percentile(values, 0.9),
        "p99_ms": percentile(values, 0.99),
        "n": len(values),
    }


def run(
    calls: int,
    clients: list[str],
    seed: int,
    settle_s: float = 10.0,
    camera_hz: float | None = None,
    host: str = "bridge",
) -> dict:
    load_before = os.getloadavg()
    poses = reachable_poses(calls, seed)
    env = {"PINNBOT_ARM": ARM}  # pinn's own bootstrap: the model a user's first stack serves
    env["PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST"] = host
    if camera_hz is not None:  # nothing here looks at the images: their render only takes a core
        env["PINNBOT_SIM_CAMERA_RATE_HZ"] = str(camera_hz)
    measured = {}
    with tempfile.TemporaryDirectory(prefix="pinnbot-bench-compute-ik-msgs-") as tmp:
        from services.ros2_bridge.msgdefs import write_msg_files

        msgs = write_msg_files(Path(tmp) / "msgs")
        with temp_stack("pinnbot-bench-compute-ik-", env, services=SERVICES) as stack:
            t0 = time.monotonic()
            stack.wait_ready(timeout=300)
            ready_s = time.monotonic() - t0
            time.sleep(settle_s)  # pinn's bootstrap has just ended: its last writes, the deploy
            load_at_start = os.getloadavg()
            for name in clients:
                client = SdkClient(stack.router_endpoint, msgs) if name == "sdk" else None
                client = client or WireClient(stack.router_endpoint)
                try:
                    time.sleep(1.0)  # the direct link to the bridge comes up through gossip
                    measured[name] = measure(client, poses)
                finally:
                    client.close()
            settings = ServiceSettings(zenoh_mode="client", zenoh_connect=[stack.router_endpoint])
            with open_session(settings) as bus:
                # a long timeout: right after zenoh-ros2-sdk's session closes, the first query to
                # the bridge has been seen to wait ~6 s on this machine (old and new handling alike)
                stats = {
                    s: ask(bus, keys.stats(s, "0"), timeout=30) for s in ("ros2_bridge", "pinn")
                }
                pinn = ServiceStats.model_validate_json(stats["pinn"])
                # the service's own figures are the process's that hosts it
                bridge = (
                    pinn
                    if host == "pinn"
                    else ServiceStats.model_validate_json(stats["ros2_bridge"])
                )
    return {
        "bench": "ros2_compute_ik",
        "stamp": time.time(),
        "machine": machine(load_before),
        "load_average_at_start": [round(v, 2) for v in load_at_start],
        "arm": ARM,
        "host": host,
        "camera_hz": camera_hz if camera_hz is not None else "the stack's (30)",
        "stack_ready_s": round(ready_s, 1),
        "clients": measured,
        "bridge_compute_ik_ms": _quantiles(bridge.latency_ms.get("compute_ik", [])),
        "bridge_pinn_round_trip_ms": _quantiles(bridge.latency_ms.get("compute_ik_pinn", [])),
        "bridge_own_ms": _quantiles(bridge.latency_ms.get("compute_ik_own", [])),
        "pinn_ik_solve_ms": _quantiles(pinn.latency_ms.get("ik_solve", [])),
        "goal_p50_ms": GOAL_P50_MS,
    }


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [
        "# `/compute_ik` round trip (`python -m bench.ros2_compute_ik`)",
        "",
        (
            f"{result['arm']} (7 joints), pinn answering, `/compute_ik` served by "
            f"{'pinn itself' if result.get('host') == 'pinn' else 'the bridge'} "
            f"(`--host {result.get('host', 'bridge')}`), sim camera {result['camera_hz']} Hz; "
            f"{m['cpus']} CPUs, 1-min load "
            f"{m['load_average_1min']} (before / after), {result['load_average_at_start']} "
            "(1, 5, 15 min) when the calls began."
        ),
        "",
    ]
    rows = [
        [
            name,
            r["calls"],
            f"{r['p50_ms']:.3f} ms",
            f"{r['p90_ms']:.3f} ms",
            f"{r['p99_ms']:.3f} ms",
            f"{r['success_rate']:.1%} ({r['verified']}/{r['calls']})",
            "met" if r["p50_ms"] <= result["goal_p50_ms"] else "not met",
        ]
        for name, r in result["clients"].items()
    ]
    lines.append(
        md_table(["client", "calls", "p50", "p90", "p99", "success", "goal p50 ≤ 1 ms"], rows)
    )
    nan = float("nan")
    inside = [
        ("the service's whole handling (query in → reply out)", result["bridge_compute_ik_ms"]),
        (
            "of which pinn's answer (the bridge: asked on `ik_api` → answered; pinn: its solver)",
            result["bridge_pinn_round_trip_ms"],
        ),
        (
            "of which the service's own work (decode, resolve, encode, reply)",
            result["bridge_own_ms"],
        ),
        ("pinn's solve", result["pinn_ik_solve_ms"]),
    ]
    rows = [
        [what, *(f"{q.get(k, nan):.3f} ms" for k in ("p50_ms", "p90_ms", "p99_ms"))]
        for what, q in inside
    ]
    lines += ["", "Inside, on successful calls of both clients:", ""]
    lines += [md_table(["", "p50", "p90", "p99"], rows), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calls", type=int, default=500)
    p.add_argument("--client", choices=("sdk", "wire", "both"), default="both")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settle", type=float, default=10.0, help="s between ready and the calls")
    p.add_argument("--camera-hz", type=float, default=None, help="sim_robot's camera rate")
    p.add_argument(
        "--host",
        choices=("bridge", "pinn"),
        default="bridge",
        help="which process serves /compute_ik (PINNBOT_ROS2_BRIDGE_COMPUTE_IK_HOST)",
    )
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        help="default bench/results/ros2_compute_ik.json (ros2_compute_ik_pinn.json with --host pinn)",
    )
    args = p.parse_args(argv)
    clients = ["sdk", "wire"] if args.client == "both" else [args.client]
    if args.json is None:
        args.json = RESULTS / (
            "ros2_compute_ik_pinn.json" if args.host == "pinn" else "ros2_compute_ik.json"
        )
    result = run(
        max(args.calls, WARMUP + 1), clients, args.seed, args.settle, args.camera_hz, args.host
    )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    args.json.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    return 0 if all(r["p50_ms"] <= GOAL_P50_MS for r in result["clients"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
