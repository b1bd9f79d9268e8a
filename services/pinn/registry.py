"""The model registry: one folder per model under `root`, and which model each robot serves.

    <root>/<model_id>/model.safetensors   the weights (safetensors: parsing runs no code)
    <root>/<model_id>/model.json          geometry, architecture, training config, metrics,
                                          sha256 and shapes of the weights
    <root>/<model_id>/<plot>.png          the training plots
    <root>/deployments.json               robot id → model id

Every write goes to a temporary name first and lands with `os.replace`, so a reader (or a crash)
never sees half a model or half a deployment table. Several pinn replicas may share one registry:
a model being written is `.tmp-<host>-<pid>-<model_id>` (`tmp_prefix(pid)` names a writer's, so
that a replica sweeps only what its own dead worker left), and the deployment table's
read-modify-write holds an exclusive `flock` on `.deployments.lock`. Model ids are generated here
(`m-<UTC time>-<random hex>`) and validated on every call: an id is never used as a raw path.
Loading checks the weights against the JSON (hash, tensor names, shapes, dtypes) and refuses a
file that does not match it.
"""

from __future__ import annotations

import datetime as dt
import fcntl
import json
import os
import re
import secrets
import shutil
import socket
import threading
import time
from pathlib import Path

from services.common.messages import ROBOT_SPEC, ModelInfo, Planar2RSpec, TrainConfig, UrdfSpec
from services.kinematics.planar2r import Planar2R
from services.pinn import checkpoint, family, spatial
from services.pinn.checkpoint import write_bytes as _write_bytes
from services.pinn.planar import PinnIK

FORMAT = "pinnbot-pinn-ik/1"
"""A planar 2R model; spatial-arm models are `spatial.FORMAT` folders with the same two files."""
FORMATS = (FORMAT, spatial.FORMAT)
WEIGHTS = checkpoint.WEIGHTS
META = checkpoint.META
DEPLOYMENTS = "deployments.json"
MODEL_ID = re.compile(r"^m-\d{8}T\d{12}Z-[0-9a-f]{8}$")
ROBOT_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
PLOT_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}\.png$")


def tmp_prefix(pid: int | None = None) -> str:
    """The name prefix of the folders a process (this one by default) is writing."""
    return f".tmp-{socket.gethostname()}-{os.getpid() if pid is None else pid}-"


def new_model_id() -> str:
    now = dt.datetime.now(dt.UTC)
    return f"m-{now:%Y%m%dT%H%M%S%f}Z-{secrets.token_hex(4)}"


def validate_model_id(model_id: object) -> str:
    if not isinstance(model_id, str) or not MODEL_ID.match(model_id):
        raise KeyError(f"model_id: not a model id: {model_id!r}")
    return model_id


def validate_robot_id(robot_id: object) -> str:
    if not isinstance(robot_id, str) or not ROBOT_ID.match(robot_id):
        raise ValueError(f"robot_id: must match {ROBOT_ID.pattern}, got {robot_id!r}")
    return robot_id


def model_from_meta(meta: dict) -> PinnIK:
    """An untrained model of the architecture and geometry `meta` describes (ValueError if bad)."""
    try:
        arm_meta = meta["arm"]
        arch = meta["architecture"]
        limits = tuple(tuple(float(v) for v in pair) for pair in arm_meta["joint_limits"])
        arm = Planar2R(float(arm_meta["l1"]), float(arm_meta["l2"]), limits)  # type: ignore[arg-type]
        if arch.get("kind") != "pinn_ik_mlp":
            raise ValueError(f"architecture.kind {arch.get('kind')!r} unknown")
        return PinnIK(
            arm,
            hidden=int(arch["hidden"]),
            layers=int(arch["layers"]),
            activation=str(arch["activation"]),
            branches=tuple(int(b) for b in arch["branches"]),
            features=str(arch["features"]),
        )
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"model.json: malformed ({exc!r})") from exc


def _load_planar(directory: Path, meta: dict) -> PinnIK:
    where = f"model {directory.name}"
    model = model_from_meta(meta)
    checkpoint.unpack(
        checkpoint.read_weights(directory, where), meta.get("weights", {}), model, where
    )
    return model


def _load_spatial(directory: Path, meta: dict) -> spatial.SpatialPinn:
    return spatial.load_spatial(directory)[0]


LOADERS = {FORMAT: _load_planar, spatial.FORMAT: _load_spatial}
"""model.json format → the loader of its weights (both check them with `checkpoint.unpack`)."""


class Registry:
    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    # ------------------------------------------------------------ save

    def save(
        self,
        result_or_model,
        config: TrainConfig,
        metrics: dict[str, float],
        plots: dict[str, bytes] | None = None,
    ) -> str:
        """Store a model (or a `TrainResult`, whose plots are taken unless `plots` is given)."""
        model: PinnIK = getattr(result_or_model, "model", result_or_model)
        if not isinstance(model, PinnIK):
            raise TypeError(
                f"expected a PinnIK or a TrainResult, got {type(result_or_model).__name__}"
            )
        if plots is None:
            plots = dict(getattr(result_or_model, "plots", {}) or {})
        weights, block = checkpoint.pack(model)
        model_id = new_model_id()
        arm = model.arm
        meta = {
            "format": FORMAT,
            "model_id": model_id,
            "created": time.time(),
            "robot": Planar2RSpec(link_lengths=[arm.l1, arm.l2]).model_dump(mode="json"),
            "arm": {
                "kind": "planar2r",
                "l1": arm.l1,
                "l2": arm.l2,
                "joint_limits": [list(p) for p in arm.joint_limits],
            },
            "architecture": model.architecture(),
            "config": config.model_dump(mode="json"),
            "metrics": {k: float(v) for k, v in metrics.items()},
            "plots": sorted(plots),
            "weights": block,
        }
        tmp = self.root / f"{tmp_prefix()}{model_id}"
        tmp.mkdir()
        try:
            _write_bytes(tmp / WEIGHTS, weights)
            self._land(tmp, model_id, meta, plots)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return model_id

    def save_spatial(
        self,
        result: spatial.SpatialTrainResult,
        config: TrainConfig,
        plots: dict[str, bytes] | None = None,
    ) -> str:
        """Store a trained spatial PINN: `spatial.save_spatial`'s folder (its JSON checked on
        load: weights hash, chain fingerprint), with the registry's fields added to the JSON."""
        plots = dict(plots or {})
        model_id = new_model_id()
        tmp = self.root / f"{tmp_prefix()}{model_id}"
        tmp.mkdir()
        try:
            urdf = config.robot.urdf if isinstance(config.robot, UrdfSpec) else ""
            spatial.save_spatial(result.model, tmp, result.config, result.metrics, urdf=urdf)
            meta = json.loads((tmp / META).read_text())
            meta["spatial_config"] = meta.pop("config")
            spec = config.robot if urdf else UrdfSpec(name=result.model.chain.name)
            meta.update(
                model_id=model_id,
                robot=spec.model_copy(
                    update={"position_only": result.model.position_only}
                ).model_dump(mode="json"),
                config=config.model_dump(mode="json"),
            )
            self._land(tmp, model_id, meta, plots)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return model_id

    def _land(self, tmp: Path, model_id: str, meta: dict, plots: dict[str, bytes]) -> None:
        """Plots, then the JSON (last: a folder with a JSON has everything it names), then the
        folder's rename to its id: a reader never sees a half-written model."""
        for name in plots:
            if not PLOT_NAME.match(name):
                raise ValueError(f"plots: bad plot file name {name!r}")
        for name, png in plots.items():
            _write_bytes(tmp / name, png)
        meta["plots"] = sorted(plots)
        _write_bytes(tmp / META, json.dumps(meta, indent=2, sort_keys=True).encode())
        os.replace(tmp, self.root / model_id)

    # ------------------------------------------------------------ read

    def _dir(self, model_id: str) -> Path:
        path = self.root / validate_model_id(model_id)
        if not (path / META).is_file():
            raise KeyError(f"model_id: unknown model {model_id!r}")
        return path

    def metadata(self, model_id: str) -> dict:
        """The model's JSON (KeyError unknown id, ValueError unreadable)."""
        path = self._dir(model_id) / META
        try:
            meta = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"model {model_id}: model.json unreadable ({exc})") from exc
        if not isinstance(meta, dict) or meta.get("format") not in FORMATS:
            raise ValueError(f"model {model_id}: model.json is not a {' or '.join(FORMATS)} file")
        if meta.get("model_id") != model_id:
            raise ValueError(
                f"model {model_id}: model.json names another model ({meta.get('model_id')!r})"
            )
        return meta

    def load(self, model_id: str) -> family.ArmModel:
        """The model (`PinnIK` or `spatial.SpatialPinn`), by its JSON's format (`LOADERS`)."""
        meta = self.metadata(model_id)
        model = LOADERS[meta["format"]](self._dir(model_id), meta)
        model.model_id = model_id
        return model

    def info(self, model_id: str) -> ModelInfo:
        meta = self.metadata(model_id)
        deployed = set(self._deployments().values())
        return ModelInfo(
            model_id=model_id,
            robot=ROBOT_SPEC.validate_python(meta["robot"]),
            config=meta.get("config", {}),
            metrics={k: float(v) for k, v in meta.get("metrics", {}).items()},
            created=float(meta.get("created", 0.0)),
            deployed=model_id in deployed,
        )

    def list(self) -> list[ModelInfo]:
        """Every readable model, newest first (unreadable folders are skipped)."""
        out = []
        for path in self.root.iterdir():
            if not MODEL_ID.match(path.name):
                continue
            try:
                out.append(self.info(path.name))
            except (KeyError, ValueError):
                continue
        out.sort(key=lambda m: (m.created, m.model_id), reverse=True)
        return out

    def plot_path(self, model_id: str, name: str) -> Path:
        meta = self.metadata(model_id)
        if (
            not isinstance(name, str)
            or not PLOT_NAME.match(name)
            or name not in meta.get("plots", [])
        ):
            raise KeyError(f"name: model {model_id} has no plot {name!r}")
        path = self._dir(model_id) / name
        if not path.is_file():
            raise KeyError(f"name: model {model_id} has no plot {name!r}")
        return path

    # ------------------------------------------------------------ deployments

    def _deployments(self) -> dict[str, str]:
        path = self.root / DEPLOYMENTS
        try:
            table = json.loads(path.read_text())
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return {}
        if not isinstance(table, dict):
            return {}
        return {
            k: v
            for k, v in table.items()
            if isinstance(k, str) and isinstance(v, str) and MODEL_ID.match(v)
        }

    def deployments(self) -> dict[str, str]:
        """robot id → model id."""
        return self._deployments()

    def deploy(self, robot_id: str, model_id: str) -> None:
        validate_robot_id(robot_id)
        self._dir(model_id)
        with self._lock, open(self.root / ".deployments.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # other replicas on this registry; released on close
            table = self._deployments()
            table[robot_id] = model_id
            tmp = self.root / f".{DEPLOYMENTS}.{secrets.token_hex(4)}.tmp"
            try:
                _write_bytes(tmp, json.dumps(table, indent=2, sort_keys=True).encode())
                os.replace(tmp, self.root / DEPLOYMENTS)
            finally:
                tmp.unlink(missing_ok=True)

    def deployed(self, robot_id: str) -> str | None:
        return self._deployments().get(robot_id)
