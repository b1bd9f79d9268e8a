"""The host's local wheel stores, served on loopback for an image build on the host network.

    python3 deploy/wheelhouse.py --pidfile F   prints pip's index arguments, serves until SIGTERM

The stores are the `file://` (or plain path) entries of the host's pip configuration
(`find-links`, `extra-index-url`), e.g. the CPU torch wheel this machine keeps on disk. Each is
published under its own prefix of one `http.server` on 127.0.0.1:<free port>, so that the build
resolves packages the way the host does, without a CUDA torch. Only those directories are served.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from urllib.parse import unquote, urlparse


def pip_config() -> dict[str, list[str]]:
    """`pip config list` → {'find-links': [...], 'extra-index-url': [...]} (env entries included)."""
    out = subprocess.run(
        [sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True, check=False
    ).stdout
    found: dict[str, list[str]] = {"find-links": [], "extra-index-url": []}
    for line in out.splitlines():
        key, _, value = line.partition("=")
        name = key.rsplit(".", 1)[-1]
        if name in found:
            for item in value.strip().strip("'\"").split():
                if item not in found[name]:
                    found[name].append(item)
    return found


def local_dir(location: str) -> Path | None:
    path = (
        Path(unquote(urlparse(location).path)) if location.startswith("file:") else Path(location)
    )
    return path if path.is_absolute() and path.is_dir() else None


def layout(config: dict[str, list[str]], root: Path) -> list[tuple[str, str]]:
    """Symlinks under root for each local store; returns (pip option, path under the server)."""
    options: list[tuple[str, str]] = []
    for i, location in enumerate(config["find-links"]):
        if (path := local_dir(location)) is not None:
            (root / f"links{i}").symlink_to(path)
            options.append(("--find-links", f"links{i}/"))
    for i, location in enumerate(config["extra-index-url"]):
        if (path := local_dir(location)) is not None:
            # An index's pages link to ../../files/<wheel>: serve the directory above simple/.
            (root / f"index{i}").symlink_to(path.parent)
            options.append(("--extra-index-url", f"index{i}/{path.name}/"))
    return options


class Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # one line per wheel request would drown the build log
        pass


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pidfile", type=Path)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="pinnbot-wheelhouse."))
    options = layout(pip_config(), root)
    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Quiet, directory=str(root))
    )
    base = f"http://127.0.0.1:{server.server_address[1]}"
    print(" ".join(f"{opt} {base}/{rel}" for opt, rel in options), flush=True)
    if args.pidfile:
        args.pidfile.write_text(f"{os.getpid()}\n")
    # stdout closed: the caller read the one line it needs and may keep us in the background.
    sys.stdout.close()
    os.close(1)
    # shutdown() waits for serve_forever to return: call it off the main thread.
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=server.shutdown).start())
    try:
        server.serve_forever()
    finally:
        server.server_close()
        for link in root.iterdir():
            link.unlink()
        root.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
