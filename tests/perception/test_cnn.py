"""The CNN locator's pieces: readout, training targets, storage checked on load, the runtimes,
and the service's exit when no locator is stored."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from services.perception import store
from services.perception.cnn import STRIDE, LocatorNet, read_out, read_out_batch, targets
from services.perception.cnn_locator import CnnLocator
from tests.conftest import ROOT


def test_readout_is_the_peak_cell_plus_its_offset():
    maps = np.full((3, 32, 32), -8.0, np.float32)
    maps[1:] = 0.0
    maps[0, 10, 20], maps[1, 10, 20], maps[2, 10, 20] = 3.0, 0.25, -0.4
    reading = read_out(maps)
    assert reading.pixel == pytest.approx((STRIDE * 20.25 + 1.5, STRIDE * 9.6 + 1.5))
    assert reading.presence == pytest.approx(1 / (1 + np.exp(-3.0)))
    pixels, presence = read_out_batch(torch.from_numpy(maps[None]))
    assert pixels[0].tolist() == pytest.approx(reading.pixel) and float(
        presence[0]
    ) == pytest.approx(reading.presence)


def test_targets_read_out_to_the_true_pixel_from_any_of_the_3x3_cells():
    pixel = np.array([[50.3, 77.9]])
    heat, offsets, mask = targets(pixel, np.array([True]), (32, 32))
    i, j = np.unravel_index(np.argmax(heat[0]), heat[0].shape)
    assert heat[0, i, j] == 1.0 and mask[0].sum() == 9
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            maps = np.full((3, 32, 32), -5.0, np.float32)
            maps[0, i + di, j + dj] = 5.0
            maps[1:, :, :] = offsets[0]
            assert read_out(maps).pixel == pytest.approx(tuple(pixel[0]), abs=1e-4)
    empty, _, no_mask = targets(pixel, np.array([False]), (32, 32))
    assert empty.max() == 0.0 and no_mask.sum() == 0


def stored(tmp_path):
    torch.manual_seed(0)
    model = LocatorNet().eval()
    root = tmp_path / "locators"
    locator_id = store.save(root, model, {"intrinsics": {"fx": 110.85, "depth": 0.3}}, 128)
    return root, locator_id, model


def test_a_stored_locator_loads_and_both_runtimes_answer_the_same(tmp_path):
    root, locator_id, model = stored(tmp_path)
    assert store.current(root) == locator_id
    loaded, meta, _ = store.load(root)
    image = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    with torch.inference_mode():
        want = model(torch.from_numpy(image[None])).numpy()[0]
        assert np.allclose(loaded(torch.from_numpy(image[None])).numpy()[0], want, atol=1e-5)
    onnx, torch_rt = CnnLocator(root), CnnLocator(root, runtime="torch")
    assert np.allclose(onnx.maps(image), want, atol=1e-3) and np.allclose(
        torch_rt.maps(image), want, atol=1e-5
    )
    assert meta["image_size"] == 128 and onnx.locator_id == locator_id


@pytest.mark.parametrize("victim", ["model.safetensors", "model.onnx"])
def test_a_tampered_locator_is_refused(tmp_path, victim):
    root, locator_id, _ = stored(tmp_path)
    path = root / locator_id / victim
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256"):
        store.load(root)


def test_no_stored_locator_is_a_lookup_error_naming_the_train_command(tmp_path):
    with pytest.raises(LookupError, match="python -m services.perception train"):
        store.current(tmp_path / "locators")
    (tmp_path / "locators").mkdir()
    (tmp_path / "locators" / "current.json").write_text(json.dumps({"locator_id": "../../etc"}))
    with pytest.raises(ValueError):
        store.current(tmp_path / "locators")


@pytest.mark.e2e
def test_the_service_with_cnn_and_no_stored_locator_exits_2_with_one_line(tmp_path):
    env = {
        **os.environ,
        "PINNBOT_PERCEPTION_LOCATOR": "cnn",
        "PINNBOT_DATA_DIR": str(tmp_path),
        "PYTHONPATH": str(ROOT),
    }
    done = subprocess.run(
        [sys.executable, "-m", "services.perception"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        check=False,
    )
    assert done.returncode == 2
    lines = [
        line
        for line in done.stderr.splitlines()
        if line.strip() and not line.startswith(("argv", "pybullet"))
    ]
    assert len(lines) == 1 and "python -m services.perception train" in lines[0], done.stderr


def test_train_without_onnx_exits_2_before_rendering_anything(tmp_path, monkeypatch, capsys):
    # An environment without onnx (a venv of the services' runtime only): the export at the end of
    # a training would fail, so the command stops first, naming the package.
    from services.perception import train_cli
    from services.perception.config import PerceptionSettings

    monkeypatch.setitem(sys.modules, "onnx", None)
    cache = tmp_path / "cache"
    assert (
        train_cli.main(["--cache", str(cache), "--n", "10"], PerceptionSettings(data_dir=tmp_path))
        == 2
    )
    assert "onnx" in capsys.readouterr().err
    assert not cache.exists() and not (tmp_path / "locators").exists()


def test_the_threshold_is_the_lowest_at_which_every_scene_kind_keeps_its_false_reports(monkeypatch):
    # Two held-out sets of 100: on "easy" no false report; on "hard" 3 images have one, of
    # presence 0.6, 0.7 and 0.8. At ≤ 1 % per set only a threshold above 0.7 leaves one.
    from services.perception import training

    hard = np.zeros(100)
    hard[:3] = (0.6, 0.7, 0.8)
    wrong = {"easy": np.zeros(100), "hard": hard}
    monkeypatch.setattr(
        training, "false_presence", lambda model, images, pixels, visible, separation: wrong[images]
    )
    sets = {name: (name, None, None) for name in wrong}
    assert 0.7 < training.calibrate_sets(None, sets, max_false=0.01) <= 0.7125
    assert (
        training.calibrate_sets(None, {"easy": sets["easy"]}, max_false=0.01)
        == training.THRESHOLDS[0]
    )
    wrong["hard"] = np.full(
        100, 0.99
    )  # no threshold of the grid keeps this set: the highest it allows
    assert training.calibrate_sets(None, {"hard": sets["hard"]}, max_false=0.01) == 0.95


def test_every_peak_over_the_threshold_is_read_out_once_strongest_first():
    from services.perception.readout import read_out_all

    maps = np.zeros((3, 32, 32), np.float32)
    maps[0] = -8.0
    maps[0, 5, 5], maps[0, 5, 6] = 3.0, 2.0  # one object: its peak and a shoulder
    maps[0, 5, 8] = (
        1.0  # a second local maximum 3 cells (12 px) from it: the same object's at 15 px
    )
    maps[0, 20, 20], maps[1, 20, 20] = 1.5, 0.25  # another object
    maps[0, 30, 2] = -1.0  # under the threshold
    found = read_out_all(maps, threshold=0.5, separation_px=11.0)
    assert [r.pixel for r in found] == [(21.5, 21.5), (82.5, 81.5), (33.5, 21.5)]
    assert [round(r.presence, 3) for r in found] == [0.953, 0.818, 0.731]
    assert len(read_out_all(maps, threshold=0.5, separation_px=15.0)) == 2
    assert read_out_all(maps, threshold=0.99, separation_px=11.0) == []


def test_a_camouflaged_texture_colour_is_one_the_texture_is_made_of():
    from services.sim_robot.scene import texture_colours, texture_image

    image = texture_image("checker", 5, size=64)
    a, b = texture_colours(5)
    assert {tuple(c) for c in image.reshape(-1, 3)} == {
        tuple((a * 255).astype(np.uint8)),
        tuple((b * 255).astype(np.uint8)),
    }
