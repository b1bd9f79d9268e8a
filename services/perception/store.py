"""Stored locators, as the PINN models are stored: one folder per locator under
`<data_dir>/locators/`, and `current.json` naming the one perception serves.

    <root>/<locator_id>/model.safetensors   the weights (safetensors: parsing runs no code)
    <root>/<locator_id>/model.onnx          the same network exported for onnxruntime
    <root>/<locator_id>/model.json          architecture, training config, metrics, the sha256 of
                                            both files and the shapes of the weights
    <root>/current.json                     {"locator_id": ...}

The checkpoint helpers (atomic writes, hashes, ids) are the PINN registry's. Loading checks both
files against the JSON and refuses any that does not match it.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from services.perception.cnn import LocatorNet
from services.pinn.registry import _DTYPES, META, WEIGHTS, _sha256, _write_bytes, new_model_id, validate_model_id

FORMAT = "pinnbot-cnn-locator/1"
ONNX = "model.onnx"
CURRENT = "current.json"
TRAIN_COMMAND = "python -m services.perception train"


class NoLocator(LookupError):
    """No locator is stored where perception looks."""


def export_onnx(model: LocatorNet, size: int) -> bytes:
    """The network as ONNX bytes (opset 17), input `image` 1×size×size×3 uint8."""
    import io

    buffer = io.BytesIO()
    example = torch.zeros((1, size, size, 3), dtype=torch.uint8)
    model.eval()
    torch.onnx.export(
        model, (example,), buffer, input_names=["image"], output_names=["maps"], opset_version=17, dynamo=False
    )
    return buffer.getvalue()


def save(root: Path, model: LocatorNet, meta: dict, image_size: int, make_current: bool = True) -> str:
    """Store a trained locator; answers its id (an id like the PINN models')."""
    root.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    weights = save_safetensors(tensors)
    onnx = export_onnx(model, image_size)
    locator_id = new_model_id()
    full = {
        **meta,
        "format": FORMAT,
        "locator_id": locator_id,
        "created": time.time(),
        "architecture": model.architecture(),
        "image_size": image_size,
        "weights": {
            "file": WEIGHTS,
            "sha256": _sha256(weights),
            "tensors": {k: {"shape": list(v.shape), "dtype": _DTYPES.get(v.dtype, str(v.dtype))} for k, v in tensors.items()},
        },
        "onnx": {"file": ONNX, "sha256": _sha256(onnx)},
    }
    tmp = root / f".tmp-{locator_id}"
    tmp.mkdir()
    try:
        _write_bytes(tmp / WEIGHTS, weights)
        _write_bytes(tmp / ONNX, onnx)
        _write_bytes(tmp / META, json.dumps(full, indent=2, sort_keys=True).encode())
        os.replace(tmp, root / locator_id)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if make_current:
        _write_bytes(root / f".{CURRENT}.tmp", json.dumps({"locator_id": locator_id}).encode())
        os.replace(root / f".{CURRENT}.tmp", root / CURRENT)
    return locator_id


def current(root: Path) -> str:
    """The id perception serves; NoLocator when there is none."""
    try:
        locator_id = json.loads((root / CURRENT).read_text())["locator_id"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise NoLocator(f"no CNN locator stored in {root}: run `{TRAIN_COMMAND}`") from exc
    try:
        return validate_model_id(locator_id)
    except KeyError as exc:
        raise ValueError(f"{root / CURRENT}: {exc}") from None


def load(root: Path, locator_id: str | None = None) -> tuple[LocatorNet, dict, bytes]:
    """(torch network, its JSON, its checked ONNX bytes); ValueError on any mismatch."""
    locator_id = locator_id or current(root)
    folder = root / validate_model_id(locator_id)
    try:
        meta = json.loads((folder / META).read_text())
        weights, onnx = (folder / WEIGHTS).read_bytes(), (folder / ONNX).read_bytes()
    except (OSError, ValueError) as exc:
        raise ValueError(f"locator {locator_id}: unreadable ({exc})") from exc
    if meta.get("format") != FORMAT or meta.get("locator_id") != locator_id:
        raise ValueError(f"locator {locator_id}: {META} is not a {FORMAT} file for this id")
    if _sha256(weights) != meta["weights"]["sha256"]:
        raise ValueError(f"locator {locator_id}: {WEIGHTS} does not match the sha256 in {META}")
    if _sha256(onnx) != meta["onnx"]["sha256"]:
        raise ValueError(f"locator {locator_id}: {ONNX} does not match the sha256 in {META}")
    try:
        tensors = load_safetensors(weights)
        model = LocatorNet(tuple(meta["architecture"]["widths"]))
    except Exception as exc:  # safetensors raises its own error types on a malformed header
        raise ValueError(f"locator {locator_id}: weights or architecture unreadable ({exc})") from exc
    want = model.state_dict()
    declared = meta["weights"]["tensors"]
    if set(tensors) != set(want) or set(declared) != set(want):
        raise ValueError(f"locator {locator_id}: tensor names do not match the architecture")
    for name, ref in want.items():
        if tuple(tensors[name].shape) != tuple(ref.shape) or list(declared[name]["shape"]) != list(ref.shape):
            raise ValueError(f"locator {locator_id}: tensor {name} has shape {tuple(tensors[name].shape)}")
        if tensors[name].dtype.is_floating_point and not torch.isfinite(tensors[name]).all():
            raise ValueError(f"locator {locator_id}: tensor {name} holds non-finite values")
    model.load_state_dict(tensors, strict=True)
    model.eval()
    return model, meta, onnx
