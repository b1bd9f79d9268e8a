"""The model registry: round trip, deployments, plots, and refusal of tampered or mismatched files."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest
import torch

from services.common.messages import LineDataset, TrainConfig
from services.kinematics.planar2r import Planar2R
from services.pinn.planar import PinnIK
from services.pinn.registry import Registry

CONFIG = TrainConfig(
    robot={"link_lengths": [0.6, 0.3]}, dataset=LineDataset(), hidden=16, layers=2, epochs=10
)
PNG = b"\x89PNG\r\n\x1a\nnot really"


def make_model(seed: int = 0, hidden: int = 16) -> PinnIK:
    torch.manual_seed(seed)
    return PinnIK(Planar2R(0.6, 0.3), hidden=hidden, layers=2, branches=(1,))


@pytest.fixture
def registry(tmp_path: Path) -> Registry:
    return Registry(tmp_path / "models")


def test_round_trip_gives_the_same_model(registry: Registry) -> None:
    model = make_model()
    model_id = registry.save(model, CONFIG, {"rmse_deg": 0.05}, {"loss.png": PNG})
    loaded = registry.load(model_id)
    assert loaded.arm == model.arm and loaded.architecture() == model.architecture()
    x = torch.tensor([[0.5, 0.2], [-0.3, 0.6]], dtype=torch.float64)
    torch.testing.assert_close(loaded.predict_world(x), model.predict_world(x), rtol=0, atol=0)
    info = registry.list()[0]
    assert info.model_id == model_id and info.metrics == {"rmse_deg": 0.05}
    assert info.robot.link_lengths == [0.6, 0.3] and info.config["hidden"] == 16
    assert registry.plot_path(model_id, "loss.png").read_bytes() == PNG
    assert not [p for p in registry.root.iterdir() if p.name.startswith(".")], (
        "temporary files left behind"
    )


def test_loading_runs_no_pickle(registry: Registry, monkeypatch: pytest.MonkeyPatch) -> None:
    model_id = registry.save(make_model(), CONFIG, {})

    def forbidden(*a, **k):
        raise AssertionError("pickle used")

    monkeypatch.setattr(torch, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "load", forbidden)
    assert isinstance(registry.load(model_id), PinnIK)


def test_list_is_newest_first_and_deployments_persist(registry: Registry, tmp_path: Path) -> None:
    ids = [registry.save(make_model(i), CONFIG, {"i": float(i)}) for i in range(3)]
    assert [m.model_id for m in registry.list()] == ids[::-1]
    assert registry.deployed("arm0") is None
    registry.deploy("arm0", ids[1])
    registry.deploy("arm1", ids[2])
    again = Registry(tmp_path / "models")
    assert again.deployed("arm0") == ids[1] and again.deployed("arm1") == ids[2]
    assert again.deployments() == {"arm0": ids[1], "arm1": ids[2]}
    assert [m.deployed for m in again.list()] == [True, True, False]
    with pytest.raises(KeyError):
        registry.deploy("arm0", "m-20250101T000000000000Z-deadbeef")
    with pytest.raises(ValueError):
        registry.deploy("../arm", ids[0])
    assert again.deployed("arm0") == ids[1]


@pytest.mark.parametrize(
    "bad", ["", "../models", "m-1", "/etc/passwd", "m-20250101T000000000000Z-DEADBEEF", None, 3]
)
def test_ids_are_validated_never_paths(registry: Registry, bad) -> None:
    with pytest.raises(KeyError):
        registry.load(bad)


def test_unknown_id_is_a_key_error(registry: Registry) -> None:
    with pytest.raises(KeyError):
        registry.load("m-20250101T000000000000Z-deadbeef")


def test_plot_names_are_validated(registry: Registry) -> None:
    model_id = registry.save(make_model(), CONFIG, {}, {"loss.png": PNG})
    for name in ("model.json", "../deployments.json", "missing.png", ".hidden.png", "a/b.png"):
        with pytest.raises(KeyError):
            registry.plot_path(model_id, name)
    with pytest.raises(ValueError):
        registry.save(make_model(), CONFIG, {}, {"../evil.png": PNG})


def test_tampered_weights_are_rejected(registry: Registry) -> None:
    model_id = registry.save(make_model(), CONFIG, {})
    weights = registry.root / model_id / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0x01  # one bit of one weight
    weights.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256"):
        registry.load(model_id)


def _rewrite_meta(registry: Registry, model_id: str, edit) -> None:
    path = registry.root / model_id / "model.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def test_weights_that_do_not_match_the_json_are_rejected(registry: Registry) -> None:
    import hashlib

    from safetensors.torch import save

    # another architecture's weights with a matching hash: the shapes give it away
    model_id = registry.save(make_model(), CONFIG, {})
    other = save({k: v.contiguous() for k, v in make_model(hidden=8).state_dict().items()})
    (registry.root / model_id / "model.safetensors").write_bytes(other)
    _rewrite_meta(
        registry, model_id, lambda m: m["weights"].update(sha256=hashlib.sha256(other).hexdigest())
    )
    with pytest.raises(ValueError, match="shape"):
        registry.load(model_id)

    # the JSON claims another network size than the weights hold
    model_id = registry.save(make_model(), CONFIG, {})
    _rewrite_meta(registry, model_id, lambda m: m["architecture"].update(hidden=32))
    with pytest.raises(ValueError):
        registry.load(model_id)

    # not a safetensors file at all, hash updated to match
    model_id = registry.save(make_model(), CONFIG, {})
    junk = pickle.dumps({"not": "weights"})
    (registry.root / model_id / "model.safetensors").write_bytes(junk)
    _rewrite_meta(
        registry, model_id, lambda m: m["weights"].update(sha256=hashlib.sha256(junk).hexdigest())
    )
    with pytest.raises(ValueError):
        registry.load(model_id)

    # a JSON that is not JSON, or names another model
    model_id = registry.save(make_model(), CONFIG, {})
    _rewrite_meta(
        registry, model_id, lambda m: m.update(model_id="m-20250101T000000000000Z-deadbeef")
    )
    with pytest.raises(ValueError):
        registry.load(model_id)
    (registry.root / model_id / "model.json").write_text("{not json")
    with pytest.raises(ValueError):
        registry.load(model_id)
    assert model_id not in [m.model_id for m in registry.list()]


def test_a_half_written_model_is_invisible(registry: Registry) -> None:
    (registry.root / ".tmp-m-20250101T000000000000Z-deadbeef").mkdir()
    (registry.root / ".tmp-m-20250101T000000000000Z-deadbeef" / "model.safetensors").write_bytes(
        b"x"
    )
    assert registry.list() == []
