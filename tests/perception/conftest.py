"""A trained CNN locator for the tests that need one, made once per session.

Trained here on a small rendered set (the plain table and light, a sphere of any colour among
cubes and cylinders of any colour: what the loop tests place) in about 610 steps, so that CI
needs nothing stored. `PINNBOT_TEST_LOCATOR_DIR` names a folder of stored locators to use instead
(e.g. `out/data/locators` after `python -m services.perception train`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from services.perception import store
from services.perception.dataset import DatasetConfig, generate, intrinsics_for
from services.perception.training import LocatorTraining, evaluate, train

QUICK_SET = DatasetConfig(n=1200, seed=11, scenario="objects")
QUICK_TRAINING = LocatorTraining(epochs=34, batch=64, max_seconds=120.0, seed=11)
"""34 epochs of 18 batches: about 610 steps, 25-30 s on an idle 2-core machine; the wall-clock
cap only stops a starved run (on a loaded one the steps, not the seconds, make the locator)."""


@pytest.fixture(scope="session")
def cnn_locators(tmp_path_factory) -> Path:
    given = os.environ.get("PINNBOT_TEST_LOCATOR_DIR")
    if given:
        store.current(Path(given))
        return Path(given)
    started = time.perf_counter()
    images, pixels, visible, _ = generate(QUICK_SET)
    rendered = time.perf_counter() - started
    model, history = train(images, pixels, visible, QUICK_TRAINING)
    held_out = generate(DatasetConfig(n=200, seed=12, scenario="objects"))
    metrics = evaluate(model, *held_out[:3])
    root = tmp_path_factory.mktemp("cnn") / "locators"
    meta = {
        "intrinsics": intrinsics_for(QUICK_SET).model_dump(),
        "training": history,
        "metrics": metrics,
    }
    store.save(root, model, meta, QUICK_SET.image_size)
    print(
        f"quick CNN: rendered {rendered:.0f} s, trained {history['seconds']:.0f} s ({history['steps']} steps): {metrics}"
    )
    return root
