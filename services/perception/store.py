"""Stored locators, as the PINN models are stored: one folder per locator under
`<data_dir>/locators/`, and `current.json` naming the one perception serves.

    <root>/<locator_id>/model.safetensors   the weights (safetensors: parsing runs no code)
    <root>/<locator_id>/model.onnx          the same network exported for onnxruntime
    <root>/<locator_id>/model.json          architecture, training config, metrics, the sha256 of
                                            both files and the shapes of the weights
    <root>/current.json                     {"locator_id": ...}

The checkpoint helpers (atomic writes, hashes, ids) are the PINN registry's. Loading checks both
files against the JSON and refuses any that does not match it. `verified` does so without torch
(the served runtime, onnxruntime, needs none: perception then maps no libtorch); `save` and
`load` (the torch network) import it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np

FORMAT = "pinnbot-cnn-locator/1"
WEIGHTS = "model.safetensors"
META = "model.json"
ONNX = "model.onnx"
LOCATOR_ID = re.compile(r"^m-\d{8}T\d{12}Z-[0-9a-f]{8}$")
"""The PINN registry's model ids (`services.pinn.registry.new_model_id` makes them)."""
CURRENT = "current.json"
TRAIN_COMMAND = "python -m services.perception train"


class NoLocator(LookupError):
    """No locator is stored where perception looks."""


def validate_locator_id(locator_id: object) -> str:
    if not isinstance(locator_id, str) or not LOCATOR_ID.match(locator_id):
        raise ValueError(f"locator_id: not a locator id: {locator_id!r}")
    return locator_id


def export_onnx(model, size: int) -> bytes:
    """The network as ONNX bytes (opset 17), input `image` 1×size×size×3 uint8."""
    import io

    import torch

    buffer = io.BytesIO()
    example = torch.zeros((1, size, size, 3), dtype=torch.uint8)
    model.eval()
    torch.onnx.export(
        model,
        (example,),
        buffer,
        input_names=["image"],
        output_names=["maps"],
        opset_version=17,
        dynamo=False,
    )
    return buffer.getvalue()


def save(root: Path, model, meta: dict, image_size: int, make_current: bool = True) -> str:
    """Store a trained locator (a `cnn.LocatorNet`); answers its id (an id like the PINN models')."""
    from safetensors.torch import save as save_safetensors

    from services.pinn.checkpoint import DTYPES, sha256, write_bytes
    from services.pinn.registry import new_model_id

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
            "sha256": sha256(weights),
            "tensors": {
                k: {"shape": list(v.shape), "dtype": DTYPES.get(v.dtype, str(v.dtype))}
                for k, v in tensors.items()
            },
        },
        "onnx": {"file": ONNX, "sha256": sha256(onnx)},
    }
    tmp = root / f".tmp-{locator_id}"
    tmp.mkdir()
    try:
        write_bytes(tmp / WEIGHTS, weights)
        write_bytes(tmp / ONNX, onnx)
        write_bytes(tmp / META, json.dumps(full, indent=2, sort_keys=True).encode())
        os.replace(tmp, root / locator_id)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if make_current:
        write_bytes(root / f".{CURRENT}.tmp", json.dumps({"locator_id": locator_id}).encode())
        os.replace(root / f".{CURRENT}.tmp", root / CURRENT)
    return locator_id


def current(root: Path) -> str:
    """The id perception serves; NoLocator when there is none."""
    try:
        locator_id = json.loads((root / CURRENT).read_text())["locator_id"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise NoLocator(f"no CNN locator stored in {root}: run `{TRAIN_COMMAND}`") from exc
    try:
        return validate_locator_id(locator_id)
    except ValueError as exc:
        raise ValueError(f"{root / CURRENT}: {exc}") from None


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def verified(root: Path, locator_id: str | None = None) -> tuple[dict, bytes, bytes]:
    """(JSON, weights bytes, ONNX bytes) of a stored locator, both files checked against the
    JSON (hashes; the weights' tensor names, shapes and finiteness); ValueError on a mismatch."""
    from safetensors.numpy import load as load_numpy

    locator_id = locator_id or current(root)
    folder = root / validate_locator_id(locator_id)
    try:
        meta = json.loads((folder / META).read_text())
        weights, onnx = (folder / WEIGHTS).read_bytes(), (folder / ONNX).read_bytes()
    except (OSError, ValueError) as exc:
        raise ValueError(f"locator {locator_id}: unreadable ({exc})") from exc
    if (
        not isinstance(meta, dict)
        or meta.get("format") != FORMAT
        or meta.get("locator_id") != locator_id
    ):
        raise ValueError(f"locator {locator_id}: {META} is not a {FORMAT} file for this id")
    if _sha256(weights) != meta["weights"]["sha256"]:
        raise ValueError(f"locator {locator_id}: {WEIGHTS} does not match the sha256 in {META}")
    if _sha256(onnx) != meta["onnx"]["sha256"]:
        raise ValueError(f"locator {locator_id}: {ONNX} does not match the sha256 in {META}")
    try:
        arrays = load_numpy(weights)
    except Exception as exc:  # safetensors raises its own error types on a malformed header
        raise ValueError(
            f"locator {locator_id}: {WEIGHTS} is not a safetensors file ({exc})"
        ) from exc
    declared = meta["weights"]["tensors"]
    if set(arrays) != set(declared):
        raise ValueError(f"locator {locator_id}: tensor names do not match {META}")
    for name, array in arrays.items():
        if list(array.shape) != list(declared[name]["shape"]):
            raise ValueError(
                f"locator {locator_id}: tensor {name} has shape {array.shape}, {META} says {declared[name]['shape']}"
            )
        if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
            raise ValueError(f"locator {locator_id}: tensor {name} holds non-finite values")
    return meta, weights, onnx


def load(root: Path, locator_id: str | None = None):
    """(torch `cnn.LocatorNet`, its JSON, its checked ONNX bytes); ValueError on any mismatch."""
    from safetensors.torch import load as load_safetensors

    from services.perception.cnn import LocatorNet

    meta, weights, onnx = verified(root, locator_id)
    try:
        model = LocatorNet(tuple(meta["architecture"]["widths"]))
    except Exception as exc:
        raise ValueError(f"locator {meta['locator_id']}: architecture unreadable ({exc})") from exc
    tensors = load_safetensors(weights)
    want = model.state_dict()
    if set(tensors) != set(want) or any(
        tuple(tensors[k].shape) != tuple(v.shape) for k, v in want.items()
    ):
        raise ValueError(f"locator {meta['locator_id']}: the weights do not fit the architecture")
    model.load_state_dict(tensors, strict=True)
    model.eval()
    return model, meta, onnx
