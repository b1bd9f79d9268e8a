"""The planar network outside autograd: its weights copied out of the torch module once, run on
plain arrays (`HybridSolver`'s seed).

One target goes through `forward_one` (plain floats and a numpy mat-vec per layer: no torch call);
a batch through `forward`, whose matrix products run in torch (see there for why) and activations
in numpy.
"""

from __future__ import annotations

import numpy as np

from services.pinn.planar.model import PinnIK

BATCH_CHUNK = 8192
"""Rows per network forward in a batch: keeps the activations in cache."""


class NumpyMLP:
    """The network's weights as arrays, for a forward pass outside autograd and nn.Module."""

    def __init__(self, model: PinnIK) -> None:
        layers = model.linear_layers()
        self.weights = [l.weight.detach().cpu().double().numpy().copy() for l in layers]
        self.biases = [l.bias.detach().cpu().double().numpy().copy() for l in layers]
        self.weights_t32 = [w.T.astype(np.float32).copy() for w in self.weights]
        self.biases32 = [b.astype(np.float32) for b in self.biases]
        self.activation = model.activation
        self.polar = model.input_features == "polar"
        # The elbow input is ±1: fold it into the first layer's bias, one per branch.
        w0, b0 = self.weights[0], self.biases[0]
        self.first_bias = {1: b0 + w0[:, -1], -1: b0 - w0[:, -1]}
        self.first_w = [w0[:, i].copy() for i in range(w0.shape[1] - 1)]
        self._torch_weights: tuple[list, list] | None = None

    def _act(self, x: np.ndarray) -> np.ndarray:
        """The activation, in place."""
        if self.activation == "tanh":
            return np.tanh(x, out=x)
        sig = 1.0 / (1.0 + np.exp(-x))
        np.multiply(x, sig, out=x)
        return x

    def forward_one(self, features: tuple[float, ...], elbow: int) -> np.ndarray:
        h = self.first_bias[elbow] + self.first_w[0] * features[0]
        for w, f in zip(self.first_w[1:], features[1:]):
            h += w * f
        h = self._act(h)
        for w, b in zip(self.weights[1:-1], self.biases[1:-1]):
            h = self._act(w @ h + b)
        return self.weights[-1] @ h + self.biases[-1]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Heads (N, 4) for features (N, n_in), in float32 (the refinement absorbs the ~1e-7
        rounding; float32 halves the products and the activations).

        The matrix products go through torch (`addmm`, as many intra-op threads as the caller
        gave torch: the services give it one) rather than numpy, whose OpenBLAS starts its own
        threads per call and, on a box whose cores are busy, waits for them: measured 25 ms
        instead of 0.2 ms per 8192 × 32 × 32 product under load. The activations stay in numpy
        (torch's tanh kernel is 2–5× slower than numpy's here), on the same memory.
        """
        import torch

        out = np.empty((x.shape[0], 4), dtype=np.float32)
        x32 = np.ascontiguousarray(x, dtype=np.float32)
        with torch.no_grad():
            for s in range(0, x.shape[0], BATCH_CHUNK):
                h = torch.from_numpy(x32[s : s + BATCH_CHUNK])
                for w, b in zip(self._wt[:-1], self._bt[:-1]):
                    h = torch.addmm(b, h, w)
                    self._act(h.numpy())
                torch.addmm(
                    self._bt[-1], h, self._wt[-1], out=torch.from_numpy(out[s : s + BATCH_CHUNK])
                )
        return out.astype(np.float64)

    @property
    def _wt(self) -> list:
        if self._torch_weights is None:
            import torch

            self._torch_weights = (
                [torch.from_numpy(w) for w in self.weights_t32],
                [torch.from_numpy(b) for b in self.biases32],
            )
        return self._torch_weights[0]

    @property
    def _bt(self) -> list:
        self._wt  # noqa: B018  (builds both)
        return self._torch_weights[1]
