"""`python -m services.perception train`: the default CNN locator, from nothing to stored.

Renders the training set (`dataset`, cached under `out/perception/` by its config) unless
`--dataset` names one, trains within `--seconds`, sets the presence threshold on held-out sets of
each scene kind, checks it on a mixed one, and stores it (weights, ONNX export, JSON) as the
current locator under `<data_dir>/locators/` (`locator_job`, as the gateway's `POST /train` with
`locator` does). Runs at nice 10 with at most `--threads` torch threads: the cores are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from pydantic import ValidationError

from services.common.messages import LocatorTrainConfig
from services.perception import locator_job
from services.perception.config import PerceptionSettings


def main(argv: list[str], settings: PerceptionSettings) -> int:
    default = LocatorTrainConfig()
    parser = argparse.ArgumentParser(
        prog="python -m services.perception train", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--dataset", type=Path, help="a set written by services.perception.dataset")
    parser.add_argument(
        "--n", type=int, default=default.n_images, help="images to render when no --dataset"
    )
    parser.add_argument("--scenario", choices=("mixed", "objects"), default=default.scenario)
    parser.add_argument("--seed", type=int, default=default.seed)
    parser.add_argument(
        "--seconds", type=float, default=default.seconds, help="training budget (wall clock)"
    )
    parser.add_argument("--epochs", type=int, default=default.epochs)
    parser.add_argument("--batch", type=int, default=default.batch)
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (2 at most); on a loaded machine 2 ran 4× slower than 1",
    )
    parser.add_argument("--cache", type=Path, default=Path("out/perception"))
    parser.add_argument(
        "--calibration",
        type=int,
        default=default.n_calibration,
        help="held-out images per scene kind that set the presence threshold",
    )
    parser.add_argument(
        "--check", type=int, default=default.n_check, help="held-out images that check it"
    )
    args = parser.parse_args(argv)
    # The export at the end needs the onnx package: without it, say so now, not after minutes
    # of training.
    missing = locator_job.onnx_missing()
    if missing:
        print(f"python -m services.perception train: {missing}", file=sys.stderr)
        return 2
    try:
        config = LocatorTrainConfig(
            target_shape=settings.target_shape,
            scenario=args.scenario,
            n_images=args.n,
            seed=args.seed,
            seconds=args.seconds,
            epochs=args.epochs,
            batch=args.batch,
            n_calibration=args.calibration,
            n_check=args.check,
        )
    except ValidationError as exc:
        print(f"python -m services.perception train: {exc}", file=sys.stderr)
        return 2
    if os.nice(0) < 10:
        os.nice(10 - os.nice(0))

    due = locator_job.ProgressThrottle()

    def progress(fraction: float, info: dict) -> None:
        if due(fraction, info):
            print(json.dumps({"progress": round(fraction, 3), **info}), flush=True)

    locator_id, metrics = locator_job.run(
        config,
        settings.locators(),
        args.cache,
        threads=args.threads,
        dataset_path=args.dataset,
        progress=progress,
    )
    print(json.dumps({"locator_id": locator_id, "root": str(settings.locators()), **metrics}))
    return 0
