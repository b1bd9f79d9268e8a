"""A service's start-up objects taken out of the garbage collector's way.

Start-up leaves a service with some 200,000 objects the collector tracks (the modules of torch,
pydantic, numpy and zenoh, the loaded models). CPython's full collection (generation 2) walks all
of them: 78 ms in the pinn process here, run in whichever thread allocates at that moment, as
often as not an IK answer for the control loop (measured in pinn: 4 of 500 solves of 1024 targets
took 82-86 ms against a median of 1.25 ms). `gc.freeze()` moves every object that exists at the
call into a permanent generation that collections skip; what the service allocates afterwards is
collected as before (so a reference cycle made later is still freed).
"""

from __future__ import annotations

import gc
import logging

log = logging.getLogger(__name__)

_enabled = False


def freeze_when_started() -> None:
    """A service process's `main()` opts in: its node freezes the heap once set up. A test that
    runs a node inside its own process does not (frozen objects that later become cyclic garbage
    are never freed: fine for a service's start-up, not for a test session's fixtures)."""
    global _enabled
    _enabled = True


def freeze_startup_heap() -> int | None:
    """Collect once, then freeze what is left: the number of objects frozen (all so far), or
    None in a process that did not opt in."""
    if not _enabled:
        return None
    gc.collect()
    gc.freeze()
    frozen = gc.get_freeze_count()
    log.info("start-up heap frozen: %d objects out of the collector's way", frozen)
    return frozen
