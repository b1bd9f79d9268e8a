"""The CNN locator's readout, numpy only (the served runtime, onnxruntime, needs no torch).

The network answers a 32×32 grid (stride 4) of a heatmap logit and a sub-cell offset (dx, dy);
the readout takes the heatmap's peak: presence = sigmoid(peak logit), pixel = 4·(cell + offset)
+ 1.5 (cell j covers pixels 4j..4j+3, so its centre is 4j + 1.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STRIDE = 4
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
