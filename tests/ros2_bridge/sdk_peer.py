"""A ROS 2 peer built only on zenoh-ros2-sdk (the independent rmw_zenoh implementation), run as
its own process by the end-to-end tests. It reads message definitions from `--msgs` (a folder of
`<package>/msg/<Name>.msg` files the test writes), never from Git, and computes type hashes
itself from them.

    python tests/ros2_bridge/sdk_peer.py echo --router 127.0.0.1:PORT --msgs DIR --topic /joint_states --type sensor_msgs/msg/JointState --count 3
    python tests/ros2_bridge/sdk_peer.py echo ... --topic /robot_description --type std_msgs/msg/String --qos ':1:,1:,:,:,,' --count 1
    python tests/ros2_bridge/sdk_peer.py goal --router 127.0.0.1:PORT --msgs DIR --robot arm0 --x 0.5 --y 0.3
    python tests/ros2_bridge/sdk_peer.py compute_ik --router 127.0.0.1:PORT --msgs DIR --robot arm0 --x 0.5 --y 0.3
    python tests/ros2_bridge/sdk_peer.py list --router 127.0.0.1:PORT --msgs DIR --count 20
    python tests/ros2_bridge/sdk_peer.py graph --router 127.0.0.1:PORT --msgs DIR --count 20

With `--qos` a transient-local one, the SDK's subscriber queries the publishers' caches for the
samples published before it came (its stand-in for rmw_zenoh's advanced subscriber `history`).

Each message received is printed as one JSON line; exit 0 when all came, 1 on timeout.

`list` is the SDK's `ros2 topic list` / `ros2 service list` (`get_topic_names_and_types`: one
liveliness query per entity kind), `--count` times in a row on one session; `graph` is what
rmw_zenoh's graph cache does instead (`rmw_context_impl_s.cpp`): one liveliness subscriber with
history on `@ros2_lv/<domain>/**`, the graph the tokens alive, `--count` snapshots
`--interval` apart. Each listing is one JSON line `{"topics": [...], "services": [...]}`
(`name [type]`, hidden names left out as `ros2 topic list` does).
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time


def _fields(msg) -> dict:
    out = {}
    if hasattr(msg, "header"):
        out = {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec}
    if isinstance(getattr(msg, "data", None), str):  # std_msgs/String
        out["data"] = msg.data
    if hasattr(msg, "clock"):  # rosgraph_msgs/Clock
        out["clock"] = [msg.clock.sec, msg.clock.nanosec]
    if hasattr(msg, "transforms"):  # tf2_msgs/TFMessage
        out["transforms"] = [
            {
                "parent": t.header.frame_id,
                "child": t.child_frame_id,
                "stamp": [t.header.stamp.sec, t.header.stamp.nanosec],
                "xyz": [
                    t.transform.translation.x,
                    t.transform.translation.y,
                    t.transform.translation.z,
                ],
                "xyzw": [
                    t.transform.rotation.x,
                    t.transform.rotation.y,
                    t.transform.rotation.z,
                    t.transform.rotation.w,
                ],
            }
            for t in msg.transforms
        ]
    for name in ("name", "position", "velocity", "effort"):
        if hasattr(msg, name):
            value = getattr(msg, name)
            out[name] = [float(v) for v in value] if name != "name" else list(value)
    return out


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("mode", choices=("echo", "goal", "compute_ik", "list", "graph"))
    parser.add_argument("--router", required=True)
    parser.add_argument("--msgs", required=True)
    parser.add_argument("--topic", default="/joint_states")
    parser.add_argument("--type", default="sensor_msgs/msg/JointState")
    parser.add_argument("--count", type=int, default=3)
    parser.add_argument("--robot", default="arm0")
    parser.add_argument("--x", type=float, default=0.5)
    parser.add_argument("--y", type=float, default=0.3)
    parser.add_argument("--timeout", type=float, default=20.0)
    parser.add_argument("--qos", default=None, help="rmw_zenoh's QoS string for the subscriber")
    parser.add_argument("--type-hash", default=None, help="the service's, not the SDK's own")
    parser.add_argument("--domain-id", type=int, default=0)
    parser.add_argument("--list-timeout", type=float, default=2.0, help="the SDK's, per query")
    parser.add_argument("--interval", type=float, default=0.25, help="between graph snapshots")
    args = parser.parse_args()
    if args.mode in ("list", "graph"):
        return _listings(args)

    from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber
    from zenoh_ros2_sdk.message_registry import get_registry

    get_registry(
        args.msgs
    )  # the definitions handed over explicitly: the first call sets the folder
    ip, port = args.router.rsplit(":", 1)
    got: queue.Queue = queue.Queue()
    deadline = time.monotonic() + args.timeout

    if args.mode == "echo":
        sub = ROS2Subscriber(
            args.topic,
            args.type,
            got.put,
            router_ip=ip,
            router_port=int(port),
            node_name="sdk_echo",
            qos=args.qos,
        )
        print(json.dumps({"ready": True, "type_hash": sub.type_hash}), flush=True)
        n = 0
        while n < args.count and time.monotonic() < deadline:
            try:
                msg = got.get(timeout=0.2)
            except queue.Empty:
                continue
            print(json.dumps(_fields(msg)), flush=True)
            n += 1
        sub.close()
        return 0 if n >= args.count else 1

    if args.mode == "compute_ik":
        return _compute_ik(args, ip, int(port), deadline)

    sub = ROS2Subscriber(
        f"/{args.robot}/ik_solution",
        "sensor_msgs/msg/JointState",
        got.put,
        router_ip=ip,
        router_port=int(port),
        node_name="sdk_ik_client",
    )
    pub = ROS2Publisher(
        f"/{args.robot}/ik_goal",
        "geometry_msgs/msg/PoseStamped",
        router_ip=ip,
        router_port=int(port),
        node_name="sdk_ik_client",
    )
    T = pub.session_mgr.store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=42, nanosec=7)
    header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="world")
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=args.x, y=args.y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    print(json.dumps({"ready": True, "type_hash": pub.type_hash}), flush=True)
    ok = False
    while time.monotonic() < deadline:
        pub.publish(header=header, pose=pose)  # again until answered: discovery takes a moment
        try:
            msg = got.get(timeout=0.3)
        except queue.Empty:
            continue
        print(json.dumps(_fields(msg)), flush=True)
        ok = True
        break
    pub.close()
    sub.close()
    return 0 if ok else 1


def _compute_ik(args, ip: str, port: int, deadline: float) -> int:
    """`/compute_ik` called with the SDK's service client (its own type hash, from the .srv)."""
    from zenoh_ros2_sdk import ROS2ServiceClient
    from zenoh_ros2_sdk.message_registry import get_registry
    from zenoh_ros2_sdk.utils import compute_service_type_hash, load_dependencies_recursive

    request, response = (
        get_registry().get_srv_file_path("moveit_msgs/srv/GetPositionIK").read_text().split("---")
    )
    deps = {
        **load_dependencies_recursive(
            "moveit_msgs/srv/GetPositionIK_Request", request, get_registry()
        ),
        **load_dependencies_recursive(
            "moveit_msgs/srv/GetPositionIK_Response", response, get_registry()
        ),
    }
    own = compute_service_type_hash("moveit_msgs/srv/GetPositionIK", request, response, deps)
    client = ROS2ServiceClient(
        "/compute_ik",
        "moveit_msgs/srv/GetPositionIK",
        router_ip=ip,
        router_port=port,
        node_name="sdk_compute_ik",
        timeout=3.0,
        type_hash=args.type_hash,
    )
    print(
        json.dumps(
            {"ready": True, "type_hash": client.type_hash, "own_hash": own, "key": client.keyexpr}
        ),
        flush=True,
    )
    T = client.session_mgr.store.types
    store = client.session_mgr.store

    def zero(type_name: str, **fields):
        # every field a default: the SDK's classes take them all
        import numpy as np

        values = {}
        for name, (kind, rest) in store.fielddefs[type_name][1]:
            if name in fields:
                values[name] = fields[name]
            elif kind.name == "NAME":
                values[name] = zero(rest)
            elif kind.name == "BASE":
                values[name] = "" if rest[0] == "string" else (False if rest[0] == "bool" else 0)
            else:
                inner = rest[0]
                n = rest[1] if kind.name == "ARRAY" else 0
                values[name] = np.zeros(n) if inner[0].name == "BASE" else []
        return T[type_name](**values)

    pose = zero(
        "geometry_msgs/msg/PoseStamped",
        header=zero("std_msgs/msg/Header", frame_id="world"),
        pose=zero(
            "geometry_msgs/msg/Pose",
            position=T["geometry_msgs/msg/Point"](x=args.x, y=args.y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    ik = zero("moveit_msgs/msg/PositionIKRequest", group_name=args.robot, pose_stamped=pose)
    while time.monotonic() < deadline:
        response = client.call(ik_request=ik)
        if response is None:
            continue  # not discovered yet
        state = response.solution.joint_state
        print(
            json.dumps(
                {
                    "val": int(response.error_code.val),
                    "name": list(state.name),
                    "position": [float(v) for v in state.position],
                }
            ),
            flush=True,
        )
        client.close()
        return 0
    client.close()
    return 1


def _listing(parsed: list[dict]) -> dict:
    """`name [type]` of the topics (MP, MS) and services (SS, SC) in SDK-parsed tokens."""
    from zenoh_ros2_sdk.utils import dds_to_ros_type

    out: dict[str, set[str]] = {"topics": set(), "services": set()}
    for p in parsed:
        name = p["qualified_name"]
        if not name or name == "/" or name.startswith("/_"):
            continue
        kind = "topics" if p["kind"] in ("MP", "MS") else "services"
        out[kind].add(f"{name} [{dds_to_ros_type(p['dds_type'])}]")
    return {k: sorted(v) for k, v in out.items()}


def _listings(args) -> int:
    """`list`: the SDK's one-shot listing; `graph`: rmw_zenoh's graph cache (see the docstring)."""
    from zenoh_ros2_sdk import ZenohSession, get_service_names_and_types, get_topic_names_and_types
    from zenoh_ros2_sdk.discovery import _parse_liveliness_keyexpr

    ip, port = args.router.rsplit(":", 1)
    if args.mode == "list":
        for _ in range(args.count):
            t0 = time.monotonic()
            kw = {"domain_id": args.domain_id, "router_ip": ip, "router_port": int(port)}
            topics = get_topic_names_and_types(timeout=args.list_timeout, **kw)
            services = get_service_names_and_types(timeout=args.list_timeout, **kw)
            listing = {
                "topics": sorted(f"{n} [{', '.join(t)}]" for n, t in topics),
                "services": sorted(f"{n} [{', '.join(t)}]" for n, t in services),
                "s": round(time.monotonic() - t0, 3),
            }
            print(json.dumps(listing), flush=True)
        return 0

    import threading

    import zenoh

    alive: set[str] = set()
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:
        with lock:
            if sample.kind == zenoh.SampleKind.PUT:
                alive.add(str(sample.key_expr))
            else:
                alive.discard(str(sample.key_expr))

    session = ZenohSession.get_instance(ip, int(port))
    sub = session.liveliness.declare_subscriber(
        f"@ros2_lv/{args.domain_id}/**", on_token, history=True
    )
    time.sleep(args.interval)
    for _ in range(args.count):
        with lock:
            tokens = list(alive)
        parsed = [p for p in map(_parse_liveliness_keyexpr, tokens) if p is not None]
        print(json.dumps({**_listing(parsed), "tokens": len(tokens)}), flush=True)
        time.sleep(args.interval)
    sub.undeclare()
    return 0


def _run() -> int:
    try:
        return main()
    finally:
        from zenoh_ros2_sdk import ZenohSession

        if ZenohSession._instance is not None:  # an open session keeps the process alive
            ZenohSession._instance.close()


if __name__ == "__main__":
    sys.exit(_run())
