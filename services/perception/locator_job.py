"""A CNN locator from nothing to stored: render (or reuse) the set, train, calibrate, store.

One path for both ways a locator is made: `python -m services.perception train` and the pinn
service's training worker (`POST /train` with `locator`). No Zenoh here: the caller reports the
progress (`progress(fraction, info)`, False to cancel) and publishes the result.

The presence threshold is set on held-out sets of each scene kind (plain, other light,
distractors, textured table, partly out of view, no target: the training's own varieties), with
table textures none of training's nor the benchmark's: the lowest at which each set has at most
`MAX_FALSE` false reports. A mixed held-out set then checks it (the stored metrics).
"""

from __future__ import annotations

import importlib.util
import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from services.common.messages import LocatorTrainConfig
from services.perception import dataset, store
from services.perception.readout import SEPARATION_RADII
from services.perception.training import LocatorTraining, calibrate_sets, evaluate, train

log = logging.getLogger(__name__)

MAX_FALSE = 0.005
"""False reports allowed per calibration set at the chosen threshold (the issue allows 1 %)."""
CALIBRATION_TEXTURES = (200, 216)
"""Table texture seeds of the held-out sets: training has 0-48, `bench.perception` 100-116."""
CALIBRATION_SCENES = {
    "mixed": ("plain", "light", "distractors", "texture", "partial", "absent"),
    "objects": ("plain", "distractors", "partial", "absent"),
}
MS_PER_IMAGE = 12.0
"""Rendering cost (measured: 12 ms per 128×128 image on one core), for the progress's weights."""
ProgressFn = Callable[[float, dict], bool | None]


class Cancelled(Exception):
    """`progress` answered False."""


class ProgressThrottle:
    """When a progress report is worth passing on: at each percent, at each phase's start, and
    (with `every_s`) at least that often between them. `run` reports every half second, so that
    a cancel lands within one; its callers show far fewer lines than that."""

    def __init__(self, every_s: float | None = None) -> None:
        self.every_s = every_s
        self._fraction, self._at, self._phase = -1.0, 0.0, None

    def __call__(self, fraction: float, info: dict) -> bool:
        now = time.monotonic()
        due = (
            fraction >= self._fraction + 0.01
            or info.get("phase") != self._phase
            or (self.every_s is not None and now - self._at >= self.every_s)
        )
        if due:
            self._fraction, self._at, self._phase = fraction, now, info.get("phase")
        return due


def onnx_missing() -> str | None:
    """Why the export would fail (an environment without the onnx package), or None."""
    if importlib.util.find_spec("onnx") is None:
        return "needs the onnx package (pip install onnx==1.23.2, see requirements.txt) to export the locator"
    return None


def training_set(
    config: dataset.DatasetConfig,
    cache: Path,
    progress: Callable[[int, int], bool | None] | None = None,
) -> Path:
    """The folder of `config`'s rendered set, rendered now unless the cache already holds it."""
    path = cache / _cached_name(config)
    try:
        done = json.loads((path / "config.json").read_text())
        if all(
            done.get(k) == (list(v) if isinstance(v, tuple) else v)
            for k, v in asdict(config).items()
        ):
            return path
    except (OSError, ValueError):
        pass
    log.info("rendering %d images into %s", config.n, path)
    dataset.write(config, path, progress=progress)
    return path


class _Phases:
    """Maps each phase's own 0..1 to the job's, weighted by its expected seconds."""

    def __init__(self, progress: ProgressFn | None, seconds: dict[str, float]) -> None:
        self.progress, self.seconds = progress, seconds
        self.total = max(sum(seconds.values()), 1e-9)

    def report(self, phase: str, fraction: float, **info) -> bool:
        names = list(self.seconds)
        before = sum(self.seconds[name] for name in names[: names.index(phase)])
        overall = min(
            1.0, (before + self.seconds[phase] * min(max(fraction, 0.0), 1.0)) / self.total
        )
        if self.progress is not None and self.progress(overall, {"phase": phase, **info}) is False:
            raise Cancelled(f"cancelled while {phase}")
        return True


def run(
    config: LocatorTrainConfig,
    root: Path,
    cache: Path,
    *,
    make_current: bool = True,
    threads: int = 1,
    dataset_path: Path | None = None,
    progress: ProgressFn | None = None,
) -> tuple[str, dict]:
    """Train and store one locator; (its id, its metrics). Cancelled when `progress` says so;
    RuntimeError when the export cannot be done (checked before any work)."""
    missing = onnx_missing()
    if missing:
        raise RuntimeError(missing)
    shape = config.target_shape
    train_set = dataset.DatasetConfig(
        n=config.n_images, seed=config.seed, scenario=config.scenario, target_shape=shape
    )
    scenes = CALIBRATION_SCENES[config.scenario]
    cached = dataset_path is not None or (cache / _cached_name(train_set) / "config.json").exists()
    phases = _Phases(
        progress,
        {
            "rendering": 0.0 if cached else config.n_images * MS_PER_IMAGE / 1000,
            "training": config.seconds,
            "calibrating": (len(scenes) * config.n_calibration + config.n_check)
            * MS_PER_IMAGE
            / 1000,
        },
    )
    path = dataset_path or training_set(
        train_set, cache, lambda done, total: phases.report("rendering", done / total, images=done)
    )
    images, pixels, visible, _, intrinsics = dataset.load(path)
    images = np.ascontiguousarray(images)  # in memory: the batches are random rows
    training = LocatorTraining(
        epochs=config.epochs,
        batch=config.batch,
        max_seconds=config.seconds,
        threads=min(threads, 2),
        seed=config.seed,
    )
    model, history = train(
        images, pixels, visible, training, lambda f, info: phases.report("training", f, **info)
    )
    threshold, metrics = _calibrate(model, config, scenes, phases)
    meta = {
        "target_shape": shape,
        "intrinsics": intrinsics,
        "dataset": str(path),
        "training": history,
        "metrics": metrics,
        "threshold": threshold,
    }
    locator_id = store.save(root, model, meta, int(images.shape[1]), make_current=make_current)
    return locator_id, {
        "seconds": float(history["seconds"]),
        "steps": float(history["steps"]),
        **metrics,
    }


def _radius_px(config: LocatorTrainConfig) -> float:
    """The objects' radius in the training camera's pixels (what perception's locator uses)."""
    k = dataset.intrinsics_for(dataset.DatasetConfig(image_size=128))
    return dataset.SimRobotSettings().object_radius_m * k.fx / k.depth


def _cached_name(config: dataset.DatasetConfig) -> str:
    return f"train-{config.target_shape}-{config.scenario}-n{config.n}-s{config.seed}"


def _calibrate(
    model, config: LocatorTrainConfig, scenes: tuple[str, ...], phases: _Phases
) -> tuple[float, dict]:
    """(threshold, metrics): the threshold from the per-scene sets, checked on a mixed one."""
    n_all = len(scenes) * config.n_calibration + config.n_check
    rendered = 0
    sets = {}
    for i, scene in enumerate(scenes):
        held_out = dataset.DatasetConfig(
            n=config.n_calibration,
            seed=config.seed + 1_000_003 + i,
            scenario=scene,
            target_shape=config.target_shape,
            texture_seeds=CALIBRATION_TEXTURES,
        )
        sets[scene] = dataset.generate(held_out)[:3]
        rendered += config.n_calibration
        phases.report("calibrating", rendered / n_all, scene=scene)
    started = time.perf_counter()
    threshold = calibrate_sets(model, sets, MAX_FALSE, SEPARATION_RADII * _radius_px(config))
    check = dataset.DatasetConfig(
        n=config.n_check,
        seed=config.seed + 2_000_003,
        scenario=config.scenario,
        target_shape=config.target_shape,
        texture_seeds=CALIBRATION_TEXTURES,
    )
    metrics = {"threshold": threshold, **evaluate(model, *dataset.generate(check)[:3], threshold)}
    log.info(
        "threshold %.4f (%.1f s); check: %s", threshold, time.perf_counter() - started, metrics
    )
    phases.report("calibrating", 1.0)
    return threshold, metrics
