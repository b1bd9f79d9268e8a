"""Training the CNN locator on a rendered set (`services.perception.dataset`), pure torch.

Loss: CenterNet's focal loss on the heatmap plus L1 on the offsets over the 3×3 cells around the
true one. AdamW; the learning rate warms up and falls on a cosine over the budget, counted in steps
(`epochs`) or wall-clock seconds (`max_seconds`), whichever runs out first.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from services.perception.cnn import LocatorNet, focal_loss, read_out_batch, targets
from services.perception.readout import read_out_all

log = logging.getLogger(__name__)

PROGRESS_EVERY_S = 0.5
"""`train` reports (and so can be cancelled) at least this often, not only at each epoch's end."""


class TrainingCancelled(Exception):
    """The progress callback answered False: the caller asked the training to stop."""


@dataclass(frozen=True)
class LocatorTraining:
    epochs: int = 12
    batch: int = 32
    lr: float = 4e-3
    weight_decay: float = 1e-4
    offset_weight: float = 1.0
    max_seconds: float = 540.0
    threads: int = 1
    """One: on the shared 2 cores, two threads waited on each other (a step took 4× longer)."""
    seed: int = 0
    widths: tuple[int, ...] = (12, 24, 24, 32, 32, 24)
    crop: int = 64
    """Train on crops of this side (a multiple of 4; 0: whole images): the network is fully
    convolutional, and a 64-pixel crop costs a quarter of a 128-pixel image."""
    crop_on_target: float = 0.85
    """How often a crop of an image with its target in view is placed around the target."""


def _learning_rate(peak: float, fraction: float, warmup: float = 0.05) -> float:
    if fraction < warmup:
        return peak * (0.1 + 0.9 * fraction / warmup)
    t = (fraction - warmup) / (1.0 - warmup)
    return peak * (0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0))))


def readings(model: LocatorNet, images, batch: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """(pixels N×2, presence N) the network reads out of a set of images."""
    model.eval()
    found, presence = [], []
    with torch.inference_mode():
        for a in range(0, len(images), batch):
            p, s = read_out_batch(
                model(torch.from_numpy(np.ascontiguousarray(images[a : a + batch])))
            )
            found.append(p.numpy())
            presence.append(s.numpy())
    return np.concatenate(found), np.concatenate(presence)


THRESHOLDS = np.round(np.arange(0.3, 0.9501, 0.0125), 4)
"""The presence thresholds `calibrate` tries, lowest first."""


def false_presence(
    model: LocatorNet, images, pixels, visible, separation_px: float, batch: int = 256
) -> np.ndarray:
    """Per image, the highest presence of a wrong report (0 if none): a peak the locator would
    report (`readout.read_out_all`) that is not the target within 4 px, the strongest or not."""
    floor = float(THRESHOLDS[0])
    out = np.zeros(len(images))
    model.eval()
    with torch.inference_mode():
        for a in range(0, len(images), batch):
            maps = model(torch.from_numpy(np.ascontiguousarray(images[a : a + batch]))).numpy()
            for k, m in enumerate(maps):
                n = a + k
                wrong = [
                    r.presence
                    for r in read_out_all(m, floor, separation_px)
                    if not (
                        visible[n]
                        and np.hypot(r.pixel[0] - pixels[n][0], r.pixel[1] - pixels[n][1]) <= 4.0
                    )
                ]
                out[n] = max(wrong, default=0.0)
    return out


def calibrate(
    model: LocatorNet,
    images,
    pixels,
    visible,
    max_false: float = 0.005,
    separation_px: float = 11.0,
) -> float:
    """The lowest presence threshold at which at most `max_false` of the images get a false
    report (a target where none is, or in the wrong place)."""
    return calibrate_sets(model, {"all": (images, pixels, visible)}, max_false, separation_px)


def calibrate_sets(
    model: LocatorNet, sets: dict, max_false: float = 0.005, separation_px: float = 11.0
) -> float:
    """The lowest presence threshold at which every set of `sets` (name → images, pixels,
    visible) has at most `max_false` of its images with a false report. One mixed set would let
    the easy scenes' margin hide a hard one's false reports (or its misses), so each scene kind
    gets the bound. `separation_px`: the locator's (`SEPARATION_RADII` object radii)."""
    lowest = float(THRESHOLDS[0])
    for images, pixels, visible in sets.values():
        wrong = false_presence(model, images, pixels, visible, separation_px)
        ok = [np.mean(wrong >= t) <= max_false for t in THRESHOLDS]
        # The lowest threshold from which on the bound holds (false reports fall as it rises).
        bad = [i for i, good in enumerate(ok) if not good]
        index = bad[-1] + 1 if bad else 0
        lowest = max(lowest, float(THRESHOLDS[index]) if index < len(THRESHOLDS) else 0.95)
    return lowest


def evaluate(
    model: LocatorNet, images, pixels, visible, threshold: float = 0.5
) -> dict[str, float]:
    """Detection rate, false positives and pixel error (median, p95) over a labelled set."""
    found, presence = readings(model, images)
    said = presence >= threshold
    error = np.linalg.norm(found - pixels, axis=1)
    hits = said & visible & (error <= 4.0)
    result = {
        "detection_rate": float(hits.sum() / max(visible.sum(), 1)),
        "false_positive_rate": float(
            (said & ~(visible & (error <= 4.0))).sum() / max(len(images), 1)
        ),
    }
    if hits.any():
        result["px_error_median"] = float(np.median(error[hits]))
        result["px_error_p95"] = float(np.percentile(error[hits], 95))
    return result


def train(
    images,
    pixels: np.ndarray,
    visible: np.ndarray,
    config: LocatorTraining = LocatorTraining(),
    progress: Callable[[float, dict], bool | None] | None = None,
) -> tuple[LocatorNet, dict]:
    """A trained network and its history (loss per epoch, seconds). `progress(fraction, info)` is
    called at each epoch's end and at least every `PROGRESS_EVERY_S`; when it answers False the
    training stops with TrainingCancelled."""
    torch.manual_seed(config.seed)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    model = LocatorNet(config.widths)
    n = len(images)
    steps_per_epoch = max(n // config.batch, 1)
    optimiser = torch.optim.AdamW(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    started = time.perf_counter()
    history: dict = {"loss": [], "epochs": 0}
    total_steps = config.epochs * steps_per_epoch
    step = 0
    reported = started
    try:
        for epoch in range(config.epochs):
            model.train()
            order = rng.permutation(n)
            losses = []
            for b in range(steps_per_epoch):
                # The schedule runs on the budget's clock: warm up, then cosine down to 2 %, whether
                # the steps come fast (an idle machine) or slow (a shared one).
                fraction = max(
                    step / total_steps, (time.perf_counter() - started) / config.max_seconds
                )
                if fraction >= 1.0:
                    break
                for group in optimiser.param_groups:
                    group["lr"] = _learning_rate(config.lr, fraction)
                index = np.sort(order[b * config.batch : (b + 1) * config.batch])
                losses.append(_step(model, optimiser, images, pixels, visible, index, config, rng))
                step += 1
                if progress is not None and time.perf_counter() - reported >= PROGRESS_EVERY_S:
                    reported = time.perf_counter()
                    _report(
                        progress,
                        fraction,
                        {"epoch": epoch + 1, "step": step, "loss": float(np.mean(losses))},
                    )
            if losses:
                history["loss"].append(float(np.mean(losses)))
                history["epochs"] = epoch + 1
            elapsed = time.perf_counter() - started
            log.info(
                "epoch %d: loss %.4f, %d steps, %.0f s",
                epoch + 1,
                history["loss"][-1] if losses else float("nan"),
                step,
                elapsed,
            )
            done = max(step / total_steps, elapsed / config.max_seconds)
            if progress is not None:
                reported = time.perf_counter()
                _report(
                    progress,
                    min(done, 1.0),
                    {
                        "epoch": epoch + 1,
                        "step": step,
                        "loss": history["loss"][-1] if losses else None,
                    },
                )
            if done >= 1.0:
                break
    finally:
        torch.set_num_threads(previous_threads)
    history["seconds"] = time.perf_counter() - started
    history["steps"] = step
    history["config"] = asdict(config)
    model.eval()
    return model, history


def _report(progress: Callable[[float, dict], bool | None], fraction: float, info: dict) -> None:
    if progress(fraction, info) is False:
        raise TrainingCancelled(f"cancelled after {info['step']} steps")


def crops(images, pixels, visible, index, size: int, on_target: float, rng: np.random.Generator):
    """(images, pixels, visible) of one crop of side `size` per sample, at multiples of the
    network's stride so that cells stay aligned; `on_target` of them hold the visible target."""
    height, width = images.shape[1:3]
    if not size or size >= min(height, width):
        return np.ascontiguousarray(images[index]), pixels[index], visible[index]
    out = np.empty((len(index), size, size, 3), np.uint8)
    px = pixels[index] - 0.0
    seen = np.zeros(len(index), bool)
    for k, i in enumerate(index):
        limits = []
        for axis, extent in ((0, width), (1, height)):
            lo, hi = 0, (extent - size) // 4
            if visible[i] and rng.random() < on_target:
                c = pixels[i, axis]
                lo, hi = (
                    max(lo, int(np.ceil((c + 0.5 - size) / 4))),
                    min(hi, int(np.floor((c + 0.5) / 4))),
                )
            limits.append(4 * int(rng.integers(lo, max(hi, lo) + 1)))
        ox, oy = limits
        out[k] = images[i, oy : oy + size, ox : ox + size]
        px[k] -= (ox, oy)
        seen[k] = visible[i] and -0.5 <= px[k, 0] <= size - 0.5 and -0.5 <= px[k, 1] <= size - 0.5
    return out, px, seen


def _step(model, optimiser, images, pixels, visible, index, config: LocatorTraining, rng) -> float:
    batch, px, seen = crops(images, pixels, visible, index, config.crop, config.crop_on_target, rng)
    heat, offsets, mask = targets(px, seen, (batch.shape[1] // 4, batch.shape[2] // 4))
    out = model(torch.from_numpy(batch))
    heat_t, offsets_t, mask_t = (
        torch.from_numpy(heat),
        torch.from_numpy(offsets),
        torch.from_numpy(mask),
    )
    loss = focal_loss(out[:, 0], heat_t)
    l1 = (torch.abs(out[:, 1:] - offsets_t).sum(dim=1) * mask_t).sum() / mask_t.sum().clamp(min=1.0)
    loss = loss + config.offset_weight * l1
    optimiser.zero_grad(set_to_none=True)
    loss.backward()
    optimiser.step()
    return float(loss.detach())
