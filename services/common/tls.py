"""The files of a bus identity (`services.stack.pki` makes them) and when their certificates expire.

A TLS folder holds `ca.pem` (the CA every link is checked against) and, per identity, its
certificate `<identity>.pem` (common name: the identity) and key `<identity>.key`. Zenoh reads
the files itself when the session opens, but a bad one only shows there as a link that never
comes up (a client retries for ever); `check_identity` reads them first, so that a missing,
unreadable or wrong file stops the process at start with a message naming it.

The check is Python's own `ssl` (no subprocess, no extra package): the certificate and key load
into a server context (a key that is not the certificate's fails there), and a TLS handshake in
memory against a client that trusts only `ca.pem` verifies the chain and the dates, as a peer
would. `expiring` is the pure part: which certificates are expired or expire within N days.
"""

from __future__ import annotations

import ssl
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

CA_FILE = "ca.pem"
EXPIRY_WARNING_DAYS = 14.0
"""An expiry this close is reported (`expiring`): time to run `make pki ... --rotate`."""


class TlsFileError(ValueError):
    """A file of the TLS folder is missing, unreadable or wrong; the message names it."""

    def __init__(self, path: Path, problem: str) -> None:
        self.path = path
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True)
class TlsFiles:
    ca: Path
    certificate: Path
    key: Path


@dataclass(frozen=True)
class Certificate:
    """What the project reads of a certificate: whose it is, for which names, until when."""

    path: Path
    common_name: str
    not_after: datetime
    """UTC."""
    names: tuple[str, ...] = ()
    """subjectAltNames (DNS names and IP addresses), as a peer checks them when dialling."""


@dataclass(frozen=True)
class Expiry:
    certificate: Certificate
    days_left: float
    """Negative once expired."""

    @property
    def expired(self) -> bool:
        return self.days_left <= 0

    def describe(self) -> str:
        c = self.certificate
        when = c.not_after.strftime("%Y-%m-%d %H:%M UTC")
        if self.expired:
            return f"{c.path} ({c.common_name}) expired on {when}"
        return f"{c.path} ({c.common_name}) expires in {self.days_left:.1f} days ({when})"


def identity_files(tls_dir: Path, identity: str) -> TlsFiles:
    tls_dir = Path(tls_dir)
    return TlsFiles(tls_dir / CA_FILE, tls_dir / f"{identity}.pem", tls_dir / f"{identity}.key")


def expiring(
    certificates: Iterable[Certificate],
    now: datetime,
    within_days: float = EXPIRY_WARNING_DAYS,
) -> list[Expiry]:
    """The certificates expired at `now` or expiring within `within_days`, soonest first."""
    if within_days < 0:
        raise ValueError(f"within_days: at least 0, got {within_days}")
    if now.tzinfo is None:
        raise ValueError("now: a timezone-aware time (UTC), got a naive one")
    found = []
    for c in certificates:
        days_left = (c.not_after - now).total_seconds() / 86400.0
        if days_left <= within_days:
            found.append(Expiry(c, days_left))
    return sorted(found, key=lambda e: e.days_left)


def _readable(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise TlsFileError(path, f"no such file ({what})") from None
    except OSError as exc:
        raise TlsFileError(path, f"cannot be read ({what}): {exc.strerror or exc}") from None


def _decoded(path: Path, cert: dict) -> Certificate:
    subject = dict(pair for rdn in cert.get("subject", ()) for pair in rdn)
    not_after = datetime.fromtimestamp(ssl.cert_time_to_seconds(cert["notAfter"]), UTC)
    names = tuple(value for kind, value in cert.get("subjectAltName", ()))
    return Certificate(path, subject.get("commonName", ""), not_after, names)


def read_ca(tls_dir: Path) -> Certificate:
    """`ca.pem`, decoded; TlsFileError naming it if it is missing or not a CA certificate."""
    path = Path(tls_dir) / CA_FILE
    pem = _readable(path, "the CA certificate")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        context.load_verify_locations(cadata=pem.decode("ascii", errors="replace"))
    except (ssl.SSLError, ValueError) as exc:
        raise TlsFileError(path, f"not a PEM certificate ({exc})") from None
    cas = context.get_ca_certs()
    if not cas:
        raise TlsFileError(path, "holds no CA certificate (basicConstraints CA:TRUE)")
    return _decoded(path, cas[0])


def check_identity(tls_dir: Path, identity: str) -> Certificate:
    """The identity's certificate once its files are there, readable, a matching pair, signed
    by `ca.pem`, in date and issued to `identity`; TlsFileError naming the file otherwise."""
    files = identity_files(tls_dir, identity)
    ca = read_ca(tls_dir)
    if ca.not_after <= datetime.now(UTC):
        raise TlsFileError(files.ca, f"expired on {ca.not_after:%Y-%m-%d %H:%M} UTC")
    cert_pem = _readable(files.certificate, f"the certificate of {identity}")
    key_pem = _readable(files.key, f"the private key of {identity}")
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_verify_locations(
            cadata=cert_pem.decode("ascii", errors="replace")
        )
    except (ssl.SSLError, ValueError) as exc:
        raise TlsFileError(files.certificate, f"not a PEM certificate ({exc})") from None
    if b"PRIVATE KEY-----" not in key_pem:
        raise TlsFileError(files.key, "not a PEM private key")
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        server.load_cert_chain(files.certificate, files.key)
    except ssl.SSLError as exc:
        if "mismatch" in str(exc.reason or exc).lower():
            raise TlsFileError(files.key, f"is not the key of {files.certificate.name}") from None
        raise TlsFileError(files.key, f"not a usable private key ({exc})") from None
    client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    client.check_hostname = False  # names are the dialler's business; here: chain and dates
    client.load_verify_locations(cafile=files.ca)
    try:
        cert = _handshake(client, server)
    except ssl.SSLCertVerificationError as exc:
        raise TlsFileError(
            files.certificate, f"does not verify against {files.ca.name}: {exc.verify_message}"
        ) from None
    except ssl.SSLError as exc:
        raise TlsFileError(files.certificate, f"TLS handshake with it failed: {exc}") from None
    decoded = _decoded(files.certificate, cert)
    if decoded.common_name != identity:
        raise TlsFileError(
            files.certificate,
            f"is issued to {decoded.common_name!r}, not {identity!r} (the access rules go by it)",
        )
    return decoded


def _handshake(client_context: ssl.SSLContext, server_context: ssl.SSLContext) -> dict:
    """A TLS handshake over memory buffers; the server's certificate as the client decoded it."""
    c_in, c_out, s_in, s_out = (ssl.MemoryBIO() for _ in range(4))
    client = client_context.wrap_bio(c_in, c_out, server_side=False)
    server = server_context.wrap_bio(s_in, s_out, server_side=True)
    done = {"client": False, "server": False}
    for _ in range(20):  # TLS 1.3 takes two round trips; more is a stuck handshake
        for name, side in (("client", client), ("server", server)):
            if not done[name]:
                try:
                    side.do_handshake()
                    done[name] = True
                except ssl.SSLWantReadError:
                    pass
        s_in.write(c_out.read())
        c_in.write(s_out.read())
        if all(done.values()):
            cert = client.getpeercert()
            if cert is None:  # verified, so the server did send one
                raise ssl.SSLError("the in-memory handshake gave no certificate")
            return cert
    raise ssl.SSLError("the in-memory handshake did not complete")


def folder_warnings(
    tls_dir: Path, now: datetime, within_days: float = EXPIRY_WARNING_DAYS
) -> list[str]:
    """What a service reports of a TLS folder (`/readyz`'s `degraded`, the log): each identity's
    certificate there (and the CA's) that is unusable, expired or expiring within `within_days`,
    soonest first. A folder shared by the stack (the embedded one, compose) holds every
    identity's; one copied to a host holds that host's only, and only those are checked."""
    tls_dir = Path(tls_dir)
    problems: list[str] = []
    certificates: list[Certificate] = []
    try:
        certificates.append(read_ca(tls_dir))
    except TlsFileError as exc:
        return [f"tls: {exc}"]
    for pem in sorted(tls_dir.glob("*.pem")):
        if pem.name == CA_FILE:
            continue
        try:
            certificates.append(check_identity(tls_dir, pem.stem))
        except TlsFileError as exc:  # an expired one fails its check: named as it is
            problems.append(f"tls: {exc}")
    for soon in expiring(certificates, now, within_days):
        c = soon.certificate
        when = (
            f"expired {-soon.days_left:.1f} days ago"
            if soon.days_left < 0
            else f"expires in {soon.days_left:.1f} days ({c.not_after:%Y-%m-%d})"
        )
        problems.append(f"tls: {c.path.name} ({c.common_name}) {when}: make pki --rotate")
    return problems
