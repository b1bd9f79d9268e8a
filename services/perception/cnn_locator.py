"""The CNN locator at run time: a stored network (`store`) on onnxruntime, one thread, answering
the same `Blob`s as the colour locator, so that `locator.detect` and the Detection stay as they are.

`runtime="torch"` runs the network in torch instead (one thread; `bench.perception` compares them).
The CNN answers every target in view (one per heatmap peak over the threshold, strongest first):
`area_px` is its nominal disc area at the camera's depth, `partial` says its centre lies within
one object radius of the image border.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from services.perception import store
from services.perception.locator import Blob
from services.perception.readout import SEPARATION_RADII, read_out_all


class CnnLocator:
    def __init__(
        self,
        root: Path,
        threshold: float | None = None,
        object_radius_m: float = 0.02,
        runtime: str = "onnxruntime",
        locator_id: str | None = None,
    ) -> None:
        if runtime == "torch":
            model, self.meta, onnx = store.load(Path(root), locator_id)
        else:  # no torch in the process
            self.meta, _, onnx = store.verified(Path(root), locator_id)
        self.locator_id = self.meta["locator_id"]
        self.threshold = (
            threshold if threshold is not None else float(self.meta.get("threshold", 0.5))
        )
        # The training camera's scale (every planar camera looks from the same depth).
        k = self.meta.get("intrinsics", {"fx": 110.85, "depth": 0.3})
        self.radius_px = object_radius_m * k["fx"] / k["depth"]
        self.runtime = runtime
        if runtime == "onnxruntime":
            import onnxruntime

            options = onnxruntime.SessionOptions()
            # One small image at a time: a thread pool would only contend for the shared cores.
            options.intra_op_num_threads = 1
            options.inter_op_num_threads = 1
            options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
            self._session = onnxruntime.InferenceSession(
                onnx, options, providers=["CPUExecutionProvider"]
            )
            self._run = lambda batch: self._session.run(None, {"image": batch})[0]
        elif runtime == "torch":
            import torch

            torch.set_num_threads(1)
            self._model = model

            def run(batch: np.ndarray) -> np.ndarray:
                with torch.inference_mode():
                    return self._model(torch.from_numpy(batch)).numpy()

            self._run = run
        else:
            raise ValueError(f"runtime: onnxruntime or torch, not {runtime!r}")

    oversized = 0
    """As `Locator.oversized`, always 0: the network was trained to tell the objects from the rest
    of the scene, so no blob is left out for its size (`largest_area_px`)."""

    def largest_area_px(self, intrinsics) -> float:
        return math.inf

    def maps(self, rgb: np.ndarray) -> np.ndarray:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"image: expected H×W×3 uint8, got {rgb.shape} {rgb.dtype}")
        return self._run(np.ascontiguousarray(rgb)[None])[0]

    def locate(self, rgb: np.ndarray) -> list[Blob]:
        """The targets in view, surest first; nothing when no presence reaches `threshold`."""
        height, width = rgb.shape[:2]
        r = self.radius_px
        blobs = []
        for reading in read_out_all(self.maps(rgb), self.threshold, SEPARATION_RADII * r):
            u, v = reading.pixel
            partial = min(u + 0.5, v + 0.5, width - 0.5 - u, height - 0.5 - v) < r
            bbox = (math.floor(u - r), math.floor(v - r), math.ceil(2 * r), math.ceil(2 * r))
            blobs.append(
                Blob(pixel=(u, v), area_px=math.pi * r * r, partial=bool(partial), bbox=bbox)
            )
        return blobs
