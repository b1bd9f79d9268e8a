"""ROS 2 services and actions in a rosbags type store: the `.srv` / `.action` files (and `.msg`
files they need) of `services/ros2_bridge/msgs/` registered as the types ROS 2 generates from
them, so that a `Codec` serializes their requests and replies and hashes them as ROS 2 does.

For a service `pkg/srv/Name` (rosidl, REP-2011 "type description" of services):

    pkg/srv/Name_Request    the fields above `---`
    pkg/srv/Name_Response   the fields below
    pkg/srv/Name_Event      service_msgs/ServiceEventInfo info, Name_Request[<=1] request,
                            Name_Response[<=1] response (service introspection)
    pkg/srv/Name            Name_Request request_message, Name_Response response_message,
                            Name_Event event_message: the type whose RIHS01 hash goes into the
                            service's Zenoh key and liveliness token

For an action `pkg/action/Name` (rosidl's action generation, `action_msgs`):

    pkg/action/Name_Goal, _Result, _Feedback          the three parts of the file
    pkg/action/Name_SendGoal                          a service: (UUID goal_id, Name_Goal goal) →
                                                      (bool accepted, builtin_interfaces/Time stamp)
    pkg/action/Name_GetResult                         a service: (UUID goal_id) →
                                                      (int8 status, Name_Result result)
    pkg/action/Name_FeedbackMessage                   UUID goal_id, Name_Feedback feedback

(`_cancel_goal` is `action_msgs/srv/CancelGoal`, `_status` `action_msgs/msg/GoalStatusArray`.)
rosbags' msg parser files names of a `srv` / `action` folder under `pkg/srv/msg/...`; they are
put back where ROS 2 has them (`pkg/srv/Name_Request`, and `pkg/msg/X` for a package's message).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

MSGS = Path(__file__).resolve().parent / "msgs"
SEP = "---"
EVENT_INFO = "service_msgs/msg/ServiceEventInfo"
UUID = "unique_identifier_msgs/msg/UUID"


def register_folder(store: Any, root: Path = MSGS) -> list[str]:
    """Every `.msg`, `.srv` and `.action` under `root/<pkg>/{msg,srv,action}/`, registered with
    `store` (messages first: services and actions use them); the names registered."""
    texts: dict[str, str] = {}
    for path in sorted(root.glob("*/msg/*.msg")):
        texts[f"{path.parts[-3]}/msg/{path.stem}"] = path.read_text()
    for path in sorted(root.glob("*/srv/*.srv")):
        texts |= service_types(f"{path.parts[-3]}/srv/{path.stem}", path.read_text())
    for path in sorted(root.glob("*/action/*.action")):
        texts |= action_types(f"{path.parts[-3]}/action/{path.stem}", path.read_text())
    generated = {name.rsplit("/", 1)[1] for name in texts if "/msg/" not in name}
    types: dict[str, Any] = {}
    for name, text in texts.items():
        for parsed, definition in get_types_from_msg(text, name).items():
            types[_fix(parsed, generated)] = _fix_definition(definition, generated)
    store.register(types)
    return list(types)


def service_types(srv: str, text: str) -> dict[str, str]:
    """The msg texts of the types ROS 2 makes of service `srv` (`pkg/srv/Name`)."""
    parts = _split(text, 2, srv)
    request, response = f"{srv}_Request", f"{srv}_Response"
    return {
        request: parts[0],
        response: parts[1],
        f"{srv}_Event": (f"{EVENT_INFO} info\n{request}[<=1] request\n{response}[<=1] response\n"),
        srv: (
            f"{request} request_message\n{response} response_message\n{srv}_Event event_message\n"
        ),
    }


def action_types(action: str, text: str) -> dict[str, str]:
    """The msg texts of the types ROS 2 makes of action `action` (`pkg/action/Name`)."""
    goal, result, feedback = _split(text, 3, action)
    out = {f"{action}_Goal": goal, f"{action}_Result": result, f"{action}_Feedback": feedback}
    out |= service_types(
        f"{action}_SendGoal",
        f"{UUID} goal_id\n{action}_Goal goal\n{SEP}\nbool accepted\nbuiltin_interfaces/Time stamp\n",
    )
    out |= service_types(
        f"{action}_GetResult", f"{UUID} goal_id\n{SEP}\nint8 status\n{action}_Result result\n"
    )
    out[f"{action}_FeedbackMessage"] = f"{UUID} goal_id\n{action}_Feedback feedback\n"
    return out


def _split(text: str, n: int, name: str) -> list[str]:
    parts, current = [], []
    for line in text.splitlines():
        if line.strip() == SEP:
            parts.append("\n".join(current) + "\n")
            current = []
        else:
            current.append(line)
    parts.append("\n".join(current) + "\n")
    if len(parts) != n:
        raise ValueError(f"{name}: {len(parts)} parts separated by '---', need {n}")
    return parts


def _fix(name: str, generated: set[str]) -> str:
    """rosbags' `pkg/srv/msg/X` or `pkg/action/X` → `pkg/srv/X` for a generated type, else
    `pkg/msg/X` (a relative name in a `.srv` or `.action` file is one of its package's messages)."""
    parts = name.split("/")
    if len(parts) in (3, 4) and parts[1] in ("srv", "action") and parts[-2] in (parts[1], "msg"):
        if parts[-1] in generated:
            return f"{parts[0]}/{parts[1]}/{parts[-1]}"
        return f"{parts[0]}/msg/{parts[-1]}"
    return name


def rihs01(store: Any, type_name: str) -> str:
    """REP-2011's RIHS01 hash of `type_name` as ROS 2 computes it: rosbags' `hash_rihs01` with
    a `.msg` `char` hashed as the `uint8` rosidl makes of it (`rosidl_adapter`: msg `char` is
    IDL `uint8`; rosbags keeps `char`, which changes `service_msgs/ServiceEventInfo`'s hash
    (`char[16] client_gid`) and so every service's)."""
    return Typestore.hash_rihs01(_AsIdl(store.fielddefs), type_name)


class _AsIdl:
    def __init__(self, fielddefs: dict) -> None:
        self.fielddefs = {
            name: (consts, [(f, _char_as_uint8(desc)) for f, desc in fields])
            for name, (consts, fields) in fielddefs.items()
        }


def _char_as_uint8(desc: Any) -> Any:
    kind, rest = desc
    if kind.name == "BASE" and rest[0] == "char":
        return kind, ("uint8", rest[1])
    if kind.name in ("ARRAY", "SEQUENCE"):
        inner, count = rest
        return kind, (_char_as_uint8(inner), count)
    return desc


def _fix_definition(definition: Any, generated: set[str]) -> Any:
    consts, fields = definition
    return consts, [(name, _fix_field(desc, generated)) for name, desc in fields]


def _fix_field(desc: Any, generated: set[str]) -> Any:
    kind, rest = desc
    if kind.name == "NAME":
        return kind, _fix(rest, generated)
    if kind.name in ("ARRAY", "SEQUENCE"):
        inner, count = rest
        return kind, (_fix_field(inner, generated), count)
    return desc


_DTYPES = {
    "bool": np.bool_,
    "int8": np.int8,
    "uint8": np.uint8,
    "byte": np.uint8,
    "char": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def default(store: Any, type_name: str, **fields: Any) -> Any:
    """A `type_name` message with `fields` set and every other field at its zero value (empty
    sequences, zeroed arrays, nested messages of zeros), as rosidl's default constructor makes
    it: MoveIt's and control_msgs' messages have dozens of fields a reply leaves empty."""
    _, defs = store.fielddefs[type_name]
    values = {}
    for name, desc in defs:
        values[name] = fields.pop(name) if name in fields else _zero(store, desc)
    if fields:
        raise TypeError(f"{type_name} has no fields {sorted(fields)}")
    return store.types[type_name](**values)


def _zero(store: Any, desc: Any) -> Any:
    kind, rest = desc
    if kind.name == "BASE":
        base = rest[0]
        if base == "string":
            return ""
        if base == "bool":
            return False
        return 0.0 if base.startswith("float") else 0
    if kind.name == "NAME":
        return default(store, rest)
    inner, count = rest
    inner_kind, inner_rest = inner
    if inner_kind.name == "BASE" and inner_rest[0] in _DTYPES:
        n = count if kind.name == "ARRAY" else 0
        return np.zeros(n, dtype=_DTYPES[inner_rest[0]])
    if kind.name == "ARRAY":
        return [_zero(store, inner) for _ in range(count)]
    return []
