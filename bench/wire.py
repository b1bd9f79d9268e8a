"""A network cable between two namespaces in user space: `python -m bench.wire` (root).

    python -m bench.wire --a NS_A:DEV_A --b NS_B:DEV_B --delay-ms 1 --loss 0.005

Opens a TAP device in each namespace (`DEV_A` in `NS_A`, `DEV_B` in `NS_B`; they exist while this
process lives) and forwards every Ethernet frame from one to the other after `delay_ms`,
dropping each with probability `loss`, both ways: what `tc qdisc ... netem delay 1ms loss 0.5%`
on both ends of a veth pair does, for kernels without sch_netem (this project's VMs: their kernel
has no netem and no modules). SIGUSR1 cuts the cable (every frame dropped), SIGUSR2 mends it;
SIGTERM ends it. Prints `ready` once both devices are open, and the frame counts at the end.

Frames keep their order (one constant delay per direction). The forwarding decisions
(`Wire.admit`, `Wire.due`) are pure; only `run` touches file descriptors.
"""

from __future__ import annotations

import argparse
import fcntl
import heapq
import os
import random
import select
import signal
import struct
import sys
import time
from dataclasses import dataclass, field

from bench.netns import entered

TUNSETIFF = 0x400454CA
IFF_TAP = 0x0002
IFF_NO_PI = 0x1000
MAX_FRAME = 65536


@dataclass
class Wire:
    """What the cable does with a frame: drop it (loss, or the cable cut) or deliver it later."""

    delay_s: float
    loss: float
    rng: random.Random = field(default_factory=random.Random)
    cut: bool = False
    queue: list[tuple[float, int, int, bytes]] = field(default_factory=list)
    forwarded: int = 0
    dropped: int = 0
    _seq: int = 0

    def admit(self, now: float, dst: int, frame: bytes) -> bool:
        """Queue `frame` for `dst` at now + delay, or drop it; True if queued."""
        if self.cut or (self.loss > 0 and self.rng.random() < self.loss):
            self.dropped += 1
            return False
        self._seq += 1
        heapq.heappush(self.queue, (now + self.delay_s, self._seq, dst, frame))
        return True

    def due(self, now: float) -> list[tuple[int, bytes]]:
        """The queued frames whose time has come, in order."""
        out = []
        while self.queue and self.queue[0][0] <= now:
            _, _, dst, frame = heapq.heappop(self.queue)
            out.append((dst, frame))
        self.forwarded += len(out)
        return out

    def timeout(self, now: float) -> float | None:
        """How long to wait for the next input before a queued frame is due (None: no frame queued)."""
        return max(0.0, self.queue[0][0] - now) if self.queue else None


def open_tap(netns: str, name: str) -> int:
    """A TAP device `name` in namespace `netns`, no packet-info header; it lives as long as the fd."""
    with entered(netns):
        fd = os.open("/dev/net/tun", os.O_RDWR)
        fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
    return fd


def realtime() -> str:
    """Run this process under SCHED_FIFO where permitted: a cable does not wait for a CPU, and netem
    delays in the kernel's softirq, ahead of every task; a user-space wire woken late on a loaded
    box would add the run queue's wait to the link's delay. It sleeps in poll() between frames."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return "SCHED_FIFO"
    except (OSError, AttributeError) as exc:
        return f"normal scheduling: {exc}"


def run(wire: Wire, fd_a: int, fd_b: int, stop: list[bool]) -> None:
    other = {fd_a: fd_b, fd_b: fd_a}
    poller = select.poll()
    for fd in (fd_a, fd_b):
        poller.register(fd, select.POLLIN)
    while not stop[0]:
        # At most 0.2 s, so that a SIGTERM on an idle cable is seen (poll is retried after a signal).
        timeout = wire.timeout(time.monotonic())
        events = poller.poll(min(0.2 if timeout is None else timeout, 0.2) * 1e3)
        now = time.monotonic()
        for fd, _ in events:
            try:
                frame = os.read(fd, MAX_FRAME)
            except BlockingIOError:
                continue
            wire.admit(now, other[fd], frame)
        for dst, frame in wire.due(time.monotonic()):
            try:
                os.write(dst, frame)
            except OSError:  # the device is down (a namespace going away): the frame is lost
                wire.dropped += 1


def _end(spec: str) -> tuple[str, str]:
    netns, _, dev = spec.partition(":")
    if not netns or not dev or len(dev) > 15:
        raise argparse.ArgumentTypeError(
            f"{spec!r}: expected NETNS:DEV (DEV at most 15 characters)"
        )
    return netns, dev


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", type=_end, required=True, metavar="NETNS:DEV")
    parser.add_argument("--b", type=_end, required=True, metavar="NETNS:DEV")
    parser.add_argument("--delay-ms", type=float, default=1.0, help="one-way delay (ms)")
    parser.add_argument(
        "--loss", type=float, default=0.005, help="drop probability per frame, each way"
    )
    args = parser.parse_args(argv)
    wire = Wire(delay_s=args.delay_ms / 1e3, loss=args.loss)
    stop = [False]

    def _cut(*_: object) -> None:
        wire.cut = True

    def _mend(*_: object) -> None:
        wire.cut = False

    def _stop(*_: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGUSR1, _cut)
    signal.signal(signal.SIGUSR2, _mend)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    fd_a, fd_b = open_tap(*args.a), open_tap(*args.b)
    print(f"ready ({realtime()})", flush=True)
    try:
        run(wire, fd_a, fd_b, stop)
    finally:
        os.close(fd_a)
        os.close(fd_b)
        print(f"forwarded {wire.forwarded} dropped {wire.dropped}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
