"""ladpipe.learn: scan reducers and models as scikit-learn estimators, their registries, tuning and the sweep.

A fitted cell is ``Pipeline([("reduce", reducer), ("scale", StandardScaler()), ("model", model)])``
(see :mod:`ladpipe.learn.cell`). Names are imported lazily so that ``import ladpipe.learn.encode`` (numpy
only) stays light and the CLI starts fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ladpipe.learn.cell import evaluate_cell, fit_cell, fit_pipeline
    from ladpipe.learn.config import SweepParams
    from ladpipe.learn.models import MODELS, ModelSpec, make_model
    from ladpipe.learn.registry import REDUCERS, make_reducer
    from ladpipe.learn.sweep import run_sweep, sweep_dataset

__all__ = [
    "MODELS",
    "REDUCERS",
    "ModelSpec",
    "SweepParams",
    "evaluate_cell",
    "fit_cell",
    "fit_pipeline",
    "make_model",
    "make_reducer",
    "run_sweep",
    "sweep_dataset",
]

_HOME = {
    "evaluate_cell": "cell", "fit_cell": "cell", "fit_pipeline": "cell",
    "SweepParams": "config",
    "MODELS": "models", "ModelSpec": "models", "make_model": "models",
    "REDUCERS": "registry", "make_reducer": "registry",
    "run_sweep": "sweep", "sweep_dataset": "sweep",
}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"ladpipe.learn.{_HOME[name]}"), name)
    raise AttributeError(f"module 'ladpipe.learn' has no attribute {name!r}")
