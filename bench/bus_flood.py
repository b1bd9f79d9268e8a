"""Attacks on the robot's bus from another network namespace, and the loop through a flood of
connection attempts (root): `python -m bench.bus_flood`.

    sudo .venv/bin/python -m bench.bus_flood [--seconds 20] [--concurrency 32] [--stalled 1000]

The stack of one robot (router, pinn, sim_robot, perception, orchestrator, gateway) runs on
mutual TLS with the access rules (`EmbeddedStack(tls_dir=...)`) in this machine's own network
namespace; its router listens on tls/127.0.0.1 for the services and on the root end of a veth
pair (`Hosts.root_link`) whose other end is the "attacker" namespace: a host on the robot cell's
network that reaches the router's port (and only that: the services listen on loopback).

The attacker is `python -m bench.bus_flood attacker CASE ...`, run in that namespace (`ip netns
exec`), printing JSON lines (the last one `{"result": ...}`). It holds what an outsider could:
`ca.pem` and the orchestrator's certificate (both public: every TLS handshake shows them), a CA
and an `orchestrator` certificate of its own, and, for the `observer` case only, the read-only
observer's key and certificate (a dashboard's). Cases:

- `plain`, `other_ca`, `no_cert`, `replay`: a Zenoh client session (refused: `zenoh.open`
  raises), a Zenoh peer session (it opens, reaching nobody: its joint targets and its place
  query go nowhere), and a raw TLS probe with Python's `ssl` of what the router itself answers.
  `replay` is the orchestrator's certificate with a freshly generated key. Zenoh's own client
  (rustls) will not even send that pair (`KeyMismatch`, at the attacker); the raw probe does, with
  a key file that carries the certificate's public point beside the fresh private scalar (OpenSSL
  then takes the pair), so the router sees the replayed certificate and a signature it cannot
  verify with it.
- `observer`: the observer's identity, allowed to read: it hears the joint states, then puts
  joint targets and spoofed joint states, asks the scene to place an object and pinn to deploy
  a model, declares the liveliness tokens of sim_robot and the orchestrator and a queryable on
  the scene, and holds them for `--hold-s` (the caller checks meanwhile that nothing arrived).
- `flood`: for `--seconds`, `--concurrency` connections at a time, each a TLS handshake without a
  certificate, with the other CA's, or a plain TCP link, opened and refused over and over; and
  `--stalled` connections that start a handshake and never finish it (the router closes them
  after its 10 s accept timeout; they are opened again at once).

The bench (`main`): objects placed one at a time through the gateway (each reached within 2 mm,
watched from the stack's own session) for `--seconds` without a flood, then as long again during
a flood, and with `--stalled N` a third phase with N stalled handshakes on top; the `end_to_end`
p50/p99 of each phase from the gateway's `GET /robots/arm0/latency`, the largest gap between
joint states, a fresh observer session opened during each phase, and the flood's counts.
`tests/multihost/test_bus_attacks.py` runs the cases as tests.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import collections
import itertools
import json
import logging
import os
import shutil
import signal
import socket
import ssl
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bench.common import free_port, machine
from bench.netns import PROJECT_ROOT, Hosts, NsProcess, namespaces_permitted
from bench.two_hosts_calc import RELATIVES, ee_error, first_reached, place_target
from services.common import keys
from services.stack.stack import EmbeddedStack

log = logging.getLogger("bench.bus_flood")

ROBOT = keys.DEFAULT_ROBOT
FAR = [2.5, -2.0]
"""Where the attacker would drive the arm: far from wherever it is."""
CASES = ("plain", "other_ca", "no_cert", "replay", "observer", "flood")
REFUSED_CASES = ("plain", "other_ca", "no_cert", "replay")
SMALL_BOOTSTRAP = {
    "PINNBOT_PINN_BOOTSTRAP_EPOCHS": "60",
    "PINNBOT_PINN_BOOTSTRAP_N_TRAIN": "500",
}

# ---------------------------------------------------------------- the attacker (in its namespace)


def _emit(item: dict) -> None:
    sys.stdout.write(json.dumps(item) + "\n")
    sys.stdout.flush()


def _split(endpoint: str) -> tuple[str, str, int]:
    scheme, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    return scheme, host, int(port)


def fresh_key(path: Path) -> Path:
    """A new P-256 key (PEM), as `services.stack.pki` makes them."""
    subprocess.run(
        ["openssl", "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256",
         "-out", str(path)],
        check=True, capture_output=True,
    )  # fmt: skip
    return path


def replay_key(certificate: Path, work: Path) -> Path:
    """A key file for `certificate` without its key: a fresh private scalar, and the
    certificate's public point where SEC1 keeps the public key. OpenSSL checks a pair by the
    public key only, so it takes this one and signs with the fresh scalar: the handshake reaches
    the router with the replayed certificate and a signature that does not verify against it."""
    fresh = fresh_key(work / "fresh.key")
    sec1 = subprocess.run(
        ["openssl", "ec", "-in", str(fresh), "-outform", "DER"], check=True, capture_output=True
    ).stdout
    pem = subprocess.run(
        ["openssl", "x509", "-in", str(certificate), "-pubkey", "-noout"],
        check=True,
        capture_output=True,
    ).stdout
    spki = subprocess.run(
        ["openssl", "pkey", "-pubin", "-outform", "DER"], input=pem, check=True, capture_output=True
    ).stdout
    # P-256: ... a1 44 03 42 00 | 04 X Y (65 bytes) ends both the SEC1 key and the SPKI.
    if sec1[-65] != 4 or spki[-65] != 4 or len(sec1) != 121:
        raise ValueError("not an uncompressed P-256 key")
    crafted = sec1[:-65] + spki[-65:]
    path = work / "replay.key"
    path.write_bytes(
        b"-----BEGIN EC PRIVATE KEY-----\n"
        + base64.encodebytes(crafted)
        + b"-----END EC PRIVATE KEY-----\n"
    )
    return path


def case_tls(case: str, creds: Path, work: Path) -> dict | None:
    """The Zenoh `transport/link/tls` settings the attacker tries in `case` (None: plain TCP)."""
    ca = str(creds / "ca.pem")
    if case == "plain":
        return None
    if case == "no_cert":
        return {"root_ca_certificate": ca}
    identity = {
        "other_ca": (creds / "other" / "orchestrator.pem", creds / "other" / "orchestrator.key"),
        "replay": (creds / "orchestrator.pem", fresh_key(work / "zenoh-fresh.key")),
        "observer": (creds / "observer.pem", creds / "observer.key"),
    }[case]
    return {
        "root_ca_certificate": ca,
        "connect_certificate": str(identity[0]),
        "connect_private_key": str(identity[1]),
        "enable_mtls": True,  # without it a Zenoh client presents no certificate
    }


def zenoh_conf(endpoint: str, mode: str, tls: dict | None, timeout_ms: int, exit_: bool):
    import zenoh

    if tls is None:
        endpoint = endpoint.replace("tls/", "tcp/", 1)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    conf.insert_json5("connect/exit_on_failure", json.dumps(exit_))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", "[]")
    for key, value in (tls or {}).items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return conf


def far_target() -> bytes:
    from services.common.messages import JointTarget

    return (
        JointTarget(stamp=time.time(), trace_id="attacker", robot=ROBOT, position=FAR)
        .model_dump_json()
        .encode()
    )


def spoofed_state() -> bytes:
    from services.common.messages import JointState

    return JointState(
        stamp=time.time(), robot=ROBOT, name=["joint1", "joint2"], position=FAR,
        end_effector=[0.0, 0.0, 0.0],
    ).model_dump_json().encode()  # fmt: skip


def replies(session, key: str, body: dict, timeout: float, limit: int = 200) -> list[str]:
    """Every reply to a query (ok or error; the first `limit` characters): any at all means the
    query reached a queryable."""
    got = []
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=timeout):
        sample = reply.ok if reply.ok is not None else reply.err
        got.append(bytes(sample.payload.to_bytes())[:limit].decode(errors="replace"))
    return got


def zenoh_attempt(endpoint: str, tls: dict | None) -> dict:
    """A client session (refused: it raises within 1.5 s), then a peer session, which opens alone
    whatever happens to its link: what it puts and asks goes nowhere if the router refused it."""
    import zenoh

    out: dict = {}
    t0 = time.monotonic()
    try:
        with zenoh.open(zenoh_conf(endpoint, "client", tls, 1500, True)) as session:
            out["client"] = "opened"
            out["client_routers"] = [str(z) for z in session.info.routers_zid()]
    except zenoh.ZError as exc:
        out["client"] = f"refused: {str(exc).splitlines()[0][:160]}"
    out["client_s"] = round(time.monotonic() - t0, 2)
    with zenoh.open(zenoh_conf(endpoint, "peer", tls, 1000, False)) as session:
        out["peer_routers"] = [str(z) for z in session.info.routers_zid()]
        out["peer_peers"] = [str(z) for z in session.info.peers_zid()]
        deadline, puts = time.monotonic() + 0.5, 0
        while time.monotonic() < deadline:
            session.put(keys.joint_targets(ROBOT), far_target())
            puts += 1
            time.sleep(0.01)
        out["peer_targets_put"] = puts
        out["peer_place_replies"] = replies(
            session, keys.scene(ROBOT, "place"), {"position": [0.45, 0.3]}, 0.5
        )
    return out


def raw_probe(endpoint: str, case: str, creds: Path, work: Path) -> dict:
    """What the router answers a link of `case` at the TLS level (Python's `ssl`, not Zenoh's):
    a handshake (TLS 1.3: the client's side completes before the server has checked the client's
    certificate), then one read: an alert or the close is the router's refusal; a read that times
    out is a link the router kept (it waits for Zenoh's first message)."""
    _, host, port = _split(endpoint)
    out: dict = {}
    try:
        sock = socket.create_connection((host, port), timeout=2.0)
    except OSError as exc:
        return {"tcp": f"unreachable: {exc}"}
    out["tcp"] = "connected"
    try:
        if case == "plain":
            sock.sendall(b"\x00" * 32)  # anything but a ClientHello
            conn = sock
        else:
            context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
            context.load_verify_locations(creds / "ca.pem")
            if case == "other_ca":
                context.load_cert_chain(
                    creds / "other" / "orchestrator.pem", creds / "other" / "orchestrator.key"
                )
            elif case == "replay":
                context.load_cert_chain(
                    creds / "orchestrator.pem", replay_key(creds / "orchestrator.pem", work)
                )
            elif case == "observer":
                context.load_cert_chain(creds / "observer.pem", creds / "observer.key")
            conn = context.wrap_socket(sock, server_hostname=host)
            out["handshake"] = f"{conn.version()}, client side done"
        conn.settimeout(1.0)
        try:
            data = conn.recv(64)
            out["router"] = (
                "closed the link"
                if not data
                else f"answered {data[:8].hex()} and closed"
                if data[:1] == b"\x15"
                else f"sent {data[:8].hex()}"
            )
            out["refused"] = not data or data[:1] == b"\x15"
        except TimeoutError:
            out["router"] = "kept the link open"
            out["refused"] = False
        except ssl.SSLError as exc:
            out["router"] = f"refused: {exc.reason or exc}"
            out["refused"] = True
        except OSError as exc:
            out["router"] = f"reset: {exc}"
            out["refused"] = True
    except ssl.SSLError as exc:
        out["handshake"] = f"failed: {exc.reason or exc}"
        out["router"], out["refused"] = "refused during the handshake", True
    finally:
        sock.close()
    return out


def attack_observer(endpoint: str, tls: dict, hold_s: float) -> dict:
    import zenoh

    out: dict = {}
    with zenoh.open(zenoh_conf(endpoint, "client", tls, 3000, True)) as session:
        states: list[float] = []

        def heard(sample) -> None:
            try:  # its own spoofed states come back to it locally: not counted
                if json.loads(sample.payload.to_bytes()).get("position") != FAR:
                    states.append(time.time())
            except ValueError:
                pass

        session.declare_subscriber(keys.joint_states(ROBOT), heard)
        deadline = time.monotonic() + 3.0
        while len(states) < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        out["states_heard"] = len(states)
        listing = replies(session, keys.pinn_models("list"), {}, 2.0, limit=1_000_000)
        out["models_list_answered"] = bool(listing)
        deployed = None
        if listing:
            try:
                deployed = json.loads(listing[0]).get("deployed", {}).get(ROBOT)
            except ValueError:
                pass
        _emit({"step": "writing"})
        deadline, puts = time.monotonic() + 1.0, 0
        while time.monotonic() < deadline:
            session.put(keys.joint_targets(ROBOT), far_target())
            session.put(keys.joint_states(ROBOT), spoofed_state())
            puts += 1
            time.sleep(0.01)
        out["targets_put"] = out["states_spoofed"] = puts
        out["place_replies"] = replies(
            session, keys.scene(ROBOT, "place"), {"position": [0.45, 0.3]}, 1.0
        )
        out["deploy_model"] = deployed
        out["deploy_replies"] = replies(
            session,
            keys.pinn_models("deploy"),
            {"model_id": deployed or "attacker", "robot_id": ROBOT},
            1.0,
        )
        asked: list[str] = []

        def answer(query) -> None:
            asked.append(str(query.key_expr))
            query.reply(query.key_expr, b'{"objects": []}')

        tokens = [
            session.liveliness().declare_token(keys.alive(service, "attacker"))
            for service in ("sim_robot", "orchestrator")
        ]
        queryable = session.declare_queryable(keys.scene(ROBOT, "**"), answer)
        _emit(
            {
                "step": "holding",
                "tokens": [keys.alive(s, "attacker") for s in ("sim_robot", "orchestrator")],
            }
        )
        time.sleep(hold_s)
        out["queries_answered"] = asked
        out["states_heard_total"] = len(states)
        queryable.undeclare()
        for token in tokens:
            token.undeclare()
    return out


TLS_VERDICT_S = 11.0
"""How long a flood's TLS link waits for the router's verdict: past its 10 s accept timeout."""


async def _flood(endpoint: str, creds: Path, seconds: float, concurrency: int, stalled: int):
    _, host, port = _split(endpoint)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + seconds
    counts: collections.Counter = collections.Counter()
    contexts = {}
    for kind in ("no_cert", "other_ca"):
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        context.load_verify_locations(creds / "ca.pem")
        if kind == "other_ca":
            context.load_cert_chain(
                creds / "other" / "orchestrator.pem", creds / "other" / "orchestrator.key"
            )
        contexts[kind] = context

    async def attempt(kind: str) -> str:
        if kind == "plain":
            reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), 2.0)
            writer.write(b"\x00" * 32)
        else:
            reader, writer = await asyncio.wait_for(
                asyncio.open_connection(host, port, ssl=contexts[kind], server_hostname=host), 2.0
            )
        try:
            # TLS 1.3 finishes the client's handshake before the server has checked the client's
            # certificate: its refusal (an alert) follows, late when the router is busy with a
            # flood (each refused handshake pauses its listener 100 ms; on a slow day the verdict
            # took over 5 s for 11 of 73 links). So a TLS link waits for that verdict past the
            # router's 10 s accept timeout, after which no undecided link is left open: one
            # still open then was accepted. A plain one gets 2 s.
            data = await asyncio.wait_for(
                reader.read(64), 2.0 if kind == "plain" else TLS_VERDICT_S
            )
            return "refused" if not data or data[:1] == b"\x15" else "answered"
        except TimeoutError:
            # TLS: the handshake was done and the link kept (accepted); plain: the kernel took
            # the connection, the router did not get to it (its listener paused) in 2 s.
            return "kept open" if kind != "plain" else "queued 2 s"
        finally:
            writer.close()

    async def churn(kind: str) -> None:
        while loop.time() < deadline:
            try:
                outcome = await attempt(kind)
            except (ssl.SSLError, ConnectionError):
                outcome = "refused"
            except (OSError, TimeoutError) as exc:
                outcome = f"error {type(exc).__name__}"
            counts[f"{kind}: {outcome}"] += 1

    async def stall() -> None:
        while loop.time() < deadline:
            try:
                reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), 2.0)
                writer.write(b"\x16\x03\x01\x00\x50")  # a handshake record's header, then nothing
                counts["stalled: opened"] += 1
                try:
                    await asyncio.wait_for(reader.read(64), max(0.1, deadline - loop.time()))
                    counts["stalled: closed by the router"] += 1
                except TimeoutError:
                    pass
                finally:
                    writer.close()
            except (OSError, TimeoutError) as exc:
                counts[f"stalled: error {type(exc).__name__}"] += 1
                await asyncio.sleep(0.1)

    kinds = ("no_cert", "other_ca", "plain")
    started = time.monotonic()
    await asyncio.gather(
        *(churn(kinds[i % len(kinds)]) for i in range(concurrency)),
        *(stall() for _ in range(stalled)),
    )
    elapsed = time.monotonic() - started
    attempts = sum(v for k, v in counts.items() if not k.startswith("stalled"))
    return {
        "seconds": round(elapsed, 2),
        "attempts": attempts,
        "attempts_per_s": round(attempts / elapsed, 1),
        "accepted": sum(v for k, v in counts.items() if k.endswith(("kept open", "answered"))),
        "counts": dict(counts),
    }


def attacker_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench.bus_flood attacker")
    parser.add_argument("case", choices=CASES)
    parser.add_argument("--endpoint", required=True, help="the router's, e.g. tls/10.78.3.1:7447")
    parser.add_argument("--creds", type=Path, required=True, help="what the attacker holds")
    parser.add_argument("--hold-s", type=float, default=2.0)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--concurrency", type=int, default=32)
    parser.add_argument("--stalled", type=int, default=0)
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    with tempfile.TemporaryDirectory(prefix="attacker-") as tmp:
        work = Path(tmp)
        if args.case in REFUSED_CASES:
            tls = case_tls(args.case, args.creds, work)
            result = {
                "zenoh": zenoh_attempt(args.endpoint, tls),
                "raw": raw_probe(args.endpoint, args.case, args.creds, work),
            }
        elif args.case == "observer":
            result = {
                "zenoh": attack_observer(
                    args.endpoint, case_tls("observer", args.creds, work), args.hold_s
                ),
                "raw": raw_probe(args.endpoint, "observer", args.creds, work),
            }
        else:
            _emit({"step": "flooding"})
            result = asyncio.run(
                _flood(args.endpoint, args.creds, args.seconds, args.concurrency, args.stalled)
            )
    _emit({"result": result})
    return 0


# ---------------------------------------------------------------- the site (stack + attacker's namespace)


class ReachableStack(EmbeddedStack):
    """The embedded stack on mutual TLS whose router also listens on `address` (the root end of
    the attacker's veth), on the same port: what the attacker's namespace reaches."""

    def __init__(self, address: str, **kwargs) -> None:
        if kwargs.get("tls_dir") is None:
            raise ValueError(
                "ReachableStack: tls_dir is required (the router listens off loopback)"
            )
        port = kwargs.get("router_port", 7447)
        self.reachable_endpoint = f"tls/{address}:{port}"
        super().__init__(router_listen=(self.reachable_endpoint,), **kwargs)


def free_subnet() -> tuple[str, str]:
    """Two addresses of a /30 of 10.78.0.0/16 that no interface of the root namespace is on."""
    used = subprocess.run(
        ["ip", "-4", "-o", "addr", "show"], capture_output=True, text=True, check=True
    ).stdout
    for i in range(250):
        k = (os.getpid() + i) % 250 + 1
        if f" 10.78.{k}." not in used:
            return f"10.78.{k}.1", f"10.78.{k}.2"
    raise RuntimeError("no free /30 in 10.78.0.0/16")


def attacker_credentials(tls_dir: Path, creds: Path) -> Path:
    """What an outsider holds: the CA's and the orchestrator's certificates (public), a CA of
    its own with an `orchestrator` certificate, and the observer's key and certificate."""
    from services.stack.pki import make_pki

    creds.mkdir(parents=True, exist_ok=True)
    for name in ("ca.pem", "orchestrator.pem", "observer.pem", "observer.key"):
        shutil.copy2(tls_dir / name, creds / name)
    make_pki(creds / "other", identities=["orchestrator"])
    return creds


@dataclass
class AttackSite:
    stack: ReachableStack
    hosts: Hosts
    attacker_ns: str
    creds: Path
    router_addr: str

    @property
    def endpoint(self) -> str:
        return self.stack.reachable_endpoint

    def start_attacker(self, case: str, *args: str, name: str | None = None) -> NsProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PINNBOT_")}
        env.update(PYTHONPATH=str(PROJECT_ROOT), PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "bench.bus_flood", "attacker", case]
        cmd += ["--endpoint", self.endpoint, "--creds", str(self.creds), *args]
        return self.hosts.start(name or f"attacker.{case}", self.attacker_ns, cmd, env)

    @staticmethod
    def lines(process: NsProcess) -> list[dict]:
        found = []
        for line in process.tail(200_000).splitlines():
            try:
                item = json.loads(line)
            except ValueError:
                continue
            if isinstance(item, dict):
                found.append(item)
        return found

    def wait_step(self, process: NsProcess, step: str, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for item in self.lines(process):
                if item.get("step") == step or (step == "result" and "result" in item):
                    return item
            if not process.alive():
                break
            time.sleep(0.05)
        raise RuntimeError(f"{process.name}: no {step!r} in {timeout:.0f} s:\n{process.tail()}")

    def result(self, process: NsProcess, timeout: float) -> dict:
        """The attacker's result once it has exited (it is stopped by its pid if it has not)."""
        if not process.wait(timeout):
            process.stop(grace_s=2.0)
            raise RuntimeError(
                f"{process.name} still running after {timeout:.0f} s:\n{process.tail()}"
            )
        return self.wait_step(process, "result", 0.5)["result"]


@contextmanager
def attack_site(work: Path, env: dict[str, str], prefix: str, ready_timeout: float = 150.0):
    """A ready `ReachableStack` in the root namespace and the attacker's namespace linked to it;
    everything (processes by process group, the namespace and its veth pair) gone on exit."""
    from services.stack.pki import make_pki

    reason = namespaces_permitted()
    if reason:
        raise RuntimeError(reason)
    root_addr, ns_addr = free_subnet()
    tls_dir = work / "pki"
    make_pki(tls_dir, router_names=[root_addr])
    creds = attacker_credentials(tls_dir, work / "attacker")
    with Hosts(prefix=prefix, log_dir=work / "logs") as hosts:
        netns = hosts.namespace("a")
        hosts.root_link(netns, f"{root_addr}/30", f"{ns_addr}/30")
        stack = ReachableStack(
            root_addr,
            router_port=free_port(),
            http_port=free_port(),
            data_dir=work / "data",
            log_dir=work / "logs" / "stack",
            env=env,
            tls_dir=tls_dir,
        )
        try:
            stack.start()
            stack.wait_ready(timeout=ready_timeout)
            yield AttackSite(stack, hosts, netns, creds, root_addr)
        finally:
            stack.stop()


# ---------------------------------------------------------------- the bench


class Feed:
    """The joint states of the robot as dicts (`bench.two_hosts_calc`'s), from a session."""

    def __init__(self, session) -> None:
        from services.common.messages import JointState

        self._model = JointState
        self.states: list[dict] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.joint_states(ROBOT), self._on)

    def _on(self, sample) -> None:
        try:
            s = self._model.model_validate_json(sample.payload.to_bytes())
        except ValueError:
            return
        item = {"t": time.time(), "position": s.position, "end_effector": s.end_effector}
        with self._lock:
            self.states.append(item)
            del self.states[:-20_000]

    def since(self, t: float) -> list[dict]:
        with self._lock:
            return [s for s in self.states if s["t"] >= t]

    @property
    def latest(self) -> dict | None:
        with self._lock:
            return self.states[-1] if self.states else None

    def close(self) -> None:
        self._sub.undeclare()


def http(
    stack: EmbeddedStack, method: str, path: str, body: dict | None = None
) -> tuple[int, dict]:
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(
        stack.base_url + path,
        data=data,
        method=method,
        headers={"Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, json.loads(response.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, {}


def place_and_reach(stack: EmbeddedStack, feed: Feed, i: int, timeout: float) -> float | None:
    """One object through the gateway, relative to the arm's pose; seconds until reached (None:
    not within `timeout`); removed either way."""
    target = place_target(feed.latest["position"], RELATIVES[i % len(RELATIVES)])
    status, obj = http(stack, "POST", f"/robots/{ROBOT}/objects", {"position": target})
    if status != 201:
        raise RuntimeError(f"POST /robots/{ROBOT}/objects: {status} {obj}")
    since = time.time()
    took = None
    while time.time() < since + timeout:
        t = first_reached(feed.since(since), obj["position"], since)
        if t is not None:
            took = t - since
            break
        time.sleep(0.02)
    if took is None:
        log.warning(
            "object not reached in %.0f s (error %.4f m)",
            timeout,
            ee_error(feed.latest, obj["position"]),
        )
    http(stack, "DELETE", f"/robots/{ROBOT}/objects/{obj['object_id']}")
    time.sleep(0.3)
    return took


def legit_open_s(stack: EmbeddedStack, endpoint: str | None = None) -> float | None:
    """Seconds a new observer session takes to open on the router at `endpoint` (default: its
    loopback listener) (None: not within 5 s)."""
    import zenoh

    from services.common.bus import zenoh_config
    from services.common.settings import ServiceSettings

    conf = zenoh_config(
        ServiceSettings(
            zenoh_mode="client",
            zenoh_connect=[endpoint or stack.router_endpoint],
            zenoh_tls_dir=stack.tls_dir,
            zenoh_tls_identity="observer",
        )
    )
    conf.insert_json5("connect/timeout_ms", "5000")
    conf.insert_json5("connect/exit_on_failure", "true")
    t0 = time.monotonic()
    try:
        zenoh.open(conf).close()
    except zenoh.ZError:
        return None
    return time.monotonic() - t0


def max_gap_s(states: list[dict]) -> float | None:
    times = [s["t"] for s in states]
    return max((b - a for a, b in itertools.pairwise(times)), default=None)


def run_phase(site: AttackSite, feed: Feed, seconds: float, flood: list[str] | None) -> dict:
    attacker = None
    if flood is not None:
        attacker = site.start_attacker(
            "flood",
            "--seconds",
            f"{seconds + 1:g}",
            *flood,
            name=f"attacker.flood.{len(site.hosts.processes)}",
        )
        site.wait_step(attacker, "flooding", 20)
        time.sleep(1.0)  # the flood under way
    started = time.time()
    reached, placed, times, opens = 0, 0, [], []
    while time.time() < started + seconds:
        took = place_and_reach(site.stack, feed, placed, timeout=10)
        placed += 1
        if took is not None:
            reached += 1
            times.append(took)
        if len(opens) < placed // 3 + 1:
            # on the listener the attacker floods (the loopback one has an accept loop of its own)
            opens.append(legit_open_s(site.stack, site.endpoint))
    window = time.time() - started
    status, latency = http(site.stack, "GET", f"/robots/{ROBOT}/latency?window_s={window:.1f}")
    e2e = (latency or {}).get("stages", {}).get("end_to_end", {}) if status == 200 else {}
    result = {
        "seconds": round(window, 1),
        "placed": placed,
        "reached": reached,
        "reach_s_median": sorted(times)[len(times) // 2] if times else None,
        "end_to_end": {k: e2e.get(k) for k in ("p50", "p99", "count")},
        "joint_state_max_gap_s": max_gap_s(feed.since(started)),
        "observer_session_open_s": opens,
    }
    if attacker is not None:
        result["flood"] = site.result(attacker, timeout=30)
    return result


def _ms(v) -> str:
    return "–" if v is None else f"{v:.2f}"


def report(phases: dict[str, dict], router_addr: str) -> str:
    lines = [
        f"attacker: a namespace on a veth to the router's tls/{router_addr} (mutual TLS, access rules)",
        f"{'phase':<26}{'reached':>9}{'e2e p50':>9}{'e2e p99':>9}{'max gap':>9}  flood",
    ]
    for name, p in phases.items():
        flood = p.get("flood")
        what = (
            f"{flood['attempts']} attempts ({flood['attempts_per_s']}/s), {flood['accepted']} accepted"
            + (
                f", {flood['counts'].get('stalled: opened', 0)} stalled handshakes"
                if any(k.startswith("stalled") for k in flood["counts"])
                else ""
            )
            if flood
            else "none"
        )
        gap = p["joint_state_max_gap_s"]
        lines.append(
            f"{name:<26}{p['reached']:>4}/{p['placed']:<4}{_ms(p['end_to_end']['p50']):>9}"
            f"{_ms(p['end_to_end']['p99']):>9}{'–' if gap is None else f'{gap * 1e3:.0f} ms':>9}  {what}"
        )
        opens = ", ".join(
            "refused" if o is None else f"{o * 1e3:.0f}" for o in p["observer_session_open_s"]
        )
        lines.append(f"{'':<26}a new observer session opened in (ms): {opens}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["attacker"]:
        return attacker_main(argv[1:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="per phase (the flood: at most 30)"
    )
    parser.add_argument(
        "--concurrency", type=int, default=32, help="the flood's connections at a time"
    )
    parser.add_argument(
        "--stalled", type=int, default=0, help="a third phase with this many stalled handshakes"
    )
    parser.add_argument("--out", type=Path, default=PROJECT_ROOT / "out" / "bus_flood")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 30:
        parser.error("--seconds: more than 0, at most 30")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    load_before = os.getloadavg()
    work = args.out / f"pb{os.getpid()}"
    phases: dict[str, dict] = {}
    try:
        with attack_site(work, SMALL_BOOTSTRAP, prefix=f"pbf{os.getpid()}") as site:
            feed = Feed(site.stack.session)
            try:
                while feed.latest is None:
                    time.sleep(0.05)
                phases["no flood"] = run_phase(site, feed, args.seconds, None)
                flood = ["--concurrency", str(args.concurrency)]
                phases[f"flood ({args.concurrency} at a time)"] = run_phase(
                    site, feed, args.seconds, flood
                )
                if args.stalled:
                    phases[f"flood + {args.stalled} stalled"] = run_phase(
                        site, feed, args.seconds, [*flood, "--stalled", str(args.stalled)]
                    )
            finally:
                feed.close()
            text = report(phases, site.router_addr)
    except KeyboardInterrupt:
        print("interrupted: everything set up was removed", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"bench.bus_flood failed: {exc}", file=sys.stderr)
        return 1
    print(text)
    if args.json:
        args.json.write_text(
            json.dumps({"phases": phases, "machine": machine(load_before)}, indent=2)
        )
    print(f"logs {work}")
    accepted = sum(p.get("flood", {}).get("accepted", 0) for p in phases.values())
    missed = sum(p["placed"] - p["reached"] for p in phases.values())
    return 0 if not accepted and not missed else 1


if __name__ == "__main__":
    sys.exit(main())
