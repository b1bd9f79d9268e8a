"""What a ROS 2 user types against pinnbot, and what comes back, from a real run of pinnbot (no
ROS is installed here: the three commands' output is printed by this script, in their layout,
from the messages pinnbot really sent).

    python -m bench.ros2_commands [--out FILE]

Starts the embedded stack's router, pinn, sim_robot (the planar arm, PyBullet DIRECT) and the
ROS 2 bridge as processes on free loopback ports with a fresh data dir, then, as a ROS user:

    ros2 topic echo --once /joint_states      zenoh-ros2-sdk's subscriber, one message (shown
                                              again as `--flow-style` prints it: lists inline)
    ros2 service call /compute_ik ...         zenoh-ros2-sdk's service client, one call
    ros2 action send_goal ...                 rmw_zenoh_cpp's action client as the transport
                                              tests make it (tests/ros2_bridge/ros_client.py):
                                              send_goal, get_result

Each is printed as ros2cli prints it: `topic echo` and `action send_goal` as YAML
(rosidl_runtime_py's `message_to_yaml`: the fields in their order, PyYAML's block style; echo
truncates at 128 items), `service call` as rosidl's Python `repr` of the request and response
(what ros2service's `call` prints). The fixed lines around them are ros2cli's. The request and
the goal are read from the YAML of the very command shown, as `ros2` reads them.
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
import tempfile
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bench.common import temp_stack
from services.common.bus import open_session
from services.common.settings import ServiceSettings
from services.ros2_bridge.interfaces import default
from services.ros2_bridge.msgdefs import write_msg_files
from services.ros2_bridge.wire import FOLLOW_JOINT_TRAJECTORY, GET_POSITION_IK, JOINT_STATE, Codec

SERVICES = ("pinn", "sim_robot", "ros2_bridge")
ACTION = "/joint_trajectory_controller/follow_joint_trajectory"
IK_REQUEST = (
    "{ik_request: {group_name: arm0, pose_stamped: {header: {frame_id: world}, "
    "pose: {position: {x: 0.45, y: 0.35}, orientation: {w: 1.0}}}}}"
)
GOAL = (
    "{trajectory: {joint_names: [joint1, joint2], points: ["
    "{positions: [0.6, 0.4], time_from_start: {sec: 1}}, "
    "{positions: [0.9, 0.9], time_from_start: {sec: 2}}]}}"
)
COMMANDS = {
    "echo": "ros2 topic echo --once /joint_states",
    "echo_flow": "ros2 topic echo --once --flow-style /joint_states",
    "call": f'ros2 service call /compute_ik {GET_POSITION_IK} "{IK_REQUEST}"',
    "goal": f'ros2 action send_goal {ACTION} {FOLLOW_JOINT_TRAJECTORY} "{GOAL}"',
}
STATUS = {1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED", 5: "CANCELED"}
STATUS[6] = "ABORTED"
ECHO_TRUNCATE = 128  # ros2 topic echo's default --truncate-length
NUMERIC = {"float32", "float64", *(f"{u}int{n}" for u in ("", "u") for n in (8, 16, 32, 64))}
CODEC = Codec("jazzy")

# ---------------------------------------------------------------- ros2cli's layouts


def _fields(type_name: str) -> list:
    return CODEC.store.fielddefs[type_name][1]


def to_ordereddict(msg: Any, type_name: str, truncate: int | None = None) -> OrderedDict:
    """rosidl_runtime_py's `message_to_ordereddict`: the fields in their order, arrays as lists
    (numpy scalars as Python's), strings and sequences cut at `truncate` with a `...`."""
    out = OrderedDict()
    for name, (kind, rest) in _fields(type_name):
        out[name] = _value(getattr(msg, name), kind.name, rest, truncate)
    return out


def _value(value: Any, kind: str, rest: Any, truncate: int | None) -> Any:
    if kind == "NAME":
        return to_ordereddict(value, rest, truncate)
    if kind == "BASE":
        if isinstance(value, str) and truncate is not None and len(value) > truncate:
            return value[:truncate] + "..."
        return value.item() if isinstance(value, np.generic) else value
    (elem_kind, elem_rest), _ = rest
    items = list(value)
    cut = truncate is not None and len(items) > truncate
    items = [_value(v, elem_kind.name, elem_rest, truncate) for v in items[: truncate or None]]
    return items + ["..."] if cut else items


def _represent_ordereddict(dumper: yaml.Dumper, data: OrderedDict) -> yaml.Node:
    items = [(dumper.represent_data(k), dumper.represent_data(v)) for k, v in data.items()]
    return yaml.nodes.MappingNode("tag:yaml.org,2002:map", items)


yaml.add_representer(OrderedDict, _represent_ordereddict)


def message_to_yaml(
    msg: Any, type_name: str, truncate: int | None = None, flow: bool = False
) -> str:
    """rosidl_runtime_py's `message_to_yaml` (no line width; block style, or `flow` as
    `ros2 topic echo --flow-style` asks)."""
    return yaml.dump(
        to_ordereddict(msg, type_name, truncate),
        allow_unicode=True,
        width=sys.maxsize,
        default_flow_style=flow,
    )


def rosidl_repr(msg: Any, type_name: str) -> str:
    """The `repr` of rosidl's generated Python message: `pkg.msg.Name(field=value, ...)`;
    a sequence of numbers (a Python `array.array` there) shows as a list, a fixed array of
    numbers (a numpy array there) as numpy shows it."""
    args = []
    for name, (kind, rest) in _fields(type_name):
        args.append(f"{name}={_repr(getattr(msg, name), kind.name, rest)}")
    return f"{type_name.replace('/', '.')}({', '.join(args)})"


def _repr(value: Any, kind: str, rest: Any) -> str:
    if kind == "NAME":
        return rosidl_repr(value, rest)
    if kind == "BASE":
        return repr(value.item() if isinstance(value, np.generic) else value)
    (elem_kind, elem_rest), _ = rest
    numeric = elem_kind.name == "BASE" and elem_rest[0] in NUMERIC
    if kind == "ARRAY" and numeric:
        return repr(np.asarray(value, dtype=elem_rest[0]))
    if numeric:
        return repr([v.item() if isinstance(v, np.generic) else v for v in value])
    return "[" + ", ".join(_repr(v, elem_kind.name, elem_rest) for v in value) + "]"


def set_fields(msg: Any, type_name: str, values: dict) -> Any:
    """rosidl_runtime_py's `set_message_fields`: the YAML's values onto a default message."""
    fields = dict(_fields(type_name))
    for name, given in values.items():
        kind, rest = fields[name]
        setattr(msg, name, _field(getattr(msg, name), kind.name, rest, given))
    return msg


def _field(current: Any, kind: str, rest: Any, given: Any) -> Any:
    if kind == "NAME":
        return set_fields(current, rest, given)
    if kind == "BASE":
        return float(given) if rest[0].startswith("float") else type(current)(given)
    (elem_kind, elem_rest), _ = rest
    if elem_kind.name == "NAME":
        return [set_fields(default(CODEC.store, elem_rest), elem_rest, v) for v in given]
    if elem_rest[0] in NUMERIC:
        return np.asarray(given, dtype=elem_rest[0])
    return list(given)


# ---------------------------------------------------------------- the three commands


def echo_joint_states(router: str) -> tuple[str, str]:
    """One /joint_states message as `echo` prints it, and as `echo --flow-style` would (the
    README's one line; the same message, received once)."""
    from zenoh_ros2_sdk import ROS2Subscriber

    got: queue.Queue = queue.Queue()
    ip, port = router.removeprefix("tcp/").rsplit(":", 1)
    sub = ROS2Subscriber("/joint_states", JOINT_STATE, got.put, router_ip=ip, router_port=int(port))
    try:
        msg = got.get(timeout=30)
    finally:
        sub.close()
    return tuple(
        message_to_yaml(msg, JOINT_STATE, ECHO_TRUNCATE, flow) + "---" for flow in (False, True)
    )


def call_compute_ik(router: str) -> tuple[str, Any]:
    from zenoh_ros2_sdk import ROS2ServiceClient

    ip, port = router.removeprefix("tcp/").rsplit(":", 1)
    request_type, response_type = f"{GET_POSITION_IK}_Request", f"{GET_POSITION_IK}_Response"
    request = set_fields(
        default(CODEC.store, request_type), request_type, yaml.safe_load(IK_REQUEST)
    )
    client = ROS2ServiceClient(
        "/compute_ik",
        GET_POSITION_IK,
        router_ip=ip,
        router_port=int(port),
        timeout=5.0,
        # its own hash of GetPositionIK is not ROS 2's (tests/ros2_bridge/test_services_transport.py)
        type_hash=CODEC.type_hash(GET_POSITION_IK),
    )
    sdk = client.session_mgr.store
    ik = sdk.deserialize_cdr(
        CODEC.serialize(request.ik_request), "moveit_msgs/msg/PositionIKRequest"
    )
    lines, deadline = [], time.monotonic() + 30
    try:
        response = client.call(ik_request=ik)
        if response is None:  # not discovered yet: what ros2 says while it waits
            lines.append("waiting for service to become available...")
        while response is None and time.monotonic() < deadline:
            time.sleep(0.2)
            response = client.call(ik_request=ik)
    finally:
        client.close()
    if response is None:
        raise RuntimeError("/compute_ik did not answer")
    response = CODEC.deserialize(
        bytes(sdk.serialize_cdr(response, response.__msgtype__)), response_type
    )
    lines += [
        f"requester: making request: {rosidl_repr(request, request_type)}\n",
        f"response:\n{rosidl_repr(response, response_type)}\n",
    ]
    return "\n".join(lines), response


def send_goal(router: str) -> tuple[str, int]:
    from tests.ros2_bridge.ros_client import ActionClient

    goal_type, result_type = f"{FOLLOW_JOINT_TRAJECTORY}_Goal", f"{FOLLOW_JOINT_TRAJECTORY}_Result"
    settings = ServiceSettings(
        zenoh_mode="peer", zenoh_connect=[router], zenoh_listen=["tcp/127.0.0.1:0"]
    )
    goal = set_fields(default(CODEC.store, goal_type), goal_type, yaml.safe_load(GOAL))
    lines = ["Waiting for an action server to become available..."]
    with open_session(settings) as session:
        client = ActionClient(session, CODEC, ACTION)
        deadline = time.monotonic() + 30
        while True:
            try:
                gid, sent = client.send(goal)
                break
            except queue.Empty:  # no server discovered yet: ros2 waits for it
                if time.monotonic() > deadline:
                    raise
        lines.append(f"Sending goal:\n     {message_to_yaml(goal, goal_type)}")
        if not sent.accepted:
            return "\n".join([*lines, "Goal was rejected."]), 0
        lines.append(f"Goal accepted with ID: {bytes(gid.uuid).hex()}\n")
        body, _, _ = client.result(gid).get(timeout=30)
    lines.append(f"Result:\n    {message_to_yaml(body.result, result_type)}")
    lines.append(f"Goal finished with status: {STATUS.get(body.status, 'UNKNOWN')}")
    return "\n".join(lines), int(body.status)


def run() -> str:
    sections = []
    with tempfile.TemporaryDirectory(prefix="pinnbot-ros2-commands-msgs-") as tmp:
        from zenoh_ros2_sdk.message_registry import get_registry

        get_registry(str(write_msg_files(Path(tmp) / "msgs")))  # the SDK's definitions
        with temp_stack("pinnbot-ros2-commands-stack-", services=SERVICES) as stack:
            stack.wait_ready(timeout=300)
            router = stack.router_endpoint
            try:
                block, flow = echo_joint_states(router)
                sections += [("echo", block), ("echo_flow", flow)]
                text, response = call_compute_ik(router)
                if response.error_code.val != 1:
                    raise RuntimeError(f"/compute_ik answered {response.error_code}")
                sections.append(("call", text))
                text, status = send_goal(router)
                if status != 4:
                    raise RuntimeError(f"the goal ended {STATUS.get(status, status)}:\n{text}")
                sections.append(("goal", text))
            finally:
                from zenoh_ros2_sdk import ZenohSession

                if ZenohSession._instance is not None:
                    ZenohSession._instance.close()
                    ZenohSession._instance = None
    return "\n\n".join(f"$ {COMMANDS[name]}\n{text}" for name, text in sections) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="also write the transcript here")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    text = run()
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    print(
        f"(pinnbot's real messages; {time.monotonic() - t0:.0f} s, load {os.getloadavg()[0]:.2f})",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
