"""The access table (`services.common.access`) against the key module and the services' code, and
the Zenoh `access_control` configuration made from it (loaded by Zenoh itself)."""

from __future__ import annotations

import inspect
import json
import re

import pytest
import zenoh

from services.common import access, keys
from services.common.access import OBSERVER, ROUTER, TABLE, acl_config, allowed, reply_keys
from tests.conftest import ROOT

COLUMNS = ("put", "subscribe", "query", "queryable", "liveliness")
NOT_KEYS = {"ROOT", "DEFAULT_ROBOT", "SERVICES", "parse_held_by", "robot_of"}
_USE = re.compile(r"(?<![\w.])keys\.([A-Za-z_]\w*)(\(\))?")


def _services_code() -> list[str]:
    return [
        path.read_text()
        for path in (ROOT / "services").rglob("*.py")
        if path.name != "keys.py" and "from services.common import keys" in path.read_text()
    ]


def _key_names_used_by_the_services(no_args: bool = False) -> set[str]:
    """Every `keys.<name>` of `services.common.keys` that a module of services/ uses (`no_args`:
    called as `keys.<name>()`, its wildcard form)."""
    used = {
        name
        for text in _services_code()
        for name, call in _USE.findall(text)
        if hasattr(keys, name) and (call or not no_args)  # not `keys.py` in a docstring
    }
    return used - NOT_KEYS


def _samples(name: str) -> list[str]:
    """Concrete keys of `keys.<name>` (ids filled in), and its wildcard form where the services
    use it (`keys.alive()`, `keys.stats()`)."""
    member = getattr(keys, name)
    if isinstance(member, str):
        return [member]
    if name == "pinn_replica":
        served = (
            keys.PINN_IK,
            keys.PINN_IK_API,
            keys.pinn_models("list"),
            keys.pinn_jobs("submit"),
        )
        return [keys.pinn_replica("3", key) for key in served]
    params = inspect.signature(member).parameters.values()
    samples = [member(*("id7" for _ in params))]
    if name in _key_names_used_by_the_services(no_args=True):
        samples.append(member())
    return samples


def _anyone(key: str) -> list[tuple[str, str]]:
    return [
        (identity, column)
        for identity in TABLE
        for column in COLUMNS
        if allowed(identity, column, key)
    ]


def test_every_identity_of_the_stack_has_a_row():
    assert {*keys.SERVICES, "gateway", "ros2_bridge", OBSERVER} == set(TABLE)
    assert access.IDENTITIES == (ROUTER, *access.SERVICE_IDENTITIES, OBSERVER)


def test_every_key_the_services_use_is_in_the_table():
    used = _key_names_used_by_the_services()
    # The scan finds what it should (a key function added to a service shows up here).
    assert {"joint_targets", "PINN_IK", "pinn_replica", "alive", "stats"} <= used
    assert {"alive", "stats"} <= _key_names_used_by_the_services(no_args=True)
    missing = {key: name for name in sorted(used) for key in _samples(name) if not _anyone(key)}
    assert not missing, f"keys no identity may use: {missing}"


@pytest.mark.parametrize(
    "column, key, who",
    [
        # Only the loop (the orchestrator, or pinn when the loop asks it to publish the target
        # before its reply) and the ROS 2 bridge's trajectory action (which holds the loop off
        # meanwhile) move the arm; only the sim (or the bridge, for a robot ROS drives) says
        # where it is and what it sees.
        ("put", keys.joint_targets("arm0"), {"orchestrator", "pinn", "ros2_bridge"}),
        ("put", keys.joint_states("arm0"), {"sim_robot", "ros2_bridge"}),
        ("put", keys.camera_image("arm1"), {"sim_robot", "ros2_bridge"}),
        ("put", keys.detections("arm0"), {"perception"}),
        ("put", keys.pinn_deployments("arm0"), {"pinn"}),
        ("put", keys.PERCEPTION_LOCATORS, {"pinn"}),
        ("subscribe", keys.joint_targets("arm0"), {"sim_robot", "ros2_bridge", OBSERVER}),
        (
            "subscribe",
            keys.camera_image("arm0"),
            {"perception", "gateway", "ros2_bridge", OBSERVER},
        ),
        # Only the gateway (the HTTP API, behind its token) changes the scene, deploys, trains,
        # sets goals.
        ("query", keys.scene("arm0", "place"), {"gateway"}),
        ("query", keys.scene("arm0", "remove"), {"gateway"}),
        ("query", keys.pinn_models("deploy"), {"gateway"}),
        ("query", keys.pinn_jobs("submit"), {"gateway"}),
        ("query", keys.pinn_replica("1", keys.pinn_jobs("submit")), {"gateway"}),
        ("query", keys.loop("arm0", "goal"), {"gateway"}),
        ("query", keys.scene("arm0", "state"), {"gateway", OBSERVER}),
        ("query", keys.PINN_IK, {"orchestrator", "ros2_bridge"}),
        ("query", keys.pinn_replica("0", keys.PINN_IK), {"orchestrator"}),
        ("query", keys.description(), {"orchestrator", "pinn", "gateway", "ros2_bridge", OBSERVER}),
        ("queryable", keys.scene("arm0", "place"), {"sim_robot"}),
        ("queryable", keys.PINN_IK, {"pinn"}),
        ("queryable", keys.pinn_replica("2", keys.pinn_models("deploy")), {"pinn"}),
        ("queryable", keys.loop("arm0", "goal"), {"orchestrator"}),
        ("queryable", keys.description("arm0"), {"sim_robot", "ros2_bridge"}),
        ("liveliness", keys.held_by("arm0", "ros_trajectory", "9f2c"), {"ros2_bridge"}),
        ("liveliness", keys.held_by("arm0", "gateway", "1"), set()),
        (
            "subscribe",
            keys.held_by("arm0", "ros_trajectory", "9f2c"),
            {"orchestrator", "pinn", OBSERVER},
        ),
        ("liveliness", keys.alive("pinn", "0"), {"pinn"}),
        ("liveliness", keys.alive("gateway", "0"), {"gateway"}),
    ],
)
def test_who_may_do_what(column, key, who):
    assert {identity for identity in TABLE if allowed(identity, column, key)} == who


def test_each_service_answers_for_itself_only():
    for identity in access.SERVICE_IDENTITIES:
        for other in access.SERVICE_IDENTITIES:
            assert allowed(identity, "liveliness", keys.alive(other, "0")) == (identity == other)
            assert allowed(identity, "queryable", keys.stats(other, "0")) == (identity == other)


def test_the_observer_reads_and_never_writes():
    grants = TABLE[OBSERVER]
    assert grants.put == grants.queryable == grants.liveliness == ()
    assert allowed(OBSERVER, "subscribe", keys.joint_states("arm0"))
    assert allowed(OBSERVER, "query", keys.alive())
    for write in (
        keys.scene("arm0", "place"),
        keys.loop("arm0", "goal"),
        keys.pinn_models("deploy"),
        keys.pinn_jobs("submit"),
        keys.pinn_jobs("cancel"),
        keys.PINN_IK,
    ):
        assert not allowed(OBSERVER, "query", write), write
    assert not reply_keys(OBSERVER)


def test_a_queryable_may_reply_on_the_wildcard_keys_it_is_asked_on():
    # `query.reply(query.key_expr, ...)`: the gateway's `pinnbot/stats/*/*` is answered on that.
    assert keys.stats() in reply_keys("pinn")
    assert keys.description() in reply_keys("sim_robot")
    assert allowed("pinn", "reply", keys.stats("pinn", "0"))
    assert not allowed("perception", "reply", keys.PINN_IK)


def test_an_unknown_identity_may_do_nothing_and_the_router_everything():
    assert not _anyone_as("intruder")
    assert allowed(ROUTER, "put", keys.joint_targets("arm0"))


def _anyone_as(identity: str) -> bool:
    return any(allowed(identity, c, keys.joint_states("arm0")) for c in COLUMNS)


def test_the_zenoh_configuration_denies_by_default_and_is_consistent():
    conf = acl_config()
    assert conf["enabled"] is True and conf["default_permission"] == "deny"
    rule_ids = [r["id"] for r in conf["rules"]]
    subject_ids = [s["id"] for s in conf["subjects"]]
    assert len(set(rule_ids)) == len(rule_ids) and len(set(subject_ids)) == len(subject_ids)
    assert set(subject_ids) == set(access.IDENTITIES)
    for subject in conf["subjects"]:
        assert subject["cert_common_names"] == [subject["id"]]
    for policy in conf["policies"]:
        assert set(policy["rules"]) <= set(rule_ids) and set(policy["subjects"]) <= set(subject_ids)
    for rule in conf["rules"]:
        assert set(rule["messages"]) <= set(access.ALL_MESSAGES) and rule["key_exprs"]
        assert rule["permission"] == "allow"
        for key_expr in rule["key_exprs"]:
            assert str(zenoh.KeyExpr(key_expr)) == key_expr  # canonical, as Zenoh wants it
    ingress = {r["id"]: r for r in conf["rules"] if r["flows"] == ["ingress"]}
    assert ingress["orchestrator/put"]["key_exprs"] == [keys.joint_targets("*")]
    assert ingress["orchestrator/put"]["messages"] == ["put"]
    assert ingress["gateway/subscribe"]["messages"] == [
        "declare_subscriber",
        "declare_liveliness_subscriber",
    ]
    assert not [r for r in conf["rules"] if r["id"].startswith(f"{OBSERVER}/put")]


def test_zenoh_takes_the_configuration():
    # Zenoh's own parser (zenoh-config's AclConfig): unknown fields or message names fail here.
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl_config()))
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    assert len(json.loads(conf.get_json("access_control/rules"))) == len(acl_config()["rules"])
