"""deploy/slim_venv.py, the image build's strip of shared objects, on copies of the venv's own."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = [
    pytest.mark.e2e,  # loads each object in a process of its own
    pytest.mark.skipif(
        not (shutil.which("strip") and shutil.which("readelf")), reason="needs binutils"
    ),
]

SITE = Path(sysconfig.get_paths()["purelib"])
LOAD = "import ctypes, sys; ctypes.CDLL(sys.argv[1])"


def loads(path: Path) -> bool:
    return (
        subprocess.run(
            [sys.executable, "-c", LOAD, str(path)], capture_output=True, timeout=60, check=False
        ).returncode
        == 0
    )


def small_object_with_symbols(probe: Path) -> Path:
    """A shared object of this venv below 200 kB that carries its symbol table and loads on its
    own (copied elsewhere: one that finds its libraries relative to itself does not)."""
    probe.mkdir()
    for path in sorted(SITE.rglob("*.so")):
        if 10_000 < path.stat().st_size < 200_000 and ".libs" not in str(path) and has_symtab(path):
            shutil.copy2(path, probe / path.name)
            if loads(probe / path.name):
                return path
    pytest.skip("no unstripped shared object in this venv")


def has_symtab(path: Path) -> bool:
    return (
        ".symtab"
        in subprocess.run(
            ["readelf", "-S", "-W", str(path)], capture_output=True, text=True, check=False
        ).stdout
    )


def test_strips_what_still_loads_and_leaves_vendored_libraries_alone(tmp_path):
    source = small_object_with_symbols(tmp_path / "probe")
    site = tmp_path / "site-packages"
    (site / "pkg").mkdir(parents=True)
    (site / "pkg.libs").mkdir()
    ours, vendored = site / "pkg" / source.name, site / "pkg.libs" / source.name
    shutil.copy2(source, ours)
    shutil.copy2(source, vendored)
    done = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "slim_venv.py"), str(site)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "1 shared objects with symbol tables" in done.stdout
    assert not has_symtab(ours) and ours.stat().st_size < source.stat().st_size
    assert loads(ours)
    assert vendored.read_bytes() == source.read_bytes()
    assert not list(site.rglob("*.unstripped"))
