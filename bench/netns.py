"""Two hosts on one machine (root): Linux network namespaces, a link between them with delay and
loss, and processes started inside them. `bench.two_hosts` and `tests/multihost` use it.

    with Hosts(prefix=f"pb{os.getpid()}") as hosts:
        robot, compute = hosts.namespace("r"), hosts.namespace("c")
        link = hosts.link(robot, "10.77.0.1/24", compute, "10.77.0.2/24", delay_ms=1.0, loss=0.005)
        proc = hosts.start("router", robot, [sys.executable, "-m", "services.stack", ...], env, log_dir)
        link.cut(); link.mend()
    # every process (its process group), the link and the namespaces are gone here, whatever happened

The link is a veth pair with `tc netem` on both ends where the kernel has netem, and otherwise
(these VMs' kernel has neither sch_netem nor loadable modules) `bench.wire`: a TAP device in
each namespace and a user-space process between them that delays and drops frames the same way.
A cut drops every frame (netem `loss 100%`, or the wire's SIGUSR1) and keeps the interfaces up,
so that the TCP connections over it survive a short cut as they would a pulled cable.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Self

from services.stack.process import StackProcess

log = logging.getLogger(__name__)

CLONE_NEWNET = 0x40000000
NETNS_DIR = Path("/var/run/netns")
PROJECT_ROOT = Path(__file__).resolve().parents[1]


class NetnsError(RuntimeError):
    """A namespace, link or process of `Hosts` could not be set up."""


@contextmanager
def entered(netns: str):
    """This thread in network namespace `netns` for the block (sockets opened in it stay there)."""
    libc = ctypes.CDLL(None, use_errno=True)
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    target = os.open(NETNS_DIR / netns, os.O_RDONLY)
    try:
        if libc.setns(target, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into {netns}")
        try:
            yield
        finally:
            libc.setns(own, CLONE_NEWNET)
    finally:
        os.close(target)
        os.close(own)


def ip(*args: str, netns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = ["ip", *(["-n", netns] if netns else []), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if check and done.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)}: {done.stderr.strip()}")
    return done


def tc(netns: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    cmd = ["ip", "netns", "exec", netns, "tc", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if check and done.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)}: {done.stderr.strip()}")
    return done


def namespaces_permitted() -> str | None:
    """None if this process may create network namespaces, else why not (a skip reason)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add); not root here"
    for tool in ("ip", "tc"):
        if subprocess.run(["which", tool], capture_output=True, check=False).returncode != 0:
            return f"no `{tool}` command (iproute2)"
    probe = f"pbprobe{os.getpid()}"
    done = subprocess.run(
        ["ip", "netns", "add", probe], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        return f"ip netns add is not permitted here: {done.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, check=False)
    return None


def netem_available(netns: str) -> bool:
    """Whether this kernel has sch_netem (tried on `netns`'s loopback, then removed)."""
    if (
        tc(
            netns, "qdisc", "add", "dev", "lo", "root", "netem", "delay", "0ms", check=False
        ).returncode
        != 0
    ):
        return False
    tc(netns, "qdisc", "del", "dev", "lo", "root", check=False)
    return True


class NsProcess(StackProcess):
    """A command in a namespace (`ip netns exec`, which execs it: the pid is the command's), in
    its own process group, its output to `log_path` (a fresh file), started at once."""

    def __init__(
        self, name: str, netns: str, cmd: list[str], env: dict[str, str], log_path: Path
    ) -> None:
        log_path.unlink(missing_ok=True)  # `Hosts` waits for lines in it: none of an earlier run
        super().__init__(name, ["ip", "netns", "exec", netns, *cmd], env, log_path)
        self.netns = netns
        self.start()

    def stop(self, grace_s: float = 8.0) -> None:
        self.signal(signal.SIGTERM)
        if not self.wait(grace_s):
            log.warning("%s did not stop within %.0f s of SIGTERM: SIGKILL", self.name, grace_s)
            self.signal(signal.SIGKILL)
            self.wait(5.0)
        self.close_log()


class Link:
    """The cable between two namespaces: `cut()` drops every frame, `mend()` restores delay and loss."""

    def __init__(
        self,
        kind: str,
        ends: list[tuple[str, str]],
        delay_ms: float,
        loss: float,
        wire: NsProcess | None,
    ) -> None:
        self.kind, self.ends, self.delay_ms, self.loss, self.wire = kind, ends, delay_ms, loss, wire

    def _netem(self, verb: str, loss: float) -> None:
        for netns, dev in self.ends:
            tc(
                netns,
                "qdisc",
                verb,
                "dev",
                dev,
                "root",
                "netem",
                "delay",
                f"{self.delay_ms}ms",
                "loss",
                f"{loss * 100:g}%",
            )

    def cut(self) -> None:
        if self.kind == "netem":
            self._netem("change", 1.0)
        else:
            self.wire.signal(signal.SIGUSR1)

    def mend(self) -> None:
        if self.kind == "netem":
            self._netem("change", self.loss)
        else:
            self.wire.signal(signal.SIGUSR2)


class Hosts:
    """The namespaces, links and processes of one run; `close()` (or the `with` exit) removes all."""

    def __init__(self, prefix: str | None = None, log_dir: Path | None = None) -> None:
        self.prefix = prefix or f"pb{os.getpid()}"
        self.log_dir = log_dir
        self.namespaces: list[str] = []
        self.processes: list[NsProcess] = []
        self.links: list[Link] = []
        self.root_links: list[str] = []
        """Root-namespace ends of `root_link` pairs, deleted by `close` (not left to the kernel,
        which removes a pair after its namespace goes, but not at once)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def namespace(self, suffix: str) -> str:
        name = f"{self.prefix}{suffix}"
        ip("netns", "add", name)
        self.namespaces.append(name)
        ip("link", "set", "lo", "up", netns=name)
        return name

    def link(
        self,
        ns_a: str,
        addr_a: str,
        ns_b: str,
        addr_b: str,
        *,
        delay_ms: float,
        loss: float,
        kind: str = "auto",
    ) -> Link:
        """A cable between `ns_a` and `ns_b` with these addresses (CIDR), `delay_ms` one way and
        `loss` per frame on each end; kind "netem", "wire" or "auto" (netem if the kernel has it)."""
        if kind == "auto":
            kind = "netem" if netem_available(ns_a) else "wire"
        dev_a, dev_b = (
            f"{self.prefix}a{len(self.links)}"[-15:],
            f"{self.prefix}b{len(self.links)}"[-15:],
        )
        wire = None
        if kind == "netem":
            ip(
                "link",
                "add",
                dev_a,
                "netns",
                ns_a,
                "type",
                "veth",
                "peer",
                "name",
                dev_b,
                "netns",
                ns_b,
            )
        else:
            wire = self.start(
                "wire",
                ns_a,
                [
                    sys.executable,
                    "-m",
                    "bench.wire",
                    "--a",
                    f"{ns_a}:{dev_a}",
                    "--b",
                    f"{ns_b}:{dev_b}",
                    "--delay-ms",
                    str(delay_ms),
                    "--loss",
                    str(loss),
                ],
                dict(os.environ),
            )
            self._wait_for_line(wire, "ready", 15.0)
        for netns, dev, addr in ((ns_a, dev_a, addr_a), (ns_b, dev_b, addr_b)):
            ip("addr", "add", addr, "dev", dev, netns=netns)
            ip("link", "set", dev, "up", netns=netns)
        link = Link(kind, [(ns_a, dev_a), (ns_b, dev_b)], delay_ms, loss, wire)
        if kind == "netem":
            link._netem("add", loss)
        self.links.append(link)
        return link

    def root_link(self, netns: str, root_addr: str, ns_addr: str) -> str:
        """A plain veth pair (no delay, no loss) from this machine's own (root) namespace to
        `netns`, with these addresses (CIDR): how a process in `netns` reaches a listener of the
        root namespace, as a host on the same LAN would. Returns the root end's device; both ends
        go when `netns` is removed (`close`)."""
        dev_root = f"{self.prefix}h{len(self.root_links)}"[-15:]
        dev_ns = f"{self.prefix}n{len(self.root_links)}"[-15:]
        ip("link", "add", dev_root, "type", "veth", "peer", "name", dev_ns, "netns", netns)
        self.root_links.append(dev_root)
        ip("addr", "add", root_addr, "dev", dev_root)
        ip("link", "set", dev_root, "up")
        ip("addr", "add", ns_addr, "dev", dev_ns, netns=netns)
        ip("link", "set", dev_ns, "up", netns=netns)
        return dev_root

    def start(self, name: str, netns: str, cmd: list[str], env: dict[str, str]) -> NsProcess:
        log_dir = self.log_dir or PROJECT_ROOT / "out" / "two_hosts" / self.prefix
        process = NsProcess(name, netns, cmd, env, log_dir / f"{name}.log")
        self.processes.append(process)
        return process

    @staticmethod
    def _wait_for_line(process: NsProcess, line: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(got.startswith(line) for got in process.tail().splitlines()):
                return
            if not process.alive():
                break
            time.sleep(0.05)
        raise NetnsError(f"{process.name} did not print {line!r}: {process.tail()}")

    def close(self) -> None:
        """Every process (services first, the wires last), then the namespaces (and their links)."""
        wires = [p for p in self.processes if p.name == "wire"]
        for process in [p for p in reversed(self.processes) if p.name != "wire"] + wires:
            try:
                process.stop()
            except Exception as exc:  # noqa: BLE001 - the rest must still go
                log.warning("stopping %s: %s", process.name, exc)
        self.processes.clear()
        for dev in reversed(self.root_links):  # deleting one end deletes the pair, at once
            ip("link", "del", dev, check=False)
        self.root_links.clear()
        for netns in reversed(self.namespaces):
            ip("netns", "del", netns, check=False)
        self.namespaces.clear()
