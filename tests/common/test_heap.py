"""services.common.heap in a process of its own (a freeze lasts for the process): nothing frozen
unless the process opted in; once it has, the objects that existed are out of the collector's
passes and later ones are still collected."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import ROOT

SCRIPT = r"""
import gc, sys
from services.common import heap

class Node:
    pass

before = [Node() for _ in range(1000)]
assert heap.freeze_startup_heap() is None and gc.get_freeze_count() == 0  # not opted in
heap.freeze_when_started()
frozen = heap.freeze_startup_heap()
assert frozen == gc.get_freeze_count() and frozen > 1000, frozen
tracked = {id(o) for o in gc.get_objects()}
assert not any(id(o) in tracked for o in before)  # out of the collector's passes
later = Node()
later.cycle = later
assert any(o is later for o in gc.get_objects())  # what comes after is tracked ...
del later
assert gc.collect() >= 1  # ... and its cycles are freed
print("ok")
"""


def test_the_start_up_heap_is_frozen_only_in_a_process_that_opted_in():
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
