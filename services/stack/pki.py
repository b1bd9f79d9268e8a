"""`python -m services.stack.pki DIR` (`make pki TLS_DIR=DIR`): the bus's CA and one identity each.

    DIR/ca.pem, DIR/ca.key             the CA every link is checked against (mutual TLS)
    DIR/<identity>.pem, .key           router, sim_robot, perception, orchestrator, pinn,
                                       gateway, ros2_bridge, observer (services.common.access)

Each certificate's common name is its identity: the access rules (`services.common.access`) go
by it. The router's names are `localhost`, `127.0.0.1` and each `--router-name` (the names the
other host dials); the services' are the two loopback ones too, since in the embedded stack they
are peers that dial each other on 127.0.0.1 and check the name. The observer, which never
listens, has none. Keys are P-256 (ECDSA), written 0600 in a folder 0700; certificates 0644.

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
from collections.abc import Sequence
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


def names_for(identity: str, router_names: Sequence[str] = ()) -> tuple[str, ...]:
    """The subjectAltNames of an identity's certificate."""
    if identity == OBSERVER:
        return ()
    if identity == ROUTER:
        return tuple(dict.fromkeys([*LOOPBACK_NAMES, *router_names]))
    return LOOPBACK_NAMES


def _san(names: Sequence[str]) -> str:
    parts = []
    for name in names:
        try:
            parts.append(f"IP:{ipaddress.ip_address(name)}")
        except ValueError:
            parts.append(f"DNS:{name}")
    return ", ".join(parts)


def _check_name(name: str) -> str:
    name = name.strip()
    if not name or any(c in name for c in " ,/\\\n\t=") or len(name) > 253:
        raise ValueError(f"--router-name: not a host name or address: {name!r}")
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
) -> list[Outcome]:
    """Make what is missing or no good in `tls_dir` (everything with `rotate`); what was done."""
    if days < 1:
        raise ValueError(f"--days: at least 1, got {days}")
    router_names = [_check_name(n) for n in router_names]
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
                names = names_for(identity, router_names)
                reason = (
                    "rotate"
                    if rotate
                    else "new CA"
                    if ca_reason is not None
                    else _identity_problem(tls_dir, identity, names)
                )
                if reason is not None:
                    _make_identity(tls_dir, work, identity, names, days)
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
        "--warn-days",
        type=float,
        default=EXPIRY_WARNING_DAYS,
        help=f"list certificates expiring within this (default {EXPIRY_WARNING_DAYS:g})",
    )
    args = parser.parse_args(argv)
    try:
        outcomes = make_pki(
            args.dir, rotate=args.rotate, days=args.days, router_names=args.router_name
        )
        certs = certificates(args.dir)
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
    return 1 if any(e.expired for e in soon) else 0


if __name__ == "__main__":
    sys.exit(main())
