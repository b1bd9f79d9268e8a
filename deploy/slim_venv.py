"""Strips the symbol tables of a venv's shared objects, keeping only what still loads after it.

    python deploy/slim_venv.py SITE_PACKAGES     (in the image's build stage, binutils installed)

Several wheels ship their shared objects with full symbol tables (pybullet's extension module is
134 MB of which 7 MB is code, libtorch_cpu 415 MB of which 329 MB): `strip --strip-unneeded`
removes those sections and keeps the dynamic symbols that loading and linking use. Each object
that loads (ctypes, in a process of its own) before its strip must load after it, else the
original is put back; objects under a wheel's `<name>.libs/` (libraries vendored by auditwheel,
rewritten by patchelf, which strip is known to break) are left alone. Prints the bytes saved.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

LOAD = "import ctypes, sys; ctypes.CDLL(sys.argv[1])"


def candidates(site: Path) -> list[Path]:
    """Shared objects with a symbol table (`.symtab`), outside auditwheel's `.libs` folders."""
    found = []
    for path in sorted(site.rglob("*.so*")):
        if not path.is_file() or path.is_symlink() or any(p.endswith(".libs") for p in path.parts):
            continue
        sections = subprocess.run(
            ["readelf", "-S", "-W", str(path)], capture_output=True, text=True, check=False
        ).stdout
        if ".symtab" in sections:
            found.append(path)
    return found


def loads(path: Path) -> bool:
    return (
        subprocess.run(
            [sys.executable, "-c", LOAD, str(path)], capture_output=True, timeout=120, check=False
        ).returncode
        == 0
    )


def strip_one(path: Path) -> int:
    """Bytes saved by stripping `path` (0 when it did not load before, or not after: restored)."""
    if not loads(path):
        return 0
    before = path.stat().st_size
    backup = path.with_name(path.name + ".unstripped")
    shutil.copy2(path, backup)
    done = subprocess.run(
        ["strip", "--strip-unneeded", str(path)], capture_output=True, text=True, check=False
    )
    if done.returncode != 0 or not loads(path):
        os.replace(backup, path)
        print(
            f"slim_venv: kept {path} unstripped ({done.stderr.strip() or 'did not load stripped'})"
        )
        return 0
    backup.unlink()
    return before - path.stat().st_size


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    site = Path(argv[0])
    files = candidates(site)
    saved = sum(strip_one(path) for path in files)
    print(
        f"slim_venv: {len(files)} shared objects with symbol tables, {saved / 1e6:.0f} MB stripped"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
