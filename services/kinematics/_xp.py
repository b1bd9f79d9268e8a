"""numpy or torch, by the kind of array that came in, without importing torch otherwise."""

from __future__ import annotations

import sys
from types import ModuleType

import numpy as np


def namespace(*arrays: object) -> ModuleType:
    torch = sys.modules.get("torch")
    if torch is not None and any(isinstance(a, torch.Tensor) for a in arrays):
        return torch
    return np


def stack(xp: ModuleType, items: list, axis: int = -1):
    return xp.stack(items, axis) if xp is np else xp.stack(items, dim=axis)


def clip(xp: ModuleType, x, lo, hi):
    return np.clip(x, lo, hi) if xp is np else xp.clamp(x, lo, hi)
