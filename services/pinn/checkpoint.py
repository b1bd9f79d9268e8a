"""Weights on disk, for every kind of model: safetensors bytes, their sha256, names, shapes, dtypes.

`pack(module)` gives the bytes to write and the JSON block that describes them; `unpack` checks
bytes read back against that block and against the module they are meant for (hash, tensor
names, shapes, dtypes, finite values) before any of them is used. safetensors: parsing runs no
code. `write_atomic` lands a file under its name only once it is complete on disk.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors
from torch import nn

WEIGHTS = "model.safetensors"
META = "model.json"
DTYPES = {torch.float32: "F32", torch.float64: "F64"}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_bytes(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_atomic(path: Path, data: bytes) -> None:
    """`data` under `path`, through a temporary name: a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.tmp")
    write_bytes(tmp, data)
    os.replace(tmp, path)


def pack(module: nn.Module) -> tuple[bytes, dict]:
    """(safetensors bytes of the module's state, the `weights` block of its JSON)."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    data = save_safetensors(tensors)
    block = {
        "file": WEIGHTS,
        "sha256": sha256(data),
        "tensors": {
            k: {"shape": list(v.shape), "dtype": DTYPES[v.dtype]} for k, v in tensors.items()
        },
    }
    return data, block


def unpack(data: bytes, block: dict, module: nn.Module, where: str) -> None:
    """Check `data` against its JSON `block` and `module`'s own state, then load it into `module`
    (ValueError naming `where` and what did not match; the module is untouched then)."""
    block = block if isinstance(block, dict) else {}
    if sha256(data) != block.get("sha256"):
        raise ValueError(f"{where}: {WEIGHTS} does not match the sha256 in {META}")
    try:
        tensors = load_safetensors(data)
    except Exception as exc:  # safetensors raises its own error types on a malformed header
        raise ValueError(f"{where}: {WEIGHTS} is not a safetensors file ({exc})") from exc
    want = module.state_dict()
    declared = block.get("tensors") or {}
    if set(tensors) != set(want) or set(declared) != set(want):
        raise ValueError(
            f"{where}: tensor names {sorted(tensors)} do not match the architecture {sorted(want)}"
        )
    for name, ref in want.items():
        got = tensors[name]
        spec = declared[name] if isinstance(declared[name], dict) else {}
        if tuple(got.shape) != tuple(ref.shape) or list(got.shape) != list(spec.get("shape", [])):
            raise ValueError(
                f"{where}: tensor {name} has shape {tuple(got.shape)}, expected {tuple(ref.shape)}"
            )
        if got.dtype != ref.dtype or spec.get("dtype") != DTYPES.get(ref.dtype):
            raise ValueError(f"{where}: tensor {name} has dtype {got.dtype}, expected {ref.dtype}")
        if not torch.isfinite(got).all():
            raise ValueError(f"{where}: tensor {name} holds non-finite values")
    module.load_state_dict(tensors, strict=True)
    module.eval()


def read_weights(directory: Path, where: str) -> bytes:
    try:
        return (Path(directory) / WEIGHTS).read_bytes()
    except OSError as exc:
        raise ValueError(f"{where}: weights unreadable ({exc})") from exc
