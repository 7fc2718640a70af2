"""The autoencoder's encoder in plain numpy: what an exported policy runs on the wheelchair.

``encode(scan, weights, biases, scale)`` computes ``h = scan / scale`` then ``h = sigmoid(h @ W + b)`` for
each encoder layer. ``weights[i]`` has shape ``(fan_in, fan_out)``. This module imports numpy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = ["encode", "sigmoid"]


def sigmoid(z: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The logistic function, stable for large ``|z|``."""
    out: npt.NDArray[np.float64] = 0.5 * (1.0 + np.tanh(0.5 * z))
    return out


def encode(
    scan: npt.NDArray[np.float64],
    weights: Sequence[npt.NDArray[np.float64]],
    biases: Sequence[npt.NDArray[np.float64]],
    scale: float,
) -> npt.NDArray[np.float64]:
    """Encode scan rows ``(n, n_scan)`` (or one row) into the code ``(n, n_components)``."""
    h = np.atleast_2d(np.asarray(scan, dtype=np.float64)) / scale
    for W, b in zip(weights, biases, strict=True):
        h = sigmoid(h @ W + b)
    return h
