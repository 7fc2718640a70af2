"""The in-memory dataset that learning consumes: the contract between ``ladpipe.dataset`` and ``ladpipe.learn``.

``ladpipe.dataset.load_dataset(folder)`` returns a :class:`Dataset`; learning code never reads the folder itself.
Features are in protocol order: the ``n_scan`` scan features first (``scan_000`` ...), then the scalar features.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Dataset"]


@dataclass(frozen=True)
class Dataset:
    """Samples on the grid after filtering, with their split, weights and session keys (one row per sample)."""

    X: npt.NDArray[np.float64]              # (n, d) features in protocol order
    y: npt.NDArray[np.float64]              # (n,) one target, or (n, k) several
    weight: npt.NDArray[np.float64]         # (n,) sample weights (help samples weighted)
    split: npt.NDArray[np.str_]             # (n,) "train" or "test"
    session: npt.NDArray[np.str_]           # (n,) session id
    course: npt.NDArray[np.str_]            # (n,) course key
    track: npt.NDArray[np.str_]             # (n,) test track ("" where none)
    lap: npt.NDArray[np.int64]              # (n,) lap number (-1 where none)
    t_ns: npt.NDArray[np.int64]             # (n,) grid time (log clock unless the protocol says otherwise)
    help: npt.NDArray[np.bool_]             # (n,) driver pressed the help button
    feature_names: tuple[str, ...]
    target_names: tuple[str, ...]
    n_scan: int                             # how many leading features are scan bins
    info: dict[str, Any] = field(default_factory=dict)  # info.json: protocol, rate, units, noise floor, hash
    fold: npt.NDArray[np.int64] | None = None  # (n,) leave-one-course-out fold (index into info["split"]["folds"])
    #: the test rows again, paired with the training courses' steady delay where the test sessions were paired
    #: along their own delay path (scored beside the main test RMSE; never fitted on)
    test_training_delay: Dataset | None = None

    def __post_init__(self) -> None:
        n = self.X.shape[0]
        for name in ("y", "weight", "split", "session", "course", "track", "lap", "t_ns", "help", "fold"):
            if getattr(self, name) is not None and getattr(self, name).shape[0] != n:
                raise ValueError(f"Dataset.{name} has {getattr(self, name).shape[0]} rows, X has {n}")
        if self.X.shape[1] != len(self.feature_names):
            raise ValueError(f"X has {self.X.shape[1]} columns but {len(self.feature_names)} feature names")

    @property
    def train_mask(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.split == "train")

    @property
    def test_mask(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.split == "test")

    def subset(self, mask: npt.NDArray[np.bool_]) -> Dataset:
        """Rows where ``mask`` holds, every column kept aligned."""
        cols = {name: getattr(self, name)[mask] for name in
                ("X", "y", "weight", "split", "session", "course", "track", "lap", "t_ns", "help")}
        return Dataset(**cols, feature_names=self.feature_names, target_names=self.target_names,
                       n_scan=self.n_scan, info=self.info, fold=None if self.fold is None else self.fold[mask])
