"""A sparse autoencoder reducer (the 2019 paper's Autoenc256/64/16/4), trained with torch on the CPU.

Logistic sigmoid encoder and decoder, fully connected, mirrored: ``n_scan -> hidden... -> n_components ->
...hidden -> n_scan`` (at most four layers for the registry's shapes). The loss is the reconstruction MSE plus
``l2 / 2 * sum(W**2)`` (weight regularisation) plus ``sparsity * KL(rho || rho_hat)`` on every encoder layer
(sparsity regularisation). Training is unsupervised and deterministic for a ``random_state`` (one torch
thread, seeded generator, fixed minibatch order). Torch is imported only inside ``fit``.

Fitted state is plain numpy: ``scale_`` (inputs are divided by it to land in [0, 1]), ``weights_`` and
``biases_`` (encoder layers, ``W`` of shape ``(fan_in, fan_out)``), ``decoder_weights_`` and ``decoder_biases_``.
:func:`ladpipe.learn.encode.encode` runs the encoder with numpy only.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64
from ladpipe.learn.encode import encode, sigmoid
from ladpipe.learn.reducers import ScanReducer

__all__ = ["Autoencoder"]


class Autoencoder(ScanReducer):
    """Sparse sigmoid autoencoder over the scan columns; ``transform`` returns the code plus the scalars."""

    def __init__(
        self,
        n_components: int = 16,
        *,
        hidden: tuple[int, ...] = (),
        n_scan: int | None = None,
        l2: float = 1e-4,
        sparsity: float = 0.1,
        sparsity_target: float = 0.1,
        epochs: int = 30,
        batch_size: int = 256,
        learning_rate: float = 1e-2,
        max_samples: int | None = 3000,
        random_state: int = 0,
    ) -> None:
        super().__init__(n_scan=n_scan)
        self.n_components = n_components
        self.hidden = hidden
        self.l2 = l2
        self.sparsity = sparsity
        self.sparsity_target = sparsity_target
        self.epochs = epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.max_samples = max_samples
        self.random_state = random_state

    def _fit_scan(self, scan: F64) -> None:
        if self.n_components < 1:
            raise ValueError(f"n_components must be >= 1, got {self.n_components}")
        if not 0.0 < self.sparsity_target < 1.0:
            raise ValueError(f"sparsity_target must lie in (0, 1), got {self.sparsity_target}")
        peak = float(np.max(np.abs(scan))) if scan.size else 0.0
        self.scale_ = peak if peak > 0 else 1.0
        sizes = [scan.shape[1], *self.hidden, self.n_components]
        if scan.shape[1] == 0:
            self.weights_ = [np.zeros((0, self.n_components))]
            self.biases_ = [np.zeros(self.n_components)]
            self.decoder_weights_ = [np.zeros((self.n_components, 0))]
            self.decoder_biases_ = [np.zeros(0)]
            self.loss_ = 0.0
            return
        rng = np.random.default_rng(self.random_state)
        data = scan / self.scale_
        if self.max_samples is not None and data.shape[0] > self.max_samples:
            data = data[np.sort(rng.choice(data.shape[0], self.max_samples, replace=False))]
        self._train(data, sizes)

    def _train(self, data: F64, sizes: list[int]) -> None:
        import torch  # lazy: only fitting an autoencoder needs torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            gen = torch.Generator().manual_seed(int(self.random_state))
            enc = [torch.nn.Linear(a, b, dtype=torch.float64) for a, b in itertools.pairwise(sizes)]
            dec = [torch.nn.Linear(a, b, dtype=torch.float64) for a, b in itertools.pairwise(sizes[::-1])]
            layers = enc + dec
            with torch.no_grad():
                for layer in layers:  # Glorot-uniform from our own generator: no global RNG state involved
                    bound = float(np.sqrt(6.0 / (layer.in_features + layer.out_features)))
                    layer.weight.uniform_(-bound, bound, generator=gen)
                    layer.bias.zero_()
            params = [p for layer in layers for p in layer.parameters()]
            opt = torch.optim.Adam(params, lr=self.learning_rate)
            x_all = torch.from_numpy(np.ascontiguousarray(data))
            rho = self.sparsity_target
            n = x_all.shape[0]
            batch = max(1, min(self.batch_size, n))
            loss_value = 0.0
            for _ in range(self.epochs):
                order = torch.randperm(n, generator=gen)
                for start in range(0, n, batch):
                    xb = x_all[order[start : start + batch]]
                    h = xb
                    kl = torch.zeros((), dtype=torch.float64)
                    for layer in enc:
                        h = torch.sigmoid(layer(h))
                        rho_hat = h.mean(dim=0).clamp(1e-6, 1 - 1e-6)
                        kl = kl + torch.sum(rho * torch.log(rho / rho_hat)
                                            + (1 - rho) * torch.log((1 - rho) / (1 - rho_hat)))
                    for layer in dec:
                        h = torch.sigmoid(layer(h))
                    mse = torch.mean(torch.sum((h - xb) ** 2, dim=1)) / xb.shape[1]
                    wsum = sum(torch.sum(layer.weight**2) for layer in layers)
                    loss = mse + 0.5 * self.l2 * wsum + self.sparsity * kl
                    opt.zero_grad()
                    loss.backward()  # type: ignore[no-untyped-call]
                    opt.step()
                    loss_value = float(loss.detach())
            self.weights_ = [layer.weight.detach().numpy().T.copy() for layer in enc]
            self.biases_ = [layer.bias.detach().numpy().copy() for layer in enc]
            self.decoder_weights_ = [layer.weight.detach().numpy().T.copy() for layer in dec]
            self.decoder_biases_ = [layer.bias.detach().numpy().copy() for layer in dec]
            self.loss_ = loss_value
        finally:
            torch.set_num_threads(threads)

    def _reduce_scan(self, scan: F64) -> F64:
        return encode(scan, self.weights_, self.biases_, self.scale_)

    def reconstruct(self, scan: npt.ArrayLike) -> F64:
        """Decode the code of ``scan`` back to scan space (in the input's units)."""
        h = encode(np.asarray(scan, dtype=np.float64), self.weights_, self.biases_, self.scale_)
        for W, b in zip(self.decoder_weights_, self.decoder_biases_, strict=True):
            h = sigmoid(h @ W + b)
        return h * self.scale_

    def state(self) -> dict[str, Any]:
        """The fitted arrays, for caching or export (``.npz`` friendly, no objects)."""
        out: dict[str, Any] = {"scale": np.array(self.scale_), "n_scan": np.array(self.n_scan_),
                               "n_features_in": np.array(self.n_features_in_), "loss": np.array(self.loss_)}
        for kind, arrays in (("w", self.weights_), ("b", self.biases_),
                             ("dw", self.decoder_weights_), ("db", self.decoder_biases_)):
            for i, a in enumerate(arrays):
                out[f"{kind}{i}"] = a
        return out

    def set_state(self, state: dict[str, Any]) -> Autoencoder:
        """Restore what :meth:`state` returned, as if ``fit`` had run."""
        self.scale_ = float(state["scale"])
        self.n_scan_ = int(state["n_scan"])
        self.n_features_in_ = int(state["n_features_in"])
        self.loss_ = float(state["loss"])
        for kind, attr in (("w", "weights_"), ("b", "biases_"), ("dw", "decoder_weights_"),
                           ("db", "decoder_biases_")):
            n = sum(1 for k in state if k[: len(kind)] == kind and k[len(kind):].isdigit())
            setattr(self, attr, [np.asarray(state[f"{kind}{i}"], dtype=np.float64) for i in range(n)])
        return self
