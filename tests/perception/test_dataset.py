"""The rendered training sets: labels from the sim's ground truth, reproducible from the seed."""

import numpy as np
import pytest

from services.perception.dataset import DatasetConfig, SceneSampler, generate, load, write
from services.perception.locator import Locator


def test_the_label_is_where_the_colour_blob_centroid_is_on_the_plain_scene():
    images, pixels, visible, _ = generate(DatasetConfig(n=12, seed=3, scenario="plain"))
    assert visible.all()
    locator = Locator()
    for image, pixel in zip(images, pixels):
        blobs = locator.locate(image)
        assert len(blobs) == 1 and np.hypot(*(np.array(blobs[0].pixel) - pixel)) < 0.25


def test_a_set_is_reproducible_from_its_seed_and_written_loadable(tmp_path):
    config = DatasetConfig(n=6, seed=5, scenario="distractors")
    first = generate(config)
    again = generate(config)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    other = generate(DatasetConfig(n=6, seed=6, scenario="distractors"))
    assert not np.array_equal(first[0], other[0])
    write(config, tmp_path / "set")
    images, pixels, _visible, _positions, intrinsics = load(tmp_path / "set")
    assert (
        np.array_equal(images, first[0])
        and np.array_equal(pixels, first[1])
        and intrinsics["width"] == 128
    )


def test_absent_and_partial_scenarios_label_visibility():
    _, _, visible, _ = generate(DatasetConfig(n=6, seed=1, scenario="absent"))
    assert not visible.any()
    _, pixels, visible, _ = generate(DatasetConfig(n=6, seed=1, scenario="partial"))
    border = np.minimum(pixels + 0.5, 127.5 - pixels).min(axis=1)
    assert visible.all() and (border < 7.5).all()


def test_an_unknown_scenario_is_refused():
    with pytest.raises(ValueError, match="scenario"):
        SceneSampler(DatasetConfig(scenario="fog"))
