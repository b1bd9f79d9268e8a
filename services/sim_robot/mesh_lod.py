"""A lighter copy of a heavy STL mesh for the camera to draw (numpy; writes a cached OBJ).

TinyRenderer draws every visual triangle of the scene for every image, in view or not. A CAD
export's meshes are fine-grained: the SO-101's (TheRobotStudio/SO-ARM100) are ~300,000 triangles
in 16 MB of STL, 63 ms an image at 128×128, where the camera's budget is 33 ms. Where a link has
no lighter collision mesh to draw instead (`urdf_meshes`), its visual is drawn from this copy:
the vertices clustered on a grid of `CELLS` cells across the mesh's largest extent (each cluster
at its vertices' mean), the triangles that collapse dropped. Its shape stays within one cell
(1.6 mm for a 10 cm part) of the original's, about a pixel of the 128-pixel camera at 0.15 m.
The SO-101's images: 63 → 15 ms (its 13 files, 7–12 × fewer triangles each).

The copy is written once, as `<sha256 of the file>-<CELLS>.obj` in `cache_dir()`, and reused.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

CELLS = 64
"""Grid cells across a mesh's largest extent."""


def cache_dir() -> Path:
    """Where the lighter copies are kept: `PINNBOT_MESH_CACHE`, else the system's temp folder."""
    return Path(
        os.environ.get("PINNBOT_MESH_CACHE") or Path(tempfile.gettempdir()) / "pinnbot-meshes"
    )


def read_stl(data: bytes) -> np.ndarray:
    """The triangles (N, 3, 3) of a binary or ASCII STL file; ValueError when it is neither."""
    if len(data) >= 84:
        count = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        if len(data) == 84 + 50 * count:
            record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            return np.frombuffer(data, dtype=record, count=count, offset=84)["v"].astype(float)
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise ValueError("not an STL file: neither binary (its size and count disagree) nor ASCII")
    values = [line.split()[1:4] for line in text.splitlines() if line.strip().startswith("vertex")]
    if not values or len(values) % 3:
        raise ValueError("ASCII STL: its vertices do not make whole triangles")
    return np.asarray(values, dtype=float).reshape(-1, 3, 3)


def cluster(triangles: np.ndarray, cells: int = CELLS) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (M, 3), faces (K, 3) of indices): `triangles` (N, 3, 3) with their vertices
    merged per grid cell and the triangles that lose a corner, or repeat one, dropped."""
    points = triangles.reshape(-1, 3)
    low, high = points.min(axis=0), points.max(axis=0)
    size = float(np.max(high - low)) / cells
    if not size > 0:
        return points[:0], np.zeros((0, 3), dtype=np.int64)
    keys = np.floor((points - low) / size).astype(np.int64)
    _, index = np.unique(keys, axis=0, return_inverse=True)
    index = index.reshape(-1)
    counts = np.bincount(index).astype(float)
    vertices = np.stack([np.bincount(index, weights=points[:, k]) for k in range(3)], axis=1)
    vertices /= counts[:, None]
    faces = index.reshape(-1, 3)
    whole = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = np.unique(faces[whole], axis=0)
    return vertices, faces


def lighter_mesh(path: Path, cells: int = CELLS) -> Path:
    """The cached lighter OBJ of the STL at `path` (made now if it is not there yet)."""
    data = path.read_bytes()
    out = cache_dir() / f"{hashlib.sha256(data).hexdigest()[:32]}-{cells}.obj"
    if out.is_file():
        return out
    vertices, faces = cluster(read_stl(data), cells)
    if len(faces) == 0:
        raise ValueError(f"{path}: nothing is left of the mesh at {cells} cells")
    lines = [f"# {len(faces)} triangles clustered from {path.name} (pinnbot mesh_lod)"]
    lines += [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_suffix(f".{os.getpid()}.tmp")
    partial.write_text("\n".join(lines) + "\n")
    partial.replace(out)  # whole or not at all, for another process reading the cache
    return out
