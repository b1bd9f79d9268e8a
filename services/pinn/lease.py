"""Which pinn replica runs the fleet bootstrap: the one holding an exclusive lock on a file of the
shared data directory.

The bootstrap trains a model for every robot that lacks one; two replicas doing it would train
everything twice. The replicas already share the registry's directory, so the simplest leader
election is `flock(LOCK_EX | LOCK_NB)` on `<data_dir>/bootstrap.lock`: one holder at a time, and
the kernel releases it the moment its holder dies (SIGKILL included), so the next replica to try
(every fleet round) takes over. No clocks, no heartbeats. On a registry shared over a network
file system the lock is as good as that file system's `flock`.
"""

from __future__ import annotations

import fcntl
import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)


class FileLease:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def try_acquire(self) -> bool:
        """True when this process holds the lease (now or already)."""
        if self._fd is not None:
            return True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self._fd = fd
        log.info("holding %s: this replica runs the fleet bootstrap", self.path)
        return True

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the lock
            self._fd = None
