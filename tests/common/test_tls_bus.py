"""The bus on mutual TLS (`services.common.bus` with `PINNBOT_ZENOH_TLS_DIR`), and listening beyond
loopback without it: what is refused before a session opens, and real sessions on
tls/127.0.0.1:<free port> with the certificates of `services.stack.pki` and the access rules of
`services.common.access` (a router in this process, clients and peers of each identity)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from services.common import keys
from services.common.bus import (
    endpoint_host,
    endpoint_problems,
    is_loopback_endpoint,
    open_session,
    zenoh_config,
)
from services.common.settings import ServiceSettings
from services.stack.launcher import router_config
from services.stack.pki import make_pki
from tests.conftest import ROOT, free_port, wait_until

# ---------------------------------------------------------------- before a session opens


@pytest.mark.parametrize(
    "endpoint, host, loopback",
    [
        ("tcp/127.0.0.1:7447", "127.0.0.1", True),
        ("tls/127.0.0.2:0", "127.0.0.2", True),
        ("tcp/[::1]:7447", "::1", True),
        ("tcp/localhost:7447#iface=lo", "localhost", True),
        ("tcp/0.0.0.0:7447", "0.0.0.0", False),
        ("tcp/[::]:0", "::", False),
        ("tcp/10.0.0.2:7447?prio=1", "10.0.0.2", False),
        ("tcp/robot-host:7447", "robot-host", False),
        ("unixsock-stream/tmp/zenoh.sock", "tmp/zenoh.sock", True),
    ],
)
def test_endpoints_are_told_loopback_or_not(endpoint, host, loopback):
    assert endpoint_host(endpoint)[1] == host
    assert is_loopback_endpoint(endpoint) is loopback


def test_listening_beyond_loopback_without_tls_is_refused_naming_the_setting():
    for listen in (["tcp/0.0.0.0:0"], ["tcp/127.0.0.1:0", "tcp/10.1.2.3:7447"]):
        with pytest.raises(ValueError, match="PINNBOT_ZENOH_TLS_DIR") as refused:
            zenoh_config(ServiceSettings(zenoh_mode="peer", zenoh_listen=listen))
        assert "beyond loopback" in str(refused.value)
    # A peer that names no endpoint listens where Zenoh's default says: every interface.
    with pytest.raises(ValueError, match=r"'tcp/\[::\]:0' listens beyond loopback"):
        zenoh_config(ServiceSettings(zenoh_mode="peer"))
    # Dialling another host is not listening; loopback, or the opt-out, may listen.
    zenoh_config(ServiceSettings(zenoh_mode="client", zenoh_connect=["tcp/zenoh:7447"]))
    zenoh_config(ServiceSettings(zenoh_mode="peer", zenoh_listen=["tcp/[::1]:0"]))
    zenoh_config(
        ServiceSettings(zenoh_mode="peer", zenoh_listen=["tcp/0.0.0.0:0"], zenoh_insecure=True)
    )


def test_with_tls_every_endpoint_must_be_tls(pki_dir):
    settings = {"zenoh_tls_dir": pki_dir, "zenoh_tls_identity": "pinn"}
    with pytest.raises(ValueError, match=r"zenoh_connect: 'tcp/127.0.0.1:7447' is not a tls/"):
        zenoh_config(ServiceSettings(**settings))
    with pytest.raises(ValueError, match=r"zenoh_listen: .*PINNBOT_ZENOH_TLS_DIR"):
        zenoh_config(
            ServiceSettings(
                zenoh_mode="peer",
                zenoh_connect=["tls/127.0.0.1:7447"],
                zenoh_listen=["tcp/127.0.0.1:0"],
                **settings,
            )
        )
    assert (
        endpoint_problems(["tls/0.0.0.0:7447"], ["tls/robot-host:7447"], tls=True, insecure=False)
        == []
    )


def test_with_tls_a_session_needs_an_identity_and_its_files(tmp_path, pki_dir):
    with pytest.raises(ValueError, match="zenoh_tls_identity: unset"):
        zenoh_config(ServiceSettings(zenoh_tls_dir=pki_dir, zenoh_connect=["tls/127.0.0.1:1"]))
    broken = tmp_path / "pki"
    shutil.copytree(pki_dir, broken)
    (broken / "orchestrator.key").unlink()
    with pytest.raises(ValueError, match=r"zenoh_tls_dir: .*/orchestrator\.key: no such file"):
        zenoh_config(
            ServiceSettings(
                zenoh_tls_dir=broken,
                zenoh_tls_identity="orchestrator",
                zenoh_connect=["tls/127.0.0.1:1"],
            )
        )


def test_the_tls_settings_are_zenohs_1x_keys(pki_dir):
    conf = zenoh_config(
        ServiceSettings(
            zenoh_mode="peer",
            zenoh_connect=["tls/127.0.0.1:7447"],
            zenoh_listen=["tls/127.0.0.1:0"],
            zenoh_tls_dir=pki_dir,
            zenoh_tls_identity="sim_robot",
        )
    )
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["root_ca_certificate"] == str(pki_dir / "ca.pem")
    assert tls["listen_certificate"] == tls["connect_certificate"] == str(pki_dir / "sim_robot.pem")
    assert tls["listen_private_key"] == tls["connect_private_key"] == str(pki_dir / "sim_robot.key")
    assert tls["enable_mtls"] is True
    # A peer is dialled by other peers directly: it checks what they send itself.
    assert json.loads(conf.get_json("access_control/enabled")) is True
    client = zenoh_config(
        ServiceSettings(
            zenoh_connect=["tls/127.0.0.1:7447"], zenoh_tls_dir=pki_dir, zenoh_tls_identity="pinn"
        )
    )
    assert json.loads(client.get_json("access_control/enabled")) is False


def test_the_empty_setting_means_no_tls(monkeypatch):
    monkeypatch.setenv("PINNBOT_ZENOH_TLS_DIR", "")
    assert ServiceSettings().zenoh_tls_dir is None


def test_a_service_takes_its_kind_as_identity(monkeypatch, pki_dir):
    from services.common.runtime import load_settings
    from services.orchestrator.config import OrchestratorSettings

    monkeypatch.setenv("PINNBOT_ZENOH_TLS_DIR", str(pki_dir))
    monkeypatch.setenv("PINNBOT_ZENOH_CONNECT", "tls/127.0.0.1:7447")
    assert load_settings(OrchestratorSettings, "orchestrator").zenoh_tls_identity == "orchestrator"
    monkeypatch.setenv("PINNBOT_ZENOH_TLS_IDENTITY", "observer")
    assert load_settings(OrchestratorSettings, "orchestrator").zenoh_tls_identity == "observer"


def _run(module: str, env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), **env},
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


@pytest.mark.e2e
def test_a_service_with_a_missing_key_fails_at_start_naming_the_file(tmp_path, pki_dir):
    broken = tmp_path / "pki"
    shutil.copytree(pki_dir, broken)
    (broken / "orchestrator.key").unlink()
    result = _run(
        "services.orchestrator",
        {
            "PINNBOT_ZENOH_TLS_DIR": str(broken),
            "PINNBOT_ZENOH_CONNECT": f"tls/127.0.0.1:{free_port()}",
        },
    )
    assert result.returncode == 2, result.stderr
    assert f"{broken}/orchestrator.key: no such file" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.e2e
def test_a_router_asked_to_listen_beyond_loopback_without_tls_refuses(tmp_path):
    result = _run("services.stack", {}, "--router-only", "--listen", f"tcp/0.0.0.0:{free_port()}")
    assert result.returncode == 2
    assert "PINNBOT_ZENOH_TLS_DIR" in result.stderr and "PINNBOT_ZENOH_INSECURE" in result.stderr


def test_router_configs_with_and_without_tls(pki_dir):
    with pytest.raises(ValueError, match="PINNBOT_ZENOH_TLS_DIR"):
        router_config(["tcp/0.0.0.0:7447"], None)
    # The two-host files listen on 0.0.0.0: refused unless the network is trusted ...
    robot_host = ROOT / "deploy" / "zenoh" / "robot-host.json5"
    with pytest.raises(ValueError, match=r"'tcp/0.0.0.0:7447' listens beyond loopback"):
        router_config(None, None, robot_host)
    router_config(None, None, robot_host, insecure=True)
    # ... and with TLS every endpoint, the file's too, must be tls/.
    with pytest.raises(ValueError, match="is not a tls/ endpoint"):
        router_config(None, None, robot_host, tls_dir=pki_dir)
    conf = router_config(["tls/0.0.0.0:7447"], None, robot_host, tls_dir=pki_dir)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
    assert json.loads(conf.get_json("transport/link/tls/listen_certificate")).endswith("router.pem")
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"


# ---------------------------------------------------------------- real sessions on TLS


def _settings(tls_dir: Path, identity: str, endpoint: str, **kw) -> ServiceSettings:
    return ServiceSettings(
        zenoh_mode=kw.pop("mode", "client"),
        zenoh_connect=kw.pop("connect", [endpoint]),
        zenoh_tls_dir=tls_dir,
        zenoh_tls_identity=identity,
        **kw,
    )


@pytest.fixture
def tls_router(pki_dir):
    """The router identity on tls/127.0.0.1:<free port> with the access rules, in this process."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with zenoh.open(router_config([endpoint], None, tls_dir=pki_dir)):
        yield endpoint


@pytest.fixture
def as_identity(pki_dir, tls_router):
    opened: list[zenoh.Session] = []

    def open_as(identity: str, tls_dir: Path = pki_dir) -> zenoh.Session:
        session = open_session(_settings(tls_dir, identity, tls_router))
        opened.append(session)
        return session

    yield open_as
    for session in reversed(opened):
        session.close()


class Received:
    def __init__(self, session: zenoh.Session, key: str, liveliness: bool = False) -> None:
        self.payloads: list[bytes] = []
        if liveliness:
            # With the tokens already there too: one declared before this subscription reaches
            # the router would otherwise never be heard of.
            self._sub = session.liveliness().declare_subscriber(key, self._on, history=True)
        else:
            self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        self.payloads.append(bytes(sample.payload.to_bytes()) or str(sample.key_expr).encode())


def _puts_race(denied, allowed, key: str, got: Received) -> None:
    """`denied` and `allowed` put on `key` turn about until `allowed`'s arrive, then 0.3 s more:
    `denied`'s had every chance to arrive (an allowed put takes milliseconds here)."""
    name = {denied: b"denied", allowed: b"allowed"}

    def both() -> list[bytes]:
        denied.put(key, name[denied])
        allowed.put(key, name[allowed])
        return got.payloads

    wait_until(both, what=f"an allowed put on {key}")
    deadline = time.monotonic() + 0.3
    while time.monotonic() < deadline:
        denied.put(key, name[denied])
        time.sleep(0.01)
    time.sleep(0.1)


@pytest.mark.transport
def test_two_sessions_on_tls_exchange_a_put(pki_dir):
    # A peer that listens and one that dials it, each presenting its own certificate.
    endpoint = f"tls/127.0.0.1:{free_port()}"
    sim = _settings(
        pki_dir, "sim_robot", endpoint, mode="peer", connect=[], zenoh_listen=[endpoint]
    )
    orch = _settings(
        pki_dir, "orchestrator", endpoint, mode="peer", zenoh_listen=["tls/127.0.0.1:0"]
    )
    with open_session(sim) as listener, open_session(orch) as dialler:
        got = Received(listener, keys.joint_targets("arm0"))
        wait_until(
            lambda: (
                dialler.put(keys.joint_targets("arm0"), b'{"from": "orchestrator"}') or got.payloads
            ),
            timeout=10,
            what="the put over TLS",
        )
        assert got.payloads[0] == b'{"from": "orchestrator"}'


@pytest.mark.transport
def test_the_observer_reads_joint_states_but_its_joint_targets_are_dropped(as_identity):
    sim, orch, observer = (
        as_identity("sim_robot"),
        as_identity("orchestrator"),
        as_identity("observer"),
    )
    targets = Received(sim, keys.joint_targets("arm0"))
    states = Received(observer, keys.joint_states("arm0"))
    wait_until(
        lambda: sim.put(keys.joint_states("arm0"), b"state") or states.payloads,
        what="the observer hearing joint states",
    )
    _puts_race(observer, orch, keys.joint_targets("arm0"), targets)
    assert set(targets.payloads) == {b"allowed"}


@pytest.mark.transport
def test_the_observer_may_ask_for_the_scene_but_not_change_it(as_identity):
    sim, observer, gateway = (
        as_identity("sim_robot"),
        as_identity("observer"),
        as_identity("gateway"),
    )
    asked: list[str] = []

    def answer(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(query.key_expr, b"ok")

    queryables = [sim.declare_queryable(keys.scene("arm0", v), answer) for v in ("state", "place")]

    def replies(session, key):
        return [r.ok.payload.to_bytes() for r in session.get(key, timeout=1.0) if r.ok]

    wait_until(lambda: replies(observer, keys.scene("arm0", "state")), what="a scene state")
    assert replies(observer, keys.scene("arm0", "place")) == []
    assert replies(gateway, keys.scene("arm0", "place")) == [b"ok"]
    assert keys.scene("arm0", "place") in asked
    assert asked.count(keys.scene("arm0", "place")) == 1  # the observer's never reached it
    for q in queryables:
        q.undeclare()


@pytest.mark.transport
def test_only_a_service_may_declare_its_liveliness_token(as_identity):
    gateway, observer, pinn = as_identity("gateway"), as_identity("observer"), as_identity("pinn")
    tokens = Received(gateway, keys.alive(), liveliness=True)
    fake = observer.liveliness().declare_token(keys.alive("sim_robot", "0"))
    other = pinn.liveliness().declare_token(keys.alive("sim_robot", "1"))  # not its own kind
    own = pinn.liveliness().declare_token(keys.alive("pinn", "0"))
    wait_until(lambda: tokens.payloads, what="pinn's token")
    time.sleep(0.3)
    assert set(tokens.payloads) == {keys.alive("pinn", "0").encode()}
    for token in (fake, other, own):
        token.undeclare()


@pytest.mark.transport
def test_a_certificate_of_this_ca_with_an_unknown_name_may_do_nothing(
    tmp_path, pki_dir, as_identity
):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    make_pki(tls_dir, identities=["intruder"])  # the same CA: the link comes up
    sim, orch = as_identity("sim_robot"), as_identity("orchestrator")
    intruder = as_identity("intruder", tls_dir)
    targets = Received(sim, keys.joint_targets("arm0"))
    _puts_race(intruder, orch, keys.joint_targets("arm0"), targets)
    assert set(targets.payloads) == {b"allowed"}


def _refused(conf: zenoh.Config) -> bool:
    """True if a client with `conf` cannot open its session within 2 s."""
    conf.insert_json5("connect/timeout_ms", "2000")
    conf.insert_json5("connect/exit_on_failure", "true")
    try:
        zenoh.open(conf).close()
    except zenoh.ZError:
        return True
    return False


def _client(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


@pytest.mark.transport
def test_links_without_a_certificate_of_the_ca_are_refused(tmp_path, pki_dir, tls_router):
    # The control: the same client with the observer's certificate gets in.
    assert not _refused(zenoh_config(_settings(pki_dir, "observer", tls_router)))
    # A certificate of another CA: the router refuses it (the client trusts the router's CA) ...
    other = tmp_path / "other"
    make_pki(other, identities=["orchestrator"])
    conf = _client(tls_router)
    for key, path in (
        ("root_ca_certificate", pki_dir / "ca.pem"),
        ("connect_certificate", other / "orchestrator.pem"),
        ("connect_private_key", other / "orchestrator.key"),
    ):
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(path)))
    assert _refused(conf)
    # ... and a client of that CA alone refuses the router.
    assert _refused(zenoh_config(_settings(other, "orchestrator", tls_router)))
    # The router's CA trusted, but no certificate of its own.
    conf = _client(tls_router)
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(pki_dir / "ca.pem")))
    assert _refused(conf)
    # Plain TCP to the TLS port.
    assert _refused(_client(tls_router.replace("tls/", "tcp/")))


@pytest.mark.transport
def test_a_peer_checks_what_other_peers_send_it_directly(pki_dir):
    # No router: the observer dials sim_robot's listener itself, so only sim_robot's own access
    # rules stand between its put and the arm.
    endpoint = f"tls/127.0.0.1:{free_port()}"

    def peer(identity, **kw):
        kw.setdefault("zenoh_listen", ["tls/127.0.0.1:0"])
        return open_session(_settings(pki_dir, identity, endpoint, mode="peer", **kw))

    with (
        peer("sim_robot", connect=[], zenoh_listen=[endpoint]) as sim,
        peer("observer") as observer,
        peer("orchestrator") as orch,
    ):
        targets = Received(sim, keys.joint_targets("arm0"))
        _puts_race(observer, orch, keys.joint_targets("arm0"), targets)
        assert set(targets.payloads) == {b"allowed"}
