"""`python -m services.perception train`: the default CNN locator, from nothing to stored.

Renders the training set (`dataset`, cached under `out/perception/` by its config) unless
`--dataset` names one, trains within `--seconds`, checks it on a held-out mixed set, and stores
it (weights, ONNX export, JSON) as the current locator under `<data_dir>/locators/`. Runs at
nice 10 with at most `--threads` torch threads: the machine's cores are shared.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from services.perception import dataset, store
from services.perception.config import PerceptionSettings
from services.perception.training import LocatorTraining, calibrate, evaluate, train


def training_set(config: dataset.DatasetConfig, cache: Path) -> Path:
    """The folder of `config`'s rendered set, rendered now unless the cache already holds it."""
    path = cache / f"train-{config.target_shape}-n{config.n}-s{config.seed}"
    try:
        done = json.loads((path / "config.json").read_text())
        if all(done.get(k) == (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()):
            return path
    except (OSError, ValueError):
        pass
    print(json.dumps({"rendering": asdict(config), "into": str(path)}), flush=True)
    dataset.write(config, path)
    return path


def main(argv: list[str], settings: PerceptionSettings) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.perception train", description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", type=Path, help="a set written by services.perception.dataset")
    parser.add_argument("--n", type=int, default=24000, help="images to render when no --dataset")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seconds", type=float, default=540.0, help="training budget (wall clock)")
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (2 at most); on a loaded machine 2 ran 4× slower than 1")
    parser.add_argument("--cache", type=Path, default=Path("out/perception"))
    parser.add_argument("--val", type=int, default=2000, help="held-out images: half set the presence threshold, half check it")
    args = parser.parse_args(argv)
    # The export at the end needs the onnx package, which the container image leaves out (an
    # offline tool, requirements.txt): say so now, not after minutes of training.
    if importlib.util.find_spec("onnx") is None:
        print("python -m services.perception train: needs the onnx package (pip install onnx==1.23.2, "
              "see requirements.txt) to export the locator", file=sys.stderr)
        return 2
    if os.nice(0) < 10:
        os.nice(10 - os.nice(0))
    shape = settings.target_shape
    path = args.dataset or training_set(dataset.DatasetConfig(n=args.n, seed=args.seed, target_shape=shape), args.cache)
    images, pixels, visible, _, intrinsics = dataset.load(path)
    images = np.ascontiguousarray(images)  # in memory: the batches are random rows
    config = LocatorTraining(
        epochs=args.epochs, batch=args.batch, max_seconds=args.seconds, threads=min(args.threads, 2), seed=args.seed
    )

    def progress(fraction: float, info: dict) -> None:
        print(json.dumps({"progress": round(fraction, 3), **info}), flush=True)

    model, history = train(images, pixels, visible, config, progress)
    held_out = dataset.DatasetConfig(n=args.val, seed=args.seed + 1_000_003, target_shape=shape, texture_seeds=(100, 108))
    val_images, val_pixels, val_visible, _ = dataset.generate(held_out)
    # The presence threshold is set on half of the held-out set and checked on the other half.
    half = len(val_images) // 2
    threshold = calibrate(model, val_images[:half], val_pixels[:half], val_visible[:half])
    metrics = {"threshold": threshold, **evaluate(model, val_images[half:], val_pixels[half:], val_visible[half:], threshold)}
    meta = {
        "target_shape": shape,
        "intrinsics": intrinsics,
        "dataset": str(path),
        "training": history,
        "metrics": metrics,
        "threshold": metrics["threshold"],
    }
    locator_id = store.save(settings.locators(), model, meta, int(images.shape[1]))
    print(json.dumps({"locator_id": locator_id, "root": str(settings.locators()), "seconds": round(history["seconds"], 1), **metrics}))
    return 0
