"""The CNN locator's readout, numpy only (the served runtime, onnxruntime, needs no torch).

The network answers a 32×32 grid (stride 4) of a heatmap logit and a sub-cell offset (dx, dy);
the readout takes the heatmap's peak: presence = sigmoid(peak logit), pixel = 4·(cell + offset)
+ 1.5 (cell j covers pixels 4j..4j+3, so its centre is 4j + 1.5). `read_out_all` takes every
peak at or above a presence threshold (several targets in view), one per object: a peak within
`SEPARATION_RADII` object radii of a stronger one is the same object's (two objects' centres lie
at least two radii apart).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STRIDE = 4
SEPARATION_RADII = 1.5
"""Peaks closer than this many object radii (in pixels) to a stronger one are dropped."""
CELL_CENTRE = 1.5
"""Pixel-index coordinate of cell 0's centre (pixels 0..3)."""


@dataclass(frozen=True)
class Reading:
    pixel: tuple[float, float]
    """(u, v) pixel-index coordinates."""
    presence: float
    """0..1: how sure the network is that the target is in view."""


def read_out(maps: np.ndarray) -> Reading:
    """The peak of one 3×h×w output as a pixel and a presence score."""
    logits = maps[0]
    i, j = np.unravel_index(int(np.argmax(logits)), logits.shape)
    peak = float(logits[i, j])
    presence = 1.0 / (1.0 + math.exp(-peak)) if peak > -60 else 0.0
    u = STRIDE * (j + float(maps[1, i, j])) + CELL_CENTRE
    v = STRIDE * (i + float(maps[2, i, j])) + CELL_CENTRE
    return Reading(pixel=(u, v), presence=presence)


def _logit(presence: float) -> float:
    presence = min(max(presence, 1e-6), 1 - 1e-6)
    return math.log(presence / (1.0 - presence))


def read_out_all(
    maps: np.ndarray, threshold: float, separation_px: float, max_objects: int = 8
) -> list[Reading]:
    """Every peak of one 3×h×w output with presence ≥ `threshold`, strongest first, at most
    one per `separation_px` and `max_objects` in all."""
    logits = maps[0]
    _h, _w = logits.shape
    # Only the few cells over the threshold are looked at (none, on most images of an empty table).
    rows, cols = np.nonzero(logits >= _logit(threshold))
    if rows.size == 0:
        return []
    order = np.argsort(-logits[rows, cols], kind="stable")
    found: list[Reading] = []
    for k in order:
        i, j = int(rows[k]), int(cols[k])
        peak = float(logits[i, j])
        if peak < float(logits[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2].max()):
            continue  # not a local maximum: a shoulder of a stronger peak
        u = STRIDE * (j + float(maps[1, i, j])) + CELL_CENTRE
        v = STRIDE * (i + float(maps[2, i, j])) + CELL_CENTRE
        if any(math.hypot(u - r.pixel[0], v - r.pixel[1]) < separation_px for r in found):
            continue
        found.append(Reading(pixel=(u, v), presence=1.0 / (1.0 + math.exp(-peak))))
        if len(found) >= max_objects:
            break
    return found
