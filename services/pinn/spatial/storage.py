"""A spatial PINN on disk: one folder with `model.safetensors` and `model.json`.

`save_spatial` / `load_spatial` write and read the folder: the JSON holds the chain description,
the architecture with the local mode's, the training config, metrics, and the weights' block of
`checkpoint.pack`; loading refuses weights that do not match the JSON (`checkpoint.unpack`) or a
chain that differs from the one the model was trained on (`chain_fingerprint`). Models saved
before the wrist or arm-frame inputs or the local mode existed load as they were. The registry
stores spatial models through these (`Registry.save_spatial`, `registry.LOADERS`).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from services.kinematics.urdf import SerialChain, bundled_chain
from services.pinn import checkpoint
from services.pinn.spatial.local import ARCH_KIND as LOCAL_KIND
from services.pinn.spatial.local import LocalPinn
from services.pinn.spatial.model import ARCH_KIND, SpatialPinn
from services.pinn.spatial.training import SpatialTrainConfig

FORMAT = "pinnbot-spatial-pinn/1"
WEIGHTS = checkpoint.WEIGHTS
META = checkpoint.META


def chain_fingerprint(chain: SerialChain) -> str:
    """sha256 over what the model depends on: joint kinds, origins, axes, limits and the tip."""
    h = hashlib.sha256()
    for j in chain.joints:
        h.update(j.kind.encode())
        h.update(np.round(j.origin, 12).tobytes())
        h.update(np.round(j.axis, 12).tobytes())
        h.update(np.round([j.lower, j.upper], 12).tobytes())
    h.update(np.round(chain.tip_offset, 12).tobytes())
    return h.hexdigest()


def _chain_meta(chain: SerialChain, urdf: str = "") -> dict:
    meta = {
        "name": chain.name,
        "root": chain.root,
        "tip": chain.tip,
        "dof": chain.dof,
        "joint_names": chain.joint_names,
        "lower": [float(v) for v in chain.lower],
        "upper": [float(v) for v in chain.upper],
        "fingerprint": chain_fingerprint(chain),
    }
    if urdf:  # a user's arm: the chain is rebuilt from its text on load (no file on this host)
        meta["urdf"] = urdf
    return meta


def save_spatial(
    model: SpatialPinn,
    directory: Path | str,
    config: SpatialTrainConfig | None = None,
    metrics: dict | None = None,
    urdf: str = "",
) -> Path:
    """Write `model.safetensors` + `model.json` into `directory` (created); the JSON last, so a
    folder with a JSON always has the weights it describes. `urdf`: a user's arm's URDF text,
    kept in the JSON so that the model loads where no file of it is."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights, block = checkpoint.pack(model)
    meta = {
        "format": FORMAT,
        "created": time.time(),
        "chain": _chain_meta(model.chain, urdf),
        "architecture": model.architecture(),
        "config": asdict(config) if config is not None else None,
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
        "weights": block,
    }
    checkpoint.write_atomic(directory / WEIGHTS, weights)
    checkpoint.write_atomic(directory / META, json.dumps(meta, indent=2, sort_keys=True).encode())
    return directory


def load_spatial(
    directory: Path | str, chain: SerialChain | None = None
) -> tuple[SpatialPinn, dict]:
    """The model in `directory` and its JSON; ValueError when anything does not match (weights
    hash, tensor names, shapes, dtypes, non-finite values, or a chain other than the saved one)."""
    directory = Path(directory)
    try:
        meta = json.loads((directory / META).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{directory}: {META} unreadable ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{directory}: {META} is not a {FORMAT} file")
    data = checkpoint.read_weights(directory, str(directory))
    if checkpoint.sha256(data) != (meta.get("weights") or {}).get("sha256"):
        raise ValueError(f"{directory}: {WEIGHTS} does not match the sha256 in {META}")
    try:
        chain_meta, arch = meta["chain"], meta["architecture"]
        kind, local = arch.get("kind"), arch.get("local")
        local_kind = local.get("kind") if local else LOCAL_KIND
        name, fingerprint = chain_meta["name"], chain_meta["fingerprint"]
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{directory}: {META} malformed ({exc!r})") from exc
    if kind != ARCH_KIND:
        raise ValueError(f"{directory}: architecture.kind {kind!r} unknown")
    if local_kind != LOCAL_KIND:
        raise ValueError(f"{directory}: architecture.local.kind {local_kind!r} unknown")
    try:
        chain = chain or _saved_chain(chain_meta, name)
    except ValueError as exc:
        raise ValueError(f"{directory}: {META}'s chain cannot be built: {exc}") from exc
    if chain_fingerprint(chain) != fingerprint:
        raise ValueError(f"{directory}: the model was trained on another chain than {chain.name!r}")
    try:  # a value the constructors refuse (a span of 2, a width of "abc") is a malformed JSON too
        model = SpatialPinn(
            chain,
            int(arch["hidden"]),
            int(arch["layers"]),
            int(arch["heads"]),
            bool(arch["position_only"]),
            bool(arch.get("wrist", False)),  # models saved before these inputs existed lack them
            bool(arch.get("arm_frame", False)),
            float(arch.get("span", 1.0)),
        )
        if local:
            model.local = LocalPinn(
                chain, int(local["hidden"]), int(local["layers"]), bool(local["use_step"]),
                # saved before these were settings: the values they had then
                float(local.get("correction_scale", 0.1 if local["use_step"] else 0.5)),
                float(local.get("step_scale", 1.0)),
            )  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{directory}: {META} malformed ({exc!r})") from exc
    checkpoint.unpack(data, meta.get("weights"), model, str(directory))
    return model, meta


def _saved_chain(chain_meta: dict, name: str) -> SerialChain:
    """The chain a model was saved with: its URDF's (a user's arm), else the bundled arm's."""
    urdf = chain_meta.get("urdf")
    if urdf:
        from services.kinematics.urdf_arm import parse_urdf_arm

        return parse_urdf_arm(urdf, chain_meta.get("tip"), name=name).chain
    return bundled_chain(name)
