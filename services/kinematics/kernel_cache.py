"""numba's on-disk cache of a module whose kernels compile in another file's, kept from going stale.

numba invalidates a cached function when its own source file changes, not when a function it
compiled in from another file does (nor a constant it read from there): after an edit of the
other file the cached kernels would still run, and link in, the old code in every process, until
their own file changed too. `drop_stale_cache` removes a module's cache files when any of the
files it depends on changed since the cache was written. Its own module because every kernel
family needs it (the collision checker's modules, the PINN's `net_kernel` over `ik_kernel`).

numba keeps the cache in the `__pycache__` beside the source file, its files named after the
file (`<stem>.<function>-<line>.pyXY.nbi/.nbc`); both are taken from the module's `__file__`, so
the guard follows the module wherever it lives.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def drop_stale_cache(module_file: str, *dependencies: str) -> None:
    """Remove the numba cache of the module at `module_file` unless the sources of `dependencies`
    (file paths, every file whose kernels or constants its kernels compile in) are those it was
    written with. A read-only tree is left alone (numba then caches nothing there either)."""
    source = Path(module_file)
    cache = source.with_name("__pycache__")
    stamp = cache / f"{source.stem}.dependencies.sha256"
    digest = hashlib.sha256()
    for dependency in dependencies:
        digest.update(Path(dependency).read_bytes())
    expected = digest.hexdigest()
    try:
        if stamp.read_text() == expected:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for old in cache.glob(f"{source.stem}.*.nb[ic]"):
            old.unlink(missing_ok=True)
        stamp.write_text(expected)
    except OSError:
        pass
