"""Who may do what on the bus: one table, and the Zenoh `access_control` configuration made from it.

Each identity (the common name of its certificate, `services.stack.pki`) has the key expressions
it may put on, subscribe to, query, answer (declare queryables on and reply from) and declare
liveliness tokens on, built from `services.common.keys` with `*` for the ids that vary. The table
was read off the services' code (every `keys.<fn>(` call in `services/*/node.py` and the modules
they use) and agrees with the README's wiring table; `tests/common/test_access.py` checks it
against `keys.py`, and an end-to-end test runs the whole loop under it.

`acl_config()` turns the table into Zenoh's rules (default deny), which the router and every
peer apply when the bus runs on mutual TLS (`services.common.bus.zenoh_config`). The rules check
what a remote sends in (ingress): a put, a subscription, a query, a queryable, a reply, a token.
What a node sends out (egress) is allowed to every known identity: it can only be what some
identity was let put or answer, routed to where some identity was let subscribe or ask, so a
second check would decide nothing and cost a lookup per message. A certificate of the CA whose
common name is in no subject matches nothing, and gets the default: deny.

The router forwards for others (what it lets in has passed its own check), so peers allow it
everything. The observer (tools, dashboards) reads: subscribes, and queries only the verbs that
change nothing; it puts nothing, answers nothing, declares no token.

A denied message is dropped by Zenoh without a word to the sender, and not counted anywhere the
project can read: the eclipse-zenoh 1.10.2 wheel is built without Zenoh's `stats` feature, so its
admin space's metrics (`@/<zid>/router/metrics`) hold only the build info, not the
access-control drops. Zenoh logs each denial at trace level only:
`RUST_LOG=zenoh::net::routing::interceptor::access_control=trace` (`... is unauthorized to Put
(ingress) on pinnbot/robots/arm0/joint_targets`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, fields

from services.common import keys

ROUTER = "router"
OBSERVER = "observer"

ROS_ADMIN = "@ros2_lv/**"
"""rmw_zenoh's graph tokens (`services/ros2_bridge/ros_keys.py`): a verbatim chunk (`@...`),
which Zenoh's `**` does not match, so named where it is meant."""
EVERYTHING = ("**", ROS_ADMIN)


def _ros_topic(topic: str) -> str:
    """Every ROS domain's data key of `topic` (`<domain>/<topic>/<dds type>/<type hash>`)."""
    return f"*/{topic.strip('/')}/*/*"


# The ROS side of the bridge (services/ros2_bridge/ros_keys.py), robots as `*`. A robot only ROS
# drives uses the settings' topics; these are their defaults (`Ros2BridgeSettings`): other
# names (a namespace, a ROS robot's topics, another TRAJECTORY_CONTROLLER) need adding here.
_FJT = "joint_trajectory_controller/follow_joint_trajectory/_action"
"""The trajectory action's services and topics (`/<controller>/follow_joint_trajectory/_action/
...`), at the root with one robot bridged, under `/<robot>` with several."""
_ROS_LATCHED = [
    _ros_topic(t)
    for t in (
        "/robot_description",
        "/*/robot_description",
        "/tf_static",
        f"/{_FJT}/status",
        f"/*/{_FJT}/status",
    )
]
"""TRANSIENT_LOCAL topics: Zenoh advanced publishers (`services/ros2_bridge/publisher.py`)."""
_ROS_OUT = [
    *_ROS_LATCHED,
    *(
        _ros_topic(t)
        for t in (
            "/joint_states",
            "/*/joint_states",
            "/tf",
            "/clock",
            "/*/camera/image_raw",
            "/*/camera/camera_info",
            "/*/detections",
            "/*/joint_trajectory",
            "/*/ik_solution",
            f"/{_FJT}/feedback",
            f"/*/{_FJT}/feedback",
            "/forward_position_controller/commands",
        )
    ),
]
_ROS_IN = [
    _ros_topic(t)
    for t in (
        "/*/ik_goal",
        "/joint_states",
        "/*/camera/image_raw",
        "/*/camera/camera_info",
    )
]
_ROS_SERVED = [
    _ros_topic(t)
    for t in (
        "/compute_ik",
        *(
            f"{ns}/{_FJT}/{verb}"
            for ns in ("", "/*")
            for verb in ("send_goal", "cancel_goal", "get_result")
        ),
    )
]
"""The bridge's ROS services (queryables, `services/ros2_bridge/service.py`)."""
_ADV = [f"{k}/@adv/**" for k in _ROS_LATCHED]
"""An advanced publisher's own keys (zenoh-ext, `<key>/@adv/pub/<zid>/<eid>/...`, a verbatim
chunk no `**` of the data key reaches): its cache's queryable, its liveliness token (publisher
detection) and the heartbeat it puts for sample-miss detection."""

_PINN_SERVED = (keys.PINN_IK, keys.PINN_IK_API, keys.pinn_models("*"), keys.pinn_jobs("*"))


@dataclass(frozen=True)
class Grants:
    """Key expressions an identity may use, per kind of use (Zenoh's ACL messages in brackets):

    put (put), subscribe (declare_subscriber, declare_liveliness_subscriber), query (query,
    liveliness_query), queryable (declare_queryable, reply), liveliness (liveliness_token).
    """

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    queryable: tuple[str, ...] = ()
    liveliness: tuple[str, ...] = ()


def _grants(**columns: Iterable[str]) -> Grants:
    return Grants(**{name: tuple(dict.fromkeys(keys_)) for name, keys_ in columns.items()})


def _service(name: str) -> dict[str, list[str]]:
    """What every service does besides its own work (`services.common.runtime.ServiceRuntime`)."""
    return {"queryable": [keys.stats(name, "*")], "liveliness": [keys.alive(name, "*")]}


def _with(common: dict[str, list[str]], **own: list[str]) -> Grants:
    merged = {name: [*own.get(name, []), *common.get(name, [])] for name in {*own, *common}}
    return _grants(**merged)


R = "*"  # any robot id

TABLE: dict[str, Grants] = {
    "sim_robot": _with(
        _service("sim_robot"),
        put=[
            keys.joint_states(R),
            keys.camera_image(R),
            keys.scene_events(R),
            keys.obstacles(R),
        ],
        subscribe=[keys.joint_targets(R)],
        queryable=[keys.scene(R, "*"), keys.description(R)],
    ),
    "perception": _with(
        _service("perception"),
        put=[keys.detections(R)],
        subscribe=[keys.camera_image(R), keys.PERCEPTION_LOCATORS],
        queryable=[keys.perception_locator(R)],
    ),
    "orchestrator": _with(
        _service("orchestrator"),
        put=[keys.joint_targets(R)],
        # the pinn replicas' tokens: services.common.presence.Presence
        subscribe=[
            keys.detections(R),
            keys.scene_events(R),
            keys.obstacles(R),
            keys.alive("pinn", "*"),
            keys.held_by(R),  # the bridge's trajectory holds: the loop yields
        ],
        query=[
            keys.PINN_IK,
            keys.pinn_replica("*", keys.PINN_IK),
            keys.description(R),
            keys.scene(R, "obstacles"),
        ],
        queryable=[keys.loop(R, "*")],
    ),
    "pinn": _with(
        _service("pinn"),
        # the loop's joint targets, published before the IK reply (services.pinn.node_targets)
        put=[
            keys.pinn_deployments(R),
            keys.pinn_job_progress("*"),
            keys.PERCEPTION_LOCATORS,
            keys.joint_targets(R),
        ],
        # the cells' obstacles, for IK that avoids collisions (services.pinn.cells); the holds,
        # under which it publishes no loop target; the detections, each of which cues a
        # rehearsal of the loop's IK query that follows it (services.pinn.warm)
        subscribe=[
            keys.pinn_deployments(R),
            keys.obstacles(R),
            keys.held_by(R),
            keys.detections(R),
        ],
        query=[keys.description(R), keys.scene(R, "obstacles")],  # services.pinn.fleet, cells
        queryable=[*_PINN_SERVED, *(keys.pinn_replica("*", k) for k in _PINN_SERVED)],
    ),
    "gateway": _with(
        _service("gateway"),
        subscribe=[
            keys.alive(),
            keys.pinn_job_progress("*"),
            keys.joint_states(R),
            keys.camera_image(R),
            keys.detections(R),
        ],
        query=[
            keys.PINN_IK_API,
            keys.pinn_replica("*", keys.PINN_IK_API),
            keys.pinn_jobs("*"),
            keys.pinn_replica("*", keys.pinn_jobs("*")),
            keys.pinn_models("*"),
            keys.scene(R, "*"),
            keys.loop(R, "*"),
            keys.description(R),
            keys.stats(),
        ],
    ),
    "ros2_bridge": _with(
        _service("ros2_bridge"),
        # joint states and camera of a robot only ROS drives, the ROS topics it feeds, and the
        # joint targets of a FollowJointTrajectory goal (services/ros2_bridge/action.py: while
        # its `held_by` token holds the loop off)
        put=[keys.joint_states(R), keys.camera_image(R), keys.joint_targets(R), *_ROS_OUT, *_ADV],
        subscribe=[
            keys.joint_states(R),
            keys.camera_image(R),
            keys.detections(R),
            keys.joint_targets(R),
            *_ROS_IN,
        ],
        # IK goals (`ik`), /compute_ik (`ik_api`), each robot's URDF (robot_state.py)
        query=[keys.PINN_IK, keys.PINN_IK_API, keys.description(R)],
        # a ROS robot's description, the ROS services, the latched topics' caches
        queryable=[keys.description(R), *_ROS_SERVED, *_ADV],
        liveliness=[ROS_ADMIN, *_ADV, keys.held_by(R, "ros_trajectory")],
    ),
    OBSERVER: _grants(
        subscribe=[
            keys.alive(),
            keys.joint_states(R),
            keys.camera_image(R),
            keys.detections(R),
            keys.joint_targets(R),
            keys.scene_events(R),
            keys.obstacles(R),
            keys.pinn_job_progress("*"),
            keys.pinn_deployments(R),
            keys.held_by(R),
        ],
        # reads only: not scene place/remove, loop goal, models deploy, jobs submit/cancel, IK
        query=[
            keys.alive(),
            keys.held_by(R),
            keys.scene(R, "state"),
            keys.scene(R, "list"),
            keys.scene(R, "obstacles"),
            keys.description(R),
            keys.loop(R, "state"),
            keys.loop(R, "latency"),
            keys.perception_locator(R),
            keys.pinn_models("list"),
            keys.pinn_models("plot"),
            keys.pinn_jobs("status"),
            keys.pinn_jobs("list"),
            keys.stats(),
        ],
    ),
}
"""identity → what it may do. The services' identities are their kinds (`load_settings`)."""

SERVICE_IDENTITIES = tuple(name for name in TABLE if name != OBSERVER)
IDENTITIES = (ROUTER, *SERVICE_IDENTITIES, OBSERVER)
"""Every identity `services.stack.pki` makes a certificate for."""

ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
"""Zenoh 1.x's ACL message kinds (`AclMessage` in zenoh-config)."""
MESSAGES = {
    "put": ("put",),
    "subscribe": ("declare_subscriber", "declare_liveliness_subscriber"),
    "query": ("query", "liveliness_query"),
    "queryable": ("declare_queryable",),
    "liveliness": ("liveliness_token",),
}
"""Table column → the ACL messages it allows; `reply` follows from `queryable` (`reply_keys`)."""


def reply_keys(identity: str, table: dict[str, Grants] = TABLE) -> tuple[str, ...]:
    """Where `identity` may reply: its queryables' keys, and each query key of the table that
    reaches one of them. A queryable answers on the query's key expression
    (`query.reply(query.key_expr, ...)`): a query on `pinnbot/stats/*/*` is answered on that,
    which a rule on `pinnbot/stats/pinn/*` would not include."""
    import zenoh

    served = [zenoh.KeyExpr(k) for k in table[identity].queryable]
    reaching = [
        q
        for grants in table.values()
        for q in grants.query
        if any(zenoh.KeyExpr(q).intersects(s) for s in served)
    ]
    return tuple(dict.fromkeys([*table[identity].queryable, *reaching]))


def acl_config(table: dict[str, Grants] = TABLE) -> dict:
    """Zenoh's `access_control` section for `table`: one subject per identity (matched by the
    certificate's common name), its rules (ingress, allow), the router allowed everything, egress
    allowed to all of them, everything else denied."""
    rules: list[dict] = []
    policies: list[dict] = []
    subjects = [{"id": name, "cert_common_names": [name]} for name in (ROUTER, *table)]

    def rule(rule_id: str, messages: Iterable[str], key_exprs: Iterable[str]) -> str:
        rules.append(
            {
                "id": rule_id,
                "messages": list(messages),
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": sorted(key_exprs),
            }
        )
        return rule_id

    policies.append(
        {"id": ROUTER, "rules": [rule(ROUTER, ALL_MESSAGES, EVERYTHING)], "subjects": [ROUTER]}
    )
    for name, grants in table.items():
        own = []
        for column in fields(Grants):
            key_exprs = getattr(grants, column.name)
            if key_exprs:
                own.append(rule(f"{name}/{column.name}", MESSAGES[column.name], key_exprs))
        if grants.queryable:
            own.append(rule(f"{name}/reply", ("reply",), reply_keys(name, table)))
        if own:
            policies.append({"id": name, "rules": own, "subjects": [name]})
    rules.append(
        {
            "id": "egress",
            "messages": list(ALL_MESSAGES),
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": list(EVERYTHING),
        }
    )
    policies.append({"id": "egress", "rules": ["egress"], "subjects": [s["id"] for s in subjects]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def allowed(identity: str, column: str, key: str, table: dict[str, Grants] = TABLE) -> bool:
    """Whether `identity` may use `key` as `column` of the table says (a key expression
    included by one of its grants, as Zenoh decides); the router may do anything."""
    import zenoh

    if identity == ROUTER:
        return True
    if identity not in table:
        return False
    grants = reply_keys(identity, table) if column == "reply" else getattr(table[identity], column)
    target = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(g).includes(target) for g in grants)
