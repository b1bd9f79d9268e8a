"""`python -m services.stack.pki DIR` (`make pki TLS_DIR=DIR`): the bus's CA and one identity each.

    DIR/ca.pem, DIR/ca.key             the CA every link is checked against (mutual TLS)
    DIR/<identity>.pem, .key           router, sim_robot, perception, orchestrator, pinn,
                                       gateway, ros2_bridge, observer (services.common.access)

Each certificate's common name is its identity: the access rules (`services.common.access`) go
by it. The router's names are `localhost`, `127.0.0.1` and each `--router-name` (the names the
other host dials); the services' are the two loopback ones too, since in the embedded stack they
are peers that dial each other on 127.0.0.1 and check the name. The observer, which never
listens, has none. `--name IDENTITY=NAME` adds a name to any identity's certificate.
Keys are P-256 (ECDSA), written 0600 in a folder 0700; certificates 0644.

`--compose` is the folder of the Compose deployment (`deploy/compose.sh up` runs it): the names
the containers dial (`COMPOSE_NAMES`: the router as `zenoh` and, across two hosts, `robot-host`;
each service peer by its compose service name, which it listens on) and the two routers'
configurations `zenohd.json5` and `zenohd-compute.json5` (`router_configs`: mutual TLS with the
files at `CONTAINER_TLS_DIR`, the access rules; written anew each run, they hold no secret).

Re-running keeps every file that is still good (a matching pair, signed by the CA, in date, the
names asked for) and makes the rest anew; a new CA makes every identity anew. `--rotate` makes
everything anew. Certificates expired or expiring within `--warn-days` are listed at the end
(`services.common.tls.expiring`); the exit code is 1 if any has expired.

Made with the `openssl` command (3.0 or later), so that the project needs no crypto package;
read back with Python's `ssl` (`services.common.tls`).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import re
import secrets
import shutil
import ssl
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from services.common.access import IDENTITIES, OBSERVER, ROUTER
from services.common.tls import (
    EXPIRY_WARNING_DAYS,
    Certificate,
    TlsFileError,
    check_identity,
    expiring,
    read_ca,
)

DEFAULT_DAYS = 365
CA_DAYS = 3650
"""The CA outlives the identities it signs; renewing them (`--rotate`) then keeps nothing else
to do but restarting the processes."""
CA_NAME = "pinnbot bus CA"
LOOPBACK_NAMES = ("localhost", "127.0.0.1")
IDENTITY = re.compile(r"[a-z][a-z0-9_]{0,62}")
"""An identity's name, as `ServiceSettings.zenoh_tls_identity` takes it (a file name, a CN)."""

CONTAINER_TLS_DIR = "/run/secrets/pinnbot-tls"
"""Where the compose files mount the folder's files in each container (`PINNBOT_ZENOH_TLS_DIR`)."""
COMPOSE_NAMES: dict[str, tuple[str, ...]] = {
    ROUTER: ("zenoh", "robot-host"),
    "sim_robot": ("sim_robot", "sim_robot_arm1"),
    "perception": ("perception", "perception_arm1"),
    "pinn": ("pinn", "pinn_1"),
    "orchestrator": ("orchestrator",),
    "gateway": ("gateway",),
}
"""The names the containers dial, per identity (`--compose`): the router by its compose service
`zenoh` (and by `robot-host` from the compute host: deploy/compose.compute-host.yml), each service
by its compose service name, which its peer listens on (`tls/<name>:0`, so that the others dial
that name and check it): docker-compose.yml's and the deploy/compose.*.example.yml ones. Another
robot's or replica's name: `--name sim_robot=sim_robot_arm2`."""
ROUTER_LISTEN = "tls/0.0.0.0:7447"
ROBOT_HOST_ROUTER = "tls/robot-host:7447"

_REQ_CONFIG = """\
[req]
distinguished_name = dn
prompt = no
[dn]
[ca]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
[leaf]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth, clientAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
"""
"""The extensions, independent of the machine's openssl.cnf (`[leaf]` last: an identity's names
are appended to it). Both usages on every identity: each dials (client), and listens or may
(server); the in-memory check (`services.common.tls`) verifies it as a server."""


class PkiError(RuntimeError):
    """openssl missing or failing; the message says which command and why."""


@dataclass(frozen=True)
class Outcome:
    identity: str
    made: bool
    reason: str
    """Why it was made ("rotate", "new", the problem with the old file) or "kept"."""


def names_for(
    identity: str, router_names: Sequence[str] = (), extra: Sequence[str] = ()
) -> tuple[str, ...]:
    """The subjectAltNames of an identity's certificate (`extra`: `--name` and `--compose`'s)."""
    if identity == OBSERVER:
        base: tuple[str, ...] = ()
    elif identity == ROUTER:
        base = (*LOOPBACK_NAMES, *router_names)
    else:
        base = LOOPBACK_NAMES
    return tuple(dict.fromkeys([*base, *extra]))


def parse_names(
    specs: Sequence[str], identities: Sequence[str] = IDENTITIES
) -> dict[str, list[str]]:
    """`--name IDENTITY=NAME` (repeatable) → identity → its extra names."""
    names: dict[str, list[str]] = {}
    for spec in specs:
        identity, sep, name = spec.partition("=")
        identity = identity.strip()
        if not sep or identity not in identities:
            raise ValueError(
                f"--name: IDENTITY=NAME with IDENTITY one of {', '.join(identities)}, got {spec!r}"
            )
        names.setdefault(identity, []).append(_check_name(name, "--name"))
    return names


def router_configs(
    container_dir: str = CONTAINER_TLS_DIR, listen: str = ROUTER_LISTEN
) -> dict[str, dict]:
    """The Zenoh configurations of the compose routers, file name → config: `zenohd.json5` (one
    host, or the robot host's) and `zenohd-compute.json5` (the compute host's, linked to
    `robot-host`). Mutual TLS as the `router` identity with the files at `container_dir`, and
    the access rules (`services.common.access.acl_config`): what `services.common.bus.insert_tls`
    gives the Python router, for `zenohd -c` (the eclipse/zenoh image) as well."""
    from services.common.access import acl_config

    tls = {
        "root_ca_certificate": f"{container_dir}/ca.pem",
        "listen_certificate": f"{container_dir}/{ROUTER}.pem",
        "listen_private_key": f"{container_dir}/{ROUTER}.key",
        "connect_certificate": f"{container_dir}/{ROUTER}.pem",
        "connect_private_key": f"{container_dir}/{ROUTER}.key",
        "enable_mtls": True,
    }
    one = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {
            "multicast": {"enabled": False},
            "gossip": {"enabled": True, "multihop": False},
        },
        "transport": {"link": {"tls": tls}},
        "access_control": acl_config(),
    }
    compute = {
        **one,
        # Routers retry for ever and do not exit while the robot host's is unreachable.
        "connect": {"endpoints": [ROBOT_HOST_ROUTER], "timeout_ms": -1, "exit_on_failure": False},
    }
    return {"zenohd.json5": one, "zenohd-compute.json5": compute}


def write_router_configs(tls_dir: Path) -> list[Path]:
    """`router_configs` into `tls_dir` (0644: no secret in them), each replaced whole."""
    import json

    written = []
    for name, config in router_configs().items():
        path = Path(tls_dir) / name
        tmp = path.with_name(f".{name}.tmp")
        tmp.write_text(
            "// Made by `python -m services.stack.pki DIR --compose`: the compose router's Zenoh\n"
            "// configuration (mutual TLS, the access rules of services/common/access.py).\n"
            "// Made anew at every run: edit the code, not this file.\n"
            + json.dumps(config, indent=2)
            + "\n"
        )
        _install(tmp, path, 0o644)
        written.append(path)
    return written


def _san(names: Sequence[str]) -> str:
    parts = []
    for name in names:
        try:
            parts.append(f"IP:{ipaddress.ip_address(name)}")
        except ValueError:
            parts.append(f"DNS:{name}")
    return ", ".join(parts)


def _check_name(name: str, option: str = "--router-name") -> str:
    name = name.strip()
    if not name or any(c in name for c in " ,/\\\n\t=") or len(name) > 253:
        raise ValueError(f"{option}: not a host name or address: {name!r}")
    return name


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise PkiError("the openssl command is not installed (apt-get install openssl)")
    result = subprocess.run(
        [exe, *args], cwd=cwd, capture_output=True, text=True, timeout=60, check=False
    )
    if result.returncode != 0:
        raise PkiError(f"openssl {args[0]} failed ({result.returncode}): {result.stderr.strip()}")


def _new_key(path: Path, work: Path) -> None:
    _openssl(
        "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path),
        cwd=work,
    )  # fmt: skip


def _serial() -> str:
    # Random and positive (RFC 5280: at most 20 octets): no serial file to keep beside the CA.
    return f"0x{secrets.randbits(127) | 1 << 126:x}"


def _install(tmp: Path, final: Path, mode: int) -> None:
    os.chmod(tmp, mode)
    os.replace(tmp, final)


def _make_ca(tls_dir: Path, work: Path, days: int) -> None:
    config = work / "req.cnf"
    key, cert = work / "ca.key", work / "ca.pem"
    _new_key(key, work)
    _openssl(
        "req", "-new", "-x509", "-config", str(config), "-extensions", "ca",
        "-key", str(key), "-subj", f"/CN={CA_NAME}", "-days", str(days),
        "-set_serial", _serial(), "-out", str(cert),
        cwd=work,
    )  # fmt: skip
    # The key first: a crash between the two leaves a pair the next run sees does not match.
    _install(key, tls_dir / "ca.key", 0o600)
    _install(cert, tls_dir / "ca.pem", 0o644)


def _make_identity(
    tls_dir: Path, work: Path, identity: str, names: Sequence[str], days: int
) -> None:
    config = work / f"{identity}.cnf"
    config.write_text(_REQ_CONFIG + (f"subjectAltName = {_san(names)}\n" if names else ""))
    key, csr, cert = work / f"{identity}.key", work / f"{identity}.csr", work / f"{identity}.pem"
    _new_key(key, work)
    _openssl(
        "req", "-new", "-config", str(config), "-key", str(key), "-subj", f"/CN={identity}",
        "-out", str(csr),
        cwd=work,
    )  # fmt: skip
    _openssl(
        "x509", "-req", "-in", str(csr), "-CA", str(tls_dir / "ca.pem"),
        "-CAkey", str(tls_dir / "ca.key"), "-set_serial", _serial(), "-days", str(days),
        "-extfile", str(config), "-extensions", "leaf", "-out", str(cert),
        cwd=work,
    )  # fmt: skip
    _install(key, tls_dir / f"{identity}.key", 0o600)
    _install(cert, tls_dir / f"{identity}.pem", 0o644)


def _ca_problem(tls_dir: Path) -> str | None:
    """Why the CA cannot be kept, or None."""
    key = tls_dir / "ca.key"
    try:
        ca = read_ca(tls_dir)
    except TlsFileError as exc:
        return str(exc)
    if not key.is_file():
        return f"{key}: no such file"
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER).load_cert_chain(ca.path, key)
    except ssl.SSLError as exc:
        # What it would sign would not verify against ca.pem.
        return f"{key}: not the key of {ca.path.name} ({exc.reason or exc})"
    if ca.not_after <= datetime.now(UTC):
        return f"{ca.path}: expired"
    return None


def _identity_problem(tls_dir: Path, identity: str, names: Sequence[str]) -> str | None:
    try:
        cert = check_identity(tls_dir, identity)
    except TlsFileError as exc:
        return str(exc)
    missing = [n for n in names if n not in cert.names]
    if missing:
        return f"{cert.path}: lacks the names {', '.join(missing)}"
    return None


def make_pki(
    tls_dir: Path,
    *,
    rotate: bool = False,
    days: int = DEFAULT_DAYS,
    router_names: Sequence[str] = (),
    identities: Sequence[str] = IDENTITIES,
    names: Mapping[str, Sequence[str]] | None = None,
) -> list[Outcome]:
    """Make what is missing or no good in `tls_dir` (everything with `rotate`); what was done.
    `names`: identity → extra names of its certificate (`--name`, `COMPOSE_NAMES`)."""
    if days < 1:
        raise ValueError(f"--days: at least 1, got {days}")
    router_names = [_check_name(n) for n in router_names]
    extra = {i: [_check_name(n, "--name") for n in ns] for i, ns in (names or {}).items()}
    for identity in identities:
        if not IDENTITY.fullmatch(identity):
            raise ValueError(f"identity: lower-case letters, digits and _ only, got {identity!r}")
    tls_dir = Path(tls_dir)
    tls_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(tls_dir, 0o700)  # the keys' folder: nobody else lists or reads it
    outcomes: list[Outcome] = []
    old_umask = os.umask(0o077)  # what openssl writes is private from its first byte
    try:
        with tempfile.TemporaryDirectory(prefix=".pki-", dir=tls_dir) as tmp:
            work = Path(tmp)
            (work / "req.cnf").write_text(_REQ_CONFIG)
            ca_reason = "rotate" if rotate else _ca_problem(tls_dir)
            if ca_reason is not None:
                _make_ca(tls_dir, work, max(CA_DAYS, days))
            outcomes.append(Outcome("ca", ca_reason is not None, ca_reason or "kept"))
            for identity in identities:
                sans = names_for(identity, router_names, extra.get(identity, ()))
                reason = (
                    "rotate"
                    if rotate
                    else "new CA"
                    if ca_reason is not None
                    else _identity_problem(tls_dir, identity, sans)
                )
                if reason is not None:
                    _make_identity(tls_dir, work, identity, sans, days)
                outcomes.append(Outcome(identity, reason is not None, reason or "kept"))
    finally:
        os.umask(old_umask)
    return outcomes


def certificates(tls_dir: Path, identities: Sequence[str] = IDENTITIES) -> list[Certificate]:
    """The CA's and each identity's certificate (TlsFileError naming a bad file)."""
    return [read_ca(tls_dir), *(check_identity(tls_dir, i) for i in identities)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", type=Path, help="the folder of the CA, keys and certificates")
    parser.add_argument("--rotate", action="store_true", help="make every key and certificate anew")
    parser.add_argument(
        "--days", type=int, default=DEFAULT_DAYS, help=f"validity (default {DEFAULT_DAYS})"
    )
    parser.add_argument(
        "--router-name",
        action="append",
        default=[],
        metavar="NAME",
        help="another name or address of the router's certificate (repeatable)",
    )
    parser.add_argument(
        "--name",
        action="append",
        default=[],
        metavar="IDENTITY=NAME",
        help="another name or address of an identity's certificate (repeatable)",
    )
    parser.add_argument(
        "--compose",
        action="store_true",
        help="the Compose deployment's folder: the names the containers dial (COMPOSE_NAMES) "
        "and the routers' zenohd.json5, zenohd-compute.json5",
    )
    parser.add_argument(
        "--warn-days",
        type=float,
        default=EXPIRY_WARNING_DAYS,
        help=f"list certificates expiring within this (default {EXPIRY_WARNING_DAYS:g})",
    )
    args = parser.parse_args(argv)
    try:
        names = parse_names(args.name)
        if args.compose:
            for identity, compose_names in COMPOSE_NAMES.items():
                names[identity] = [*compose_names, *names.get(identity, [])]
        outcomes = make_pki(
            args.dir,
            rotate=args.rotate,
            days=args.days,
            router_names=args.router_name,
            names=names,
        )
        certs = certificates(args.dir)
        configs = write_router_configs(args.dir) if args.compose else []
    except (ValueError, PkiError) as exc:
        print(f"pki: {exc}", file=sys.stderr)
        return 1
    for o in outcomes:
        print(
            f"{o.identity:<13} {'made' if o.made else 'kept'}{'' if not o.made else ': ' + o.reason}"
        )
    soon = expiring(certs, datetime.now(UTC), args.warn_days)
    for e in soon:
        print(f"warning: {e.describe()}", file=sys.stderr)
    print(f"{args.dir}: ca.pem and {len(IDENTITIES)} identities ({', '.join(IDENTITIES)})")
    for path in configs:
        print(f"{path}: the compose router's configuration")
    return 1 if any(e.expired for e in soon) else 0


if __name__ == "__main__":
    sys.exit(main())
