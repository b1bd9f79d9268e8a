"""One checkpoint module for both model families: what is written is read back, and bytes that
do not match their JSON (hash, names, shapes, dtypes, values) are refused before use."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from services.pinn import checkpoint


def net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 4), nn.SiLU(), nn.Linear(4, 2))


def test_packed_weights_load_back_into_the_same_architecture():
    data, block = checkpoint.pack(net())
    assert block["sha256"] == checkpoint.sha256(data) and set(block["tensors"]) == {
        "0.weight",
        "0.bias",
        "2.weight",
        "2.bias",
    }
    target = nn.Sequential(nn.Linear(3, 4), nn.SiLU(), nn.Linear(4, 2))
    checkpoint.unpack(data, block, target, "here")
    for a, b in zip(net().state_dict().values(), target.state_dict().values()):
        assert torch.equal(a, b)


def test_bytes_changed_after_writing_are_refused():
    data, block = checkpoint.pack(net())
    tampered = data[:-1] + bytes([data[-1] ^ 1])
    with pytest.raises(ValueError, match="here: model.safetensors does not match the sha256"):
        checkpoint.unpack(tampered, block, net(), "here")


def test_a_json_that_declares_other_shapes_or_dtypes_is_refused():
    data, block = checkpoint.pack(net())
    bad = copy.deepcopy(block)
    bad["tensors"]["0.weight"]["shape"] = [4, 4]
    with pytest.raises(ValueError, match="tensor 0.weight has shape"):
        checkpoint.unpack(data, bad, net(), "m")
    bad = copy.deepcopy(block)
    bad["tensors"]["2.bias"]["dtype"] = "F64"
    with pytest.raises(ValueError, match="tensor 2.bias has dtype"):
        checkpoint.unpack(data, bad, net(), "m")


def test_weights_for_another_architecture_or_with_nan_are_refused_and_the_target_is_untouched():
    data, block = checkpoint.pack(net())
    other = nn.Sequential(nn.Linear(3, 5), nn.SiLU(), nn.Linear(5, 2))
    before = {k: v.clone() for k, v in other.state_dict().items()}
    with pytest.raises(ValueError, match="has shape"):
        checkpoint.unpack(data, {**block, "tensors": {**block["tensors"]}}, other, "m")
    assert all(torch.equal(before[k], v) for k, v in other.state_dict().items())
    broken = net()
    with torch.no_grad():
        broken[0].bias[0] = float("nan")
    data, block = checkpoint.pack(broken)
    with pytest.raises(ValueError, match="non-finite"):
        checkpoint.unpack(data, block, net(), "m")
