"""What the stack benchmarks share: a free loopback port, and the first answer of a Zenoh query."""

from __future__ import annotations

import json
import socket


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ask(session, key: str, body: dict | None = None, timeout: float = 5.0) -> bytes:
    """The first reply's payload; RuntimeError naming the key on an error reply or none."""
    for reply in session.get(key, payload=json.dumps(body or {}).encode(), timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise RuntimeError(f"{key}: {reply.err.payload.to_bytes()!r}")
    raise RuntimeError(f"no reply on {key}")
