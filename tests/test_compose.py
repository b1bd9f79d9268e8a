"""docker-compose.yml and the Dockerfile, checked without a Docker engine.

The file must parse; every service must run a module that exists (`python -m services.X`); every
environment variable it sets must be a settings field of that service (env prefix + field name,
or a validation alias such as the shared `PINNBOT_ZENOH_*`) and must actually set that field;
ports stay on loopback; the gateway needs a token; health checks gate `depends_on`. The liveliness
health check is run for real against a Zenoh router on loopback.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import re
import shlex
import subprocess
import sys

import pytest
import yaml
from pydantic import AliasChoices, AliasPath
from pydantic_settings import BaseSettings

from services.common.settings import ServiceSettings
from tests.conftest import ROOT, free_port

COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
SERVICES = ("pinn", "sim_robot", "perception", "orchestrator", "gateway")
TOKEN = "test-token-not-a-secret"

_VAR = re.compile(
    r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}|\$([A-Za-z_][A-Za-z0-9_]*)"
)


class MissingVariable(Exception):
    pass


def interpolate(value: object, env: dict[str, str]) -> object:
    """Compose's variable substitution: `${X}`, `${X:-default}`, `${X-default}`, `${X:?error}`, `$$`."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def substitute(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name = m.group(1) or m.group(4)
        op, arg = m.group(2), m.group(3) or ""
        present = name in env and (env[name] != "" or op not in (":-", ":?"))
        if op in (":-", "-"):
            return env[name] if present else arg
        if op in (":?", "?"):
            if not present:
                raise MissingVariable(f"{name}: {arg}")
            return env[name]
        return env.get(name, "")

    return _VAR.sub(substitute, value)


def raw_compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def compose() -> dict:
    return interpolate(raw_compose(), {"PINNBOT_API_TOKEN": TOKEN})


def python_module(command: list[str]) -> str:
    assert command[:2] == ["python", "-m"], f"command {command} is not `python -m <module>`"
    return command[2]


def settings_class(module: str) -> type[ServiceSettings]:
    """The one `ServiceSettings` subclass defined in `<module>.config`."""
    config = importlib.import_module(f"{module}.config")
    classes = [
        c
        for _, c in inspect.getmembers(config, inspect.isclass)
        if issubclass(c, ServiceSettings)
        and c is not ServiceSettings
        and c.__module__ == config.__name__
    ]
    assert len(classes) == 1, f"{module}.config should define one settings class, has {classes}"
    return classes[0]


def env_names(cls: type[BaseSettings]) -> dict[str, str]:
    """Upper-cased environment variable name → field name, as pydantic-settings reads them."""
    prefix = cls.model_config.get("env_prefix", "")
    names: dict[str, str] = {}
    for field_name, info in cls.model_fields.items():
        alias = info.validation_alias
        if alias is None:
            candidates = [info.alias] if info.alias else [prefix + field_name]
        elif isinstance(alias, str):
            candidates = [alias]
        elif isinstance(alias, AliasChoices):
            candidates = [c for c in alias.choices if isinstance(c, str)]
        elif isinstance(alias, AliasPath):
            candidates = []
        else:
            candidates = []
        for candidate in candidates:
            names[candidate.upper()] = field_name
    return names


def service_env(compose: dict, name: str) -> dict[str, str]:
    env = compose["services"][name].get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: str(v) for k, v in env.items()}


@pytest.fixture
def clean_env(monkeypatch):
    for key in list(os.environ):
        if key.startswith("PINNBOT_"):
            monkeypatch.delenv(key)
    return monkeypatch


# ---------------------------------------------------------------- the file


def test_compose_names_the_router_and_the_four_services(compose):
    assert set(compose["services"]) == {"zenoh", *SERVICES}
    assert compose["services"]["zenoh"]["image"].startswith("eclipse/zenoh:")


def test_the_zenoh_image_matches_the_pinned_python_binding(compose):
    pins = dict(
        line.split("==", 1)
        for line in (ROOT / "requirements.txt").read_text().splitlines()
        if "==" in line and not line.startswith("#")
    )
    assert compose["services"]["zenoh"]["image"] == f"eclipse/zenoh:{pins['eclipse-zenoh'].strip()}"


@pytest.mark.parametrize("name", SERVICES)
def test_each_service_runs_an_importable_module_from_the_one_image(compose, name):
    service = compose["services"][name]
    module = python_module(service["command"])
    assert module == f"services.{name}"
    assert importlib.util.find_spec(module) is not None, f"{module} does not exist"
    assert importlib.util.find_spec(f"{module}.__main__") is not None, (
        f"`python -m {module}` has no __main__"
    )
    assert service["build"] == "." and service["image"] == "pinnbot:latest"


@pytest.mark.parametrize("name", SERVICES)
def test_env_names_are_fields_of_the_services_settings(compose, name):
    cls = settings_class(f"services.{name}")
    known = env_names(cls)
    env = service_env(compose, name)
    unknown = sorted(k for k in env if k.upper() not in known)
    assert not unknown, (
        f"{name}: {unknown} are not settings of {cls.__name__} (known: {sorted(known)})"
    )
    for shared in ("PINNBOT_ZENOH_MODE", "PINNBOT_ZENOH_CONNECT"):
        assert shared in env, f"{name} must set {shared} (no multicast in containers)"
    assert env["PINNBOT_ZENOH_CONNECT"] == "tls/zenoh:7447"


@pytest.mark.parametrize("name", SERVICES)
def test_each_env_value_sets_its_field(compose, name, clean_env):
    cls = settings_class(f"services.{name}")
    known = env_names(cls)
    env = service_env(compose, name)
    # All of them together (a gateway on 0.0.0.0 validates only beside its token) ...
    for key, raw in env.items():
        clean_env.setenv(key, raw)
    from_env = cls()
    assert from_env.zenoh_tls_dir is not None and not from_env.zenoh_insecure, name
    # ... and each one set its own field: what the field holds is what the raw value gives.
    for key, raw in env.items():
        field_name = known[key.upper()]
        assert getattr(from_env, field_name) == getattr(cls(**{field_name: raw}), field_name), (
            f"{name}: {key}={raw!r} did not set {field_name}"
        )


# ---------------------------------------------------------------- exposure


def test_nothing_is_published_beyond_loopback(compose):
    published = {}
    for name, service in compose["services"].items():
        for port in service.get("ports", []):
            assert isinstance(port, str) and port.startswith("127.0.0.1:"), (
                f"{name} publishes {port!r} beyond localhost"
            )
            published[name] = published.get(name, []) + [port]
    assert "127.0.0.1:8080:8080" in published["gateway"]
    assert "orchestrator" not in published, "the loop has no HTTP port"
    assert all(
        not p.endswith(":8000") or p == "127.0.0.1:8000:8000" for p in published.get("zenoh", [])
    )


def test_the_gateway_listens_on_all_interfaces_only_with_a_token(compose):
    env = service_env(compose, "gateway")
    assert env["PINNBOT_GATEWAY_HTTP_HOST"] == "0.0.0.0"
    assert env["PINNBOT_API_TOKEN"] == TOKEN
    with pytest.raises(MissingVariable, match="PINNBOT_API_TOKEN"):
        interpolate(raw_compose(), {})
    with pytest.raises(MissingVariable, match="PINNBOT_API_TOKEN"):
        interpolate(raw_compose(), {"PINNBOT_API_TOKEN": ""})


def test_the_registry_and_job_store_live_on_a_volume(compose):
    assert "pinnbot-data" in compose["volumes"]
    for name in ("pinn", "gateway"):
        env = service_env(compose, name)
        mounts = compose["services"][name]["volumes"]
        assert f"pinnbot-data:{env['PINNBOT_DATA_DIR']}" in mounts


# ---------------------------------------------------------------- health and start order


def test_every_container_has_a_health_check_and_waits_for_healthy_dependencies(compose):
    for name, service in compose["services"].items():
        assert service.get("healthcheck", {}).get("test"), f"{name} has no health check"
        for dependency, condition in (service.get("depends_on") or {}).items():
            assert condition == {"condition": "service_healthy"}, (
                f"{name} → {dependency}: {condition}"
            )
    for name in SERVICES:
        assert "zenoh" in compose["services"][name]["depends_on"]
    assert set(compose["services"]["gateway"]["depends_on"]) == {
        "zenoh",
        "pinn",
        "sim_robot",
        "perception",
        "orchestrator",
    }


def test_a_crashed_container_is_restarted(compose):
    for name, service in compose["services"].items():
        assert service.get("restart") == "unless-stopped", (
            f"{name}: restart {service.get('restart')!r}"
        )


def _health_code(compose: dict, name: str) -> str:
    test = compose["services"][name]["healthcheck"]["test"]
    # At nice 19: the check yields to the service in their container's CPU group.
    assert test[:6] == ["CMD", "nice", "-n", "19", "python", "-c"], test
    return test[6]


def test_the_services_are_peers_that_reach_each_other_directly(compose):
    # As in the embedded stack: each listens in its own container, the router tells the others;
    # on its service name, which the others dial and find in its certificate (`pki --compose`).
    from services.stack.pki import COMPOSE_NAMES

    for name in SERVICES:
        env = service_env(compose, name)
        assert env["PINNBOT_ZENOH_MODE"] == "peer", name
        assert env["PINNBOT_ZENOH_CONNECT"] == "tls/zenoh:7447"
        assert env["PINNBOT_ZENOH_LISTEN"] == f"tls/{name}:0"
        assert name in COMPOSE_NAMES[name]
    assert "zenoh" in COMPOSE_NAMES["router"]


@pytest.mark.parametrize("name", ("pinn", "sim_robot", "perception", "orchestrator"))
def test_liveliness_checks_ask_as_clients_not_as_peers(compose, name):
    # The service's env makes a session a listening peer; the check's must not join the mesh, and
    # presents the read-only observer's certificate (a service's own may not ask for tokens).
    assert (
        "ServiceSettings(zenoh_mode='client', zenoh_listen=[], zenoh_tls_identity='observer')"
        in _health_code(compose, name)
    )


# ---------------------------------------------------------------- mutual TLS by default

TLS_MOUNT = "/run/secrets/pinnbot-tls"


def _mounted(compose: dict, name: str) -> dict[str, str]:
    """target file name → secret, of a service's certificate secrets."""
    secrets = compose["services"][name].get("secrets") or []
    return {s["target"].rsplit("/", 1)[1]: s["source"] for s in secrets}


def test_no_service_is_on_plain_tcp_by_default(compose):
    for name, service in compose["services"].items():
        env = service.get("environment") or {}
        assert "PINNBOT_ZENOH_INSECURE" not in env, name
        for key in ("PINNBOT_ZENOH_CONNECT", "PINNBOT_ZENOH_LISTEN"):
            assert not str(env.get(key, "tls/")).startswith("tcp/"), (name, key)
    assert "PINNBOT_ZENOH_INSECURE" not in raw_compose()["x-bus-env"]


@pytest.mark.parametrize("name", SERVICES)
def test_each_service_gets_the_ca_and_its_own_identity_and_no_other_key(compose, name):
    mounted = _mounted(compose, name)
    assert all(
        s["target"].startswith(TLS_MOUNT + "/") for s in compose["services"][name]["secrets"]
    )
    own = {"ca.pem": "tls_ca", f"{name}.pem": f"tls_{name}_pem", f"{name}.key": f"tls_{name}_key"}
    # The liveliness checks present the observer's (reads only); the gateway's is HTTP.
    if name != "gateway":
        own |= {"observer.pem": "tls_observer_pem", "observer.key": "tls_observer_key"}
    assert mounted == own
    assert service_env(compose, name)["PINNBOT_ZENOH_TLS_DIR"] == TLS_MOUNT


def test_the_router_gets_its_identity_and_the_configuration_pki_writes(compose):
    router = compose["services"]["zenoh"]
    assert _mounted(compose, "zenoh") == {
        "ca.pem": "tls_ca",
        "router.pem": "tls_router_pem",
        "router.key": "tls_router_key",
    }
    assert router["configs"] == [{"source": "zenohd", "target": "/etc/zenoh/pinnbot.json5"}]
    assert compose["configs"]["zenohd"]["file"] == "./out/pki/zenohd.json5"
    assert router["command"][:2] == ["-c", "/etc/zenoh/pinnbot.json5"]
    # Every secret is a file of the one folder (PINNBOT_TLS_DIR, default ./out/pki), none the CA's key.
    files = {name: s["file"] for name, s in compose["secrets"].items()}
    assert all(f.startswith("./out/pki/") for f in files.values()), files
    assert "./out/pki/ca.key" not in files.values()
    moved = interpolate(raw_compose(), {"PINNBOT_API_TOKEN": TOKEN, "PINNBOT_TLS_DIR": "/srv/pki"})
    assert moved["secrets"]["tls_pinn_key"]["file"] == "/srv/pki/pinn.key"


def test_the_router_configuration_is_mutual_tls_with_the_access_rules(tmp_path):
    """What `pki --compose` writes for zenohd (and the offline Python router) loads in Zenoh as
    the router identity on tls/0.0.0.0:7447 at the mount, with the rules of the access table."""
    import json

    import zenoh

    from services.common.access import acl_config
    from services.stack.pki import write_router_configs

    written = {p.name: p for p in write_router_configs(tmp_path)}
    assert set(written) == {"zenohd.json5", "zenohd-compute.json5"}
    for name, path in written.items():
        conf = zenoh.Config.from_file(str(path))
        assert json.loads(conf.get_json("mode")) == "router"
        assert json.loads(conf.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True
        assert tls["root_ca_certificate"] == f"{TLS_MOUNT}/ca.pem"
        assert tls["listen_private_key"] == tls["connect_private_key"] == f"{TLS_MOUNT}/router.key"
        assert json.loads(conf.get_json("access_control")) == json.loads(
            zenoh.Config.from_json5(json.dumps({"access_control": acl_config()})).get_json(
                "access_control"
            )
        )
        connect = json.loads(conf.get_json("connect/endpoints"))
        assert connect == (["tls/robot-host:7447"] if name == "zenohd-compute.json5" else [])


def test_the_gateway_container_weighs_as_its_nice(compose):
    # nice 5 has the kernel weight 335 of nice 0's 1024; a nice ranks only within the container.
    assert compose["services"]["gateway"]["cpu_shares"] == 335
    assert all(
        "cpu_shares" not in compose["services"][name] for name in SERVICES if name != "gateway"
    )


@pytest.mark.parametrize("name", ("pinn", "sim_robot", "perception", "orchestrator"))
def test_liveliness_checks_ask_for_their_own_service(compose, name):
    code = _health_code(compose, name)
    compile(code, f"{name}-healthcheck", "exec")
    assert f"keys.alive('{name}')" in code


@pytest.mark.transport
def test_the_liveliness_check_passes_only_while_the_token_is_there(
    compose, router_endpoint, session
):
    from services.common import keys

    code = _health_code(compose, "pinn")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PINNBOT_")}
    # The container's env (a listening peer): the check makes its own session a client.
    env.update(
        PYTHONPATH=str(ROOT),
        PINNBOT_ZENOH_MODE="peer",
        PINNBOT_ZENOH_LISTEN="tcp/127.0.0.1:0",
        PINNBOT_ZENOH_CONNECT=router_endpoint,
    )

    def check() -> int:
        return subprocess.run(
            [sys.executable, "-c", code],
            env=env,
            cwd=ROOT,
            timeout=30,
            capture_output=True,
            check=False,
        ).returncode

    assert check() == 1
    token = session.liveliness().declare_token(keys.alive("pinn", "0"))
    try:
        assert check() == 0
    finally:
        token.undeclare()


# ---------------------------------------------------------------- the image


def test_the_dockerfile_builds_the_services_from_requirements():
    lines = [
        line.strip()
        for line in DOCKERFILE.read_text().splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    # The standard base by default; the offline build passes its Debian image as BASE_IMAGE.
    assert lines[0] == "ARG BASE_IMAGE=python:3.11-slim"
    # Two stages on that base: the venv is installed and slimmed in `build` (with binutils), the
    # image gets the venv alone from it.
    assert [line for line in lines if line.startswith("FROM ")] == [
        "FROM ${BASE_IMAGE} AS build",
        "FROM ${BASE_IMAGE}",
    ]
    final = lines[lines.index("FROM ${BASE_IMAGE}") :]
    assert [line for line in final if "--from=" in line] == [
        "COPY --from=build /opt/venv /opt/venv"
    ]
    assert not [line for line in final if "apt-get" in line or "binutils" in line]
    text = " ".join(lines)
    assert re.search(r"sed '/\^# test tools/,\$d' requirements\.txt > /tmp/requirements\.txt", text)
    assert re.search(r"pip install[^;]*-r /tmp/requirements\.txt", text)
    copied = [shlex.split(line)[1:-1] for line in lines if line.startswith("COPY ")]
    assert ["services"] in copied and ["requirements.txt"] in copied
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignored and "out" in ignored


def test_the_image_gets_the_cpu_torch_by_default_and_checks_it():
    text = DOCKERFILE.read_text()
    assert 'ARG PIP_INDEX_ARGS="--extra-index-url https://download.pytorch.org/whl/cpu"' in text
    assert "torch.version.cuda" in text  # the build fails on a CUDA torch


def test_the_build_certificates_are_mounted_never_copied_nor_committed():
    text = DOCKERFILE.read_text()
    assert "--mount=type=bind,source=deploy/ca-certificates" in text
    assert not re.search(r"^\s*(COPY|ADD)\s.*ca-certificates", text, re.MULTILINE)
    assert "deploy/ca-certificates/*.crt" in (ROOT / ".gitignore").read_text().split()
    tracked = subprocess.run(
        ["git", "ls-files", "deploy/ca-certificates"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert not [f for f in tracked if f.endswith(".crt")]


def test_the_published_host_ports_come_from_the_environment():
    env = {
        "PINNBOT_API_TOKEN": TOKEN,
        "PINNBOT_HOST_GATEWAY_PORT": "18080",
        "PINNBOT_HOST_ROUTER_PORT": "17447",
        "PINNBOT_HOST_REST_PORT": "18000",
    }
    services = interpolate(raw_compose(), env)["services"]
    assert services["gateway"]["ports"] == ["127.0.0.1:18080:8080"]
    assert services["zenoh"]["ports"] == ["127.0.0.1:17447:7447", "127.0.0.1:18000:8000"]


# ---------------------------------------------------------------- the offline override

OFFLINE = ROOT / "docker-compose.offline.yml"


class _ComposeLoader(yaml.SafeLoader):
    """YAML with compose's merge tags (`!override`, `!reset`)."""


_ComposeLoader.add_constructor("!override", lambda loader, node: loader.construct_sequence(node))
_ComposeLoader.add_constructor("!reset", lambda loader, node: None)


@pytest.fixture(scope="module")
def offline() -> dict:
    return interpolate(yaml.load(OFFLINE.read_text(), Loader=_ComposeLoader), {})


def test_the_offline_router_runs_the_python_router_from_the_project_image(offline):
    router = offline["services"]["zenoh"]
    assert router["image"] == "pinnbot:latest" and router["pull_policy"] == "never"
    command = router["command"]
    assert python_module(command) == "services.stack" and "--router-only" in command
    # zenohd's configuration (mounted by the base file), as the router identity on mutual TLS.
    assert command[command.index("--config") + 1] == "/etc/zenoh/pinnbot.json5"
    assert router["environment"] == {"PINNBOT_ZENOH_TLS_DIR": TLS_MOUNT}
    assert router["ports"] == ["127.0.0.1:7447:7447"]  # no REST plugin in the Python router
    assert set(offline["services"]) <= {"zenoh", *SERVICES}
    assert all(s.get("pull_policy") == "never" for s in offline["services"].values())
    assert "wget" not in " ".join(router["healthcheck"]["test"])


@pytest.mark.transport
def test_the_offline_router_check_passes_only_while_a_router_listens(offline, pki_dir):
    import zenoh

    from services.stack.launcher import router_config

    code = offline["services"]["zenoh"]["healthcheck"]["test"][3]
    assert "/127.0.0.1:7447" in code
    env = {k: v for k, v in os.environ.items() if not k.startswith("PINNBOT_")}

    def check(port: int, tls_dir: object = pki_dir) -> int:
        return subprocess.run(
            [sys.executable, "-c", code.replace("/127.0.0.1:7447", f"/127.0.0.1:{port}")],
            env={**env, "PYTHONPATH": str(ROOT), "PINNBOT_ZENOH_TLS_DIR": str(tls_dir)},
            cwd=ROOT,
            timeout=30,
            capture_output=True,
            check=False,
        ).returncode

    port = free_port()
    with zenoh.open(router_config([f"tls/127.0.0.1:{port}"], None, tls_dir=pki_dir)):
        assert check(port) == 0
        assert check(port, "") == 1  # plain TCP to a TLS router: refused
    assert check(free_port()) == 1


def test_the_plain_tcp_opt_out_puts_the_bus_back_on_tcp_without_certificates():
    """deploy/compose.plain-tcp.yml: every service on tcp/ with PINNBOT_ZENOH_INSECURE and no TLS
    folder, no secret mounted; the offline router's twin listens on tcp/0.0.0.0:7447."""
    plain = yaml.load(
        (ROOT / "deploy" / "compose.plain-tcp.yml").read_text(), Loader=_ComposeLoader
    )
    for name in SERVICES:
        env = plain["services"][name]["environment"]
        assert env["PINNBOT_ZENOH_TLS_DIR"] == "" and env["PINNBOT_ZENOH_INSECURE"] == "true"
        assert env["PINNBOT_ZENOH_CONNECT"] == "tcp/zenoh:7447"
        assert plain["services"][name]["secrets"] is None  # !reset
        settings = ServiceSettings(
            **{k.removeprefix("PINNBOT_").lower(): v for k, v in env.items()}
        )
        assert settings.zenoh_tls_dir is None and settings.zenoh_insecure
    assert "--listen=tcp/0.0.0.0:7447" in plain["services"]["zenoh"]["command"]
    offline_plain = yaml.safe_load((ROOT / "deploy" / "compose.plain-tcp.offline.yml").read_text())
    router = offline_plain["services"]["zenoh"]
    assert router["command"][-2:] == ["--listen", "tcp/0.0.0.0:7447"]
    assert router["environment"]["PINNBOT_ZENOH_INSECURE"] == "true"


@pytest.mark.parametrize("plain", ["", "1"])
def test_compose_sh_adds_the_opt_out_only_when_asked(plain):
    env = {**os.environ, "PINNBOT_BUS_PLAIN_TCP": plain}
    env.pop("PINNBOT_HOST_SIDE", None)
    args = subprocess.run(
        ["deploy/compose.sh", "files"], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=60, check=True,
    ).stdout.split()  # fmt: skip
    assert ("deploy/compose.plain-tcp.yml" in args) is (plain == "1")
    if plain and "docker-compose.offline.yml" in args:
        # Before the offline override (whose build secret it must not reset), its twin after.
        assert args.index("deploy/compose.plain-tcp.yml") < args.index("docker-compose.offline.yml")
        assert args[-1] == "deploy/compose.plain-tcp.offline.yml"


def test_compose_sh_hands_the_keys_to_the_images_user():
    """The keys are 0600; deploy/compose.sh gives those the containers read to the image's uid."""
    script = (ROOT / "deploy" / "compose.sh").read_text()
    uid = re.search(r"useradd [^\n]*--uid (\d+) pinnbot", DOCKERFILE.read_text()).group(1)
    assert f"CONTAINER_UID=${{PINNBOT_CONTAINER_UID:-{uid}}}" in script
    keys_line = re.search(r'CONTAINER_KEYS="([^"]+)"', script).group(1).split()
    mounted = {
        s["source"].removeprefix("tls_").removesuffix("_key")
        for service in raw_compose()["services"].values()
        for s in service.get("secrets") or []
        if s["source"].endswith("_key")
    }
    assert set(keys_line) == mounted and "ca" not in keys_line
    assert "services.stack.pki" in script and "--compose" in script


# ---------------------------------------------------------------- the docs say the same


def _readme() -> str:
    """The hand-written configuration and gateway pages (the README keeps only the main routes)."""
    return "".join(
        (ROOT / "docs" / page).read_text() for page in ("configuration.md", "gateway.md")
    )


@pytest.mark.parametrize(
    "module", ["services.common.settings", *(f"services.{name}.config" for name in SERVICES)]
)
def test_the_readme_configuration_table_lists_every_setting(module):
    readme = _readme()
    cls = (
        ServiceSettings
        if module == "services.common.settings"
        else settings_class(module.rsplit(".", 1)[0])
    )
    missing = sorted(
        env for env in env_names(cls) if env.startswith("PINNBOT_") and f"`{env}`" not in readme
    )
    assert not missing, f"docs/configuration.md lacks {missing}"
    rows = [line for line in readme.splitlines() if line.startswith("| `PINNBOT_")]
    for env, field_name in env_names(cls).items():
        default = cls.model_fields[field_name].get_default(call_default_factory=True)
        row = next((r for r in rows if r.startswith(f"| `{env}` |")), None)
        if row is None or isinstance(default, bool) or not isinstance(default, (int, float, str)):
            continue  # lists, paths, secrets: written for people, checked by presence above
        cell = row.split("|")[3].strip().strip("`")
        assert cell == (f"{default:g}" if isinstance(default, float) else str(default)), (
            f"{env}: docs default {cell!r}, code {default!r}"
        )


def test_the_readme_lists_every_gateway_route():
    routes = importlib.import_module("services.gateway.api.routes")
    readme = _readme()
    listed = 0
    for info in __import__("pkgutil").iter_modules(routes.__path__):
        module = importlib.import_module(f"{routes.__name__}.{info.name}")
        router = getattr(module, "router", None)
        for route in getattr(router, "routes", []):
            for method in sorted(getattr(route, "methods", ()) - {"HEAD", "OPTIONS"}):
                assert f"`{method} {route.path}`" in readme, (
                    f"docs/gateway.md lacks the route {method} {route.path}"
                )
                listed += 1
    assert listed >= 15
