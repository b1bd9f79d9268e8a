"""One way to open a Zenoh session, from `ServiceSettings`.

Clients connect with `connect/timeout_ms: -1`, so a service may start before the router and
reconnects by itself when the router restarts. Multicast scouting stays off unless asked for.

With `zenoh_tls_dir` (`PINNBOT_ZENOH_TLS_DIR`, a folder of `make pki`) every link is mutual TLS:
every endpoint must be `tls/...`, the session presents its identity's certificate when it dials
and when it is dialled, asks for the other side's (`enable_mtls`), and trusts only the folder's
CA; a router or peer also applies the access rules of `services.common.access` to what the
others send it. Without it, listening beyond loopback is refused unless `zenoh_insecure` says
the network is trusted (`endpoint_problems`).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import zenoh

from services.common.access import acl_config
from services.common.settings import ServiceSettings
from services.common.tls import TlsFileError, check_identity, identity_files

log = logging.getLogger(__name__)

TLS_SCHEMES = ("tls",)
LOCAL_SCHEMES = ("unixsock-stream", "unixpipe")
"""Endpoints that never leave the machine, whatever their address says."""


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(`tcp`, `127.0.0.1`) of `tcp/127.0.0.1:7447?meta#config`; ValueError if it has no `/`."""
    scheme, sep, rest = endpoint.partition("/")
    if not sep or not scheme:
        raise ValueError(f"not a Zenoh endpoint (protocol/address): {endpoint!r}")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if address.startswith("["):  # [::1]:7447
        host = address[1 : address.find("]")] if "]" in address else address
    else:
        host = address.rsplit(":", 1)[0]
    return scheme.lower(), host


def is_loopback_endpoint(endpoint: str) -> bool:
    scheme, host = endpoint_host(endpoint)
    if scheme in LOCAL_SCHEMES:
        return True
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may be any interface's


def endpoint_problems(
    listen: Sequence[str], connect: Sequence[str], *, tls: bool, insecure: bool
) -> list[str]:
    """What is wrong with these endpoints for a session with or without TLS (empty: nothing).

    With TLS, a plain endpoint would be a way round the certificates: every one must be `tls/`.
    Without, a listener beyond loopback would let anyone who reaches the port drive the arm:
    refused unless `insecure` (`PINNBOT_ZENOH_INSECURE`) says only pinnbot reaches that network.
    """
    problems = []
    for setting, endpoints in (("zenoh_listen", listen), ("zenoh_connect", connect)):
        for endpoint in endpoints:
            try:
                scheme, _ = endpoint_host(endpoint)
            except ValueError as exc:
                problems.append(f"{setting}: {exc}")
                continue
            if tls and scheme not in TLS_SCHEMES:
                problems.append(
                    f"{setting}: {endpoint!r} is not a tls/ endpoint; with PINNBOT_ZENOH_TLS_DIR "
                    "set every listen and connect endpoint is tls/<host>:<port>"
                )
            elif (
                not tls
                and setting == "zenoh_listen"
                and scheme not in TLS_SCHEMES
                and not insecure
                and not is_loopback_endpoint(endpoint)
            ):
                problems.append(
                    f"{setting}: {endpoint!r} listens beyond loopback without TLS: set "
                    "PINNBOT_ZENOH_TLS_DIR (a folder of `make pki`), listen on 127.0.0.1, or set "
                    "PINNBOT_ZENOH_INSECURE=true on a network only pinnbot reaches"
                )
    return problems


def configured_endpoints(conf: zenoh.Config, key: str, mode: str) -> list[str]:
    """`listen/endpoints` or `connect/endpoints` of `conf` as `mode` uses them: Zenoh's own
    defaults are per mode (`{router: [...], peer: [...]}`)."""
    raw = json.loads(conf.get_json(key) or "[]")
    if isinstance(raw, dict):
        raw = raw.get(mode, [])
    return [str(e) for e in raw or []]


def listen_endpoints(settings: ServiceSettings) -> list[str]:
    """Where a session of `settings` listens: `zenoh_listen`, else Zenoh's default for its mode,
    which for a peer or router is every interface (`tcp/[::]:0`, `tcp/[::]:7447`)."""
    if settings.zenoh_listen:
        return list(settings.zenoh_listen)
    return configured_endpoints(zenoh.Config(), "listen/endpoints", settings.zenoh_mode)


def tls_identity(settings: ServiceSettings) -> str:
    if settings.zenoh_tls_identity is None:
        raise ValueError(
            "zenoh_tls_identity: unset, and PINNBOT_ZENOH_TLS_DIR needs to know whose certificate "
            "to present (services set it to their kind in load_settings; set "
            "PINNBOT_ZENOH_TLS_IDENTITY otherwise)"
        )
    return settings.zenoh_tls_identity


def bus_problems(settings: ServiceSettings) -> list[str]:
    """Why a session of `settings` must not open (empty: it may), each naming the setting or
    file: the endpoints (`endpoint_problems`), and with TLS the identity's files."""
    tls = settings.zenoh_tls_dir is not None
    connect = settings.zenoh_connect if settings.zenoh_mode != "router" else []
    problems = endpoint_problems(
        listen_endpoints(settings), connect, tls=tls, insecure=settings.zenoh_insecure
    )
    if settings.zenoh_tls_dir is not None:
        try:
            check_identity(settings.zenoh_tls_dir, tls_identity(settings))
        except (TlsFileError, ValueError) as exc:
            if isinstance(exc, TlsFileError):
                problems.append(
                    f"zenoh_tls_dir: {exc} (`python -m services.stack.pki "
                    f"{settings.zenoh_tls_dir}` makes or renews the folder's files)"
                )
            else:
                problems.append(str(exc))
    return problems


def insert_tls(conf: zenoh.Config, settings: ServiceSettings) -> None:
    """The TLS link settings (Zenoh 1.x `transport/link/tls/*`) and, for a router or a peer, the
    access rules: the same certificate for both sides of a link, the CA for the other's."""
    if settings.zenoh_tls_dir is None:
        raise ValueError("PINNBOT_ZENOH_TLS_DIR: not set, so there is no TLS to configure")
    files = identity_files(settings.zenoh_tls_dir, tls_identity(settings))
    for key, value in (
        ("root_ca_certificate", str(files.ca.resolve())),
        ("listen_certificate", str(files.certificate.resolve())),
        ("listen_private_key", str(files.key.resolve())),
        ("connect_certificate", str(files.certificate.resolve())),
        ("connect_private_key", str(files.key.resolve())),
        # The listener asks for the dialler's certificate and refuses a link without one.
        ("enable_mtls", True),
    ):
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    if settings.zenoh_mode != "client":
        # A client only talks to its router, which checks what it sends; a peer is dialled by
        # other peers directly, so it checks what they send itself.
        conf.insert_json5("access_control", json.dumps(acl_config()))


def zenoh_config(settings: ServiceSettings) -> zenoh.Config:
    problems = bus_problems(settings)
    if problems:
        raise ValueError("; ".join(problems))
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.zenoh_mode))
    if settings.zenoh_connect and settings.zenoh_mode != "router":
        conf.insert_json5("connect/endpoints", json.dumps(settings.zenoh_connect))
        # Retry forever in the background instead of failing at open.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    if settings.zenoh_listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.zenoh_listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.zenoh_multicast))
    # Of two peers that learn of each other (from the router's gossip, or by multicast), only the
    # one with the greater Zenoh id dials. With Zenoh's default ("always") both dial and their one
    # transport carries two links, and when one side expires the other while a link survives, the
    # redial is merged into the stale transport without the declarations being sent again: the
    # pair stays split for good (eclipse-zenoh/zenoh#2806; seen here as IK queries from the
    # orchestrator timing out after pinn was frozen, until a restart). The router is always
    # dialled. What this does not cover, a process thawed after its peers dropped it, is
    # services/common/stall.py's.
    for scouting in ("gossip", "multicast"):
        conf.insert_json5(
            f"scouting/{scouting}/autoconnect_strategy",
            '{ peer: { to_router: "always", to_peer: "greater-zid" } }',
        )
    if settings.zenoh_tls_dir is not None:
        insert_tls(conf, settings)
    return conf


def open_session(settings: ServiceSettings) -> zenoh.Session:
    """Open a session; use it as a context manager so that it is closed on every exit path."""
    zenoh.try_init_log_from_env()
    log.info(
        "zenoh %s connect=%s listen=%s%s",
        settings.zenoh_mode,
        settings.zenoh_connect,
        settings.zenoh_listen,
        ""
        if settings.zenoh_tls_dir is None
        else f" mutual TLS as {settings.zenoh_tls_identity} ({settings.zenoh_tls_dir})",
    )
    return zenoh.open(zenoh_config(settings))


@contextmanager
def session_unless_stopped(
    settings: ServiceSettings, stop: threading.Event
) -> Iterator[zenoh.Session | None]:
    """The open session, or None when `stop` was set before it opened.

    A client waits in `zenoh.open` until its router answers (`connect/timeout_ms: -1`), which may
    be for ever; SIGTERM must stop the service all the same. So the session opens on a thread of
    its own while this one waits for either; a session that opens after the stop is closed at once.
    """
    opened: list[zenoh.Session] = []
    failed: list[BaseException] = []
    lock = threading.Lock()
    abandoned = False
    done = threading.Event()

    def _open() -> None:
        try:
            session = open_session(settings)
        except BaseException as exc:  # noqa: BLE001 - re-raised on the caller's thread
            failed.append(exc)
            done.set()
            return
        with lock:
            if abandoned:
                session.close()
                return
            opened.append(session)
        done.set()

    threading.Thread(target=_open, name="zenoh-open", daemon=True).start()
    while not done.wait(0.05):
        if stop.is_set():
            with lock:
                abandoned = not opened
            if abandoned:
                log.info("stopped while connecting to %s", settings.zenoh_connect)
                yield None
                return
            break
    if failed:
        raise failed[0]
    with opened[0] as session:
        yield session
