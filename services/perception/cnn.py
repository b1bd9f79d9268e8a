"""The learned locator: a small CNN that finds the target object in a 128×128 rgb8 image.

It answers a 32×32 grid (stride 4) of three maps, CenterNet-style: a heatmap logit (is the
target's centre in this cell?) and a sub-cell offset (dx, dy) to its pixel. The readout takes the
heatmap's peak: presence = sigmoid(peak logit), pixel = 4·(cell + offset) + 1.5 (the centre of
cell j covers pixels 4j..4j+3). The offsets are trained on the 3×3 cells around the true one, so
a peak one cell off still reads out the right pixel.

The network takes the uint8 image itself (H×W×3, as the camera sends it) and scales it inside,
so that a caller converts nothing. Stored as a folder (`services.perception.store`); served by
onnxruntime (one thread), which ran the same network 2–3× faster than torch on this CPU
(`python -m bench.perception` measures both).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from services.perception.readout import CELL_CENTRE, STRIDE, Reading, read_out  # noqa: F401 - one import place


def _conv(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class LocatorNet(nn.Module):
    """uint8 N×H×W×3 → N×3×(H/4)×(W/4): heatmap logit, dx, dy (offsets in cells)."""

    def __init__(self, widths: tuple[int, ...] = (12, 24, 24, 32, 32, 24)) -> None:
        super().__init__()
        a, b, c, d, e, f = widths
        self.widths = tuple(widths)
        self.c1, self.c2, self.c3 = _conv(3, a, 2), _conv(a, b, 2), _conv(b, c)
        self.c4, self.c5 = _conv(c, d, 2), _conv(d, e, dilation=2)
        self.lateral = nn.Conv2d(e, c, 1)
        self.fuse = _conv(c, f)
        self.head = nn.Conv2d(f, 3, 1)
        # Start the heatmap near "nowhere" (CenterNet's prior): the loss is not swamped at first.
        nn.init.constant_(self.head.bias, 0.0)
        with torch.no_grad():
            self.head.bias[0] = -4.0

    def architecture(self) -> dict:
        return {"kind": "centernet", "widths": list(self.widths), "stride": STRIDE}

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.permute(0, 3, 1, 2).float() * (1.0 / 255.0)
        fine = self.c3(self.c2(self.c1(x)))
        coarse = self.c5(self.c4(fine))
        up = nn.functional.interpolate(self.lateral(coarse), scale_factor=2.0, mode="nearest")
        return self.head(self.fuse(up + fine))


def read_out_batch(maps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(pixels N×2, presence N) of a batch of outputs, differentiable in the offsets only."""
    n, _, _h, w = maps.shape
    flat = maps[:, 0].reshape(n, -1)
    peak, index = flat.max(dim=1)
    i, j = index // w, index % w
    dx = maps[:, 1].reshape(n, -1).gather(1, index[:, None])[:, 0]
    dy = maps[:, 2].reshape(n, -1).gather(1, index[:, None])[:, 0]
    pixels = torch.stack([STRIDE * (j + dx) + CELL_CENTRE, STRIDE * (i + dy) + CELL_CENTRE], dim=1)
    return pixels, torch.sigmoid(peak)


def targets(
    pixels: np.ndarray, visible: np.ndarray, grid: tuple[int, int], sigma_cells: float = 0.8
):
    """Training targets of a batch: (gaussian heatmap N×h×w with 1 at the true cell, offsets
    N×2×h×w, offset mask N×h×w over the 3×3 cells around it)."""
    h, w = grid
    n = len(pixels)
    cells = (np.asarray(pixels, float) - CELL_CENTRE) / STRIDE  # continuous cell coordinates (x, y)
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    heat = np.zeros((n, h, w), np.float32)
    offsets = np.zeros((n, 2, h, w), np.float32)
    mask = np.zeros((n, h, w), np.float32)
    for k in np.flatnonzero(visible):
        cx, cy = cells[k]
        ci, cj = int(np.clip(round(cy), 0, h - 1)), int(np.clip(round(cx), 0, w - 1))
        g = np.exp(-((jj - cj) ** 2 + (ii - ci) ** 2) / (2 * sigma_cells**2))
        heat[k] = g
        heat[k, ci, cj] = 1.0
        lo_i, hi_i, lo_j, hi_j = max(ci - 1, 0), min(ci + 2, h), max(cj - 1, 0), min(cj + 2, w)
        mask[k, lo_i:hi_i, lo_j:hi_j] = 1.0
        offsets[k, 0] = cx - jj
        offsets[k, 1] = cy - ii
    return heat, offsets, mask


def focal_loss(
    logits: torch.Tensor, heat: torch.Tensor, alpha: float = 2.0, beta: float = 4.0
) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, per image (a no-target image is all negatives)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    positive = heat >= 1.0
    pos = -torch.log(p) * (1 - p) ** alpha
    neg = -torch.log(1 - p) * p**alpha * (1 - heat) ** beta
    loss = torch.where(positive, pos, neg).sum(dim=(1, 2))
    return loss.mean()
