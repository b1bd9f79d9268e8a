"""The ROS 2 bridge's numbers: latency of a joint state from pinnbot's key to its ROS key, and a
ROS-only arm driven by pinnbot's loop through the bridge.

    python -m bench.ros2_bridge [--samples 2000] [--placements 10] [--json bench/results/ros2_bridge.json]

Runs the embedded stack without sim_robot (router, pinn, perception, orchestrator) plus the
bridge (`python -m services.ros2_bridge`, `ros_robot=arm0`), all as processes on free loopback
ports with a fresh data dir. Then:

- latency: this process, as a Zenoh peer, publishes pinnbot JointStates (JSON) for a probe robot
  `lat0` at 200 Hz and times each to its arrival on `0/lat0/joint_states/sensor_msgs::msg::dds_::
  JointState_/RIHS01_...` (CDR, published by the bridge): two hops through the bridge process;
- reach: `python -m bench.ros2_arm` (a simulated arm that speaks only ROS, through
  zenoh-ros2-sdk) publishes /joint_states and its camera, takes /forward_position_controller/
  commands, and places objects one by one; pinnbot's perception → orchestrator → pinn loop drives
  it through the bridge. An object counts as reached with the end effector within 2 mm for 0.2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from bench.common import ask, machine, md_table, temp_stack
from services.common import keys
from services.common.bus import open_session
from services.common.codec import encode
from services.common.messages import JointState, ServiceStats
from services.common.settings import ServiceSettings
from services.orchestrator.latency import percentile
from services.ros2_bridge import ros_keys
from services.ros2_bridge.wire import JOINT_STATE, Codec
from services.stack.stack import PROJECT_ROOT

RESULTS = Path(__file__).resolve().parent / "results"
SERVICES = ("pinn", "perception", "orchestrator", "ros2_bridge")
PROBE = "lat0"
TARGETS = {"joint_state_p50_ms": 0.5, "reached": "10/10"}


def joint_state_latency(session: zenoh.Session, samples: int, rate_hz: float = 200.0) -> dict:
    """Publish pinnbot JointStates for the probe robot; time each to its arrival on the ROS key."""
    codec = Codec("jazzy")
    ros_key = ros_keys.topic_key(
        0, ros_keys.joint_states(PROBE), JOINT_STATE, codec.type_hash(JOINT_STATE)
    )
    sent: dict[int, float] = {}
    arrived: dict[int, float] = {}
    lock = threading.Lock()

    def on_ros(sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        i = int(codec.deserialize(sample.payload.to_bytes(), JOINT_STATE).position[0])
        with lock:
            arrived.setdefault(i, now)

    sub = session.declare_subscriber(ros_key, zenoh.handlers.Callback(on_ros, indirect=False))
    pub = session.declare_publisher(keys.joint_states(PROBE), express=True)
    try:
        for i in range(-200, samples):  # the first 200: until the route is up, and warm caches
            payload = encode(
                JointState(
                    stamp=time.time(),
                    robot=PROBE,
                    name=["joint1", "joint2"],
                    position=[float(i), 0.5],
                )
            )
            sent[i] = time.perf_counter()
            pub.put(payload)
            time.sleep(1.0 / rate_hz)
        time.sleep(0.5)
    finally:
        sub.undeclare()
        pub.undeclare()
    delays = sorted((arrived[i] - sent[i]) * 1e3 for i in range(samples) if i in arrived)
    lost = [i for i in range(samples) if i not in arrived]
    return {
        "n": samples,
        "received": len(delays),
        "lost": lost[:50],
        "p50_ms": percentile(delays, 0.5) if delays else None,
        "p90_ms": percentile(delays, 0.9) if delays else None,
        "p99_ms": percentile(delays, 0.99) if delays else None,
    }


def _quantiles(values: list[float]) -> dict:
    values = sorted(values)
    if not values:
        return {}
    return {"p50_ms": percentile(values, 0.5), "p99_ms": percentile(values, 0.99), "n": len(values)}


def ros_arm(router: str, placements: int, seed: int) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "bench.ros2_arm",
        "--router",
        router,
        "--placements",
        str(placements),
        "--seed",
        str(seed),
    ]
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    proc = subprocess.Popen(
        cmd,
        cwd=PROJECT_ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=60 + placements * 15)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        out, err = proc.communicate()
    for line in reversed(out.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise RuntimeError(f"bench.ros2_arm gave no result (exit {proc.returncode}):\n{err[-3000:]}")


def run(samples: int, placements: int, seed: int) -> dict:
    load_before = os.getloadavg()
    env = {
        "PINNBOT_ROS2_BRIDGE_ROBOTS": f"arm0,{PROBE}",
        "PINNBOT_ROS2_BRIDGE_ROS_ROBOT": "arm0",
        "PINNBOT_ARM": "planar2r",
    }
    with temp_stack("pinnbot-bench-ros2-", env, services=SERVICES) as stack:
        t0 = time.monotonic()
        stack.wait_ready(timeout=180)
        ready_s = time.monotonic() - t0
        peer = ServiceSettings(
            zenoh_mode="peer",
            zenoh_connect=[stack.router_endpoint],
            zenoh_listen=["tcp/127.0.0.1:0"],
        )
        with open_session(peer) as session:
            time.sleep(1.0)  # the direct link to the bridge comes up through the router's gossip
            latency = joint_state_latency(session, samples)
            reach = (
                ros_arm(stack.router_endpoint, placements, seed)
                if placements
                else {"reached": 0, "placements": 0, "commands": 0, "runs": []}
            )
            bridge = ServiceStats.model_validate_json(ask(session, keys.stats("ros2_bridge", "0")))
            orchestrator = ServiceStats.model_validate_json(
                ask(session, keys.stats("orchestrator", "0"))
            )
    return {
        "bench": "ros2_bridge",
        "stamp": time.time(),
        "machine": machine(load_before),
        "stack_ready_s": round(ready_s, 2),
        "joint_state_latency": latency,
        "ros_arm": reach,
        "bridge": {
            "counters": bridge.counters,
            "dropped": bridge.dropped,
            "joint_state_bridge_ms": _quantiles(bridge.latency_ms.get("joint_state_bridge", [])),
        },
        "orchestrator_counters": orchestrator.counters,
        "targets": TARGETS,
    }


def markdown(result: dict) -> str:
    lat, arm = result["joint_state_latency"], result["ros_arm"]
    rows = [
        ["JointState pinnbot key → ROS key, p50", f"{lat['p50_ms']:.3f} ms", "≤ 0.5 ms"],
        ["same, p90 / p99", f"{lat['p90_ms']:.3f} / {lat['p99_ms']:.3f} ms", ""],
        ["received", f"{lat['received']}/{lat['n']}", ""],
        ["ROS-only arm: objects reached", f"{arm['reached']}/{arm['placements']}", "10/10"],
        ["its commands received (Float64MultiArray)", arm["commands"], ""],
    ]
    return "\n".join(
        [
            "# ROS 2 bridge (`python -m bench.ros2_bridge`)",
            "",
            f"Machine: {result['machine']['cpus']} CPUs, load {result['machine']['load_average_1min']} (1-min, before/after).",
            "",
            md_table(["measure", "value", "target"], rows),
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--placements", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=RESULTS / "ros2_bridge.json")
    args = p.parse_args(argv)
    result = run(args.samples, args.placements, args.seed)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    args.json.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    lat, arm = result["joint_state_latency"], result["ros_arm"]
    ok = lat["p50_ms"] is not None and lat["p50_ms"] <= 0.5 and arm["reached"] == arm["placements"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
