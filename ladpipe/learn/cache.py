"""Content hashes for the sweep's caches: dataset, code version, cell keys, and fitted expensive reducers."""

from __future__ import annotations

import hashlib
from functools import cache
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe import __version__
from ladpipe.dataset.model import Dataset
from ladpipe.io import atomic_path
from ladpipe.runtime.format import canonical_json

#: What a fitted autoencoder depends on: its cache survives edits elsewhere (the GP engine, the sweep).
REDUCER_FILES = ("autoencoder.py", "encode.py", "reducers.py", "registry.py")

__all__ = ["REDUCER_FILES", "array_digest", "code_version", "dataset_digest", "digest", "load_state", "save_state"]

_LEARN_DIR = Path(__file__).resolve().parent


def digest(obj: Any) -> str:
    """sha256 of ``obj`` as canonical JSON (:func:`ladpipe.runtime.format.canonical_json`; a value JSON cannot
    hold, a fitted object's parameter, by its ``str``)."""
    return hashlib.sha256(canonical_json(obj, default=str)).hexdigest()


def array_digest(*arrays: npt.NDArray[Any]) -> str:
    """sha256 over the dtype, shape and bytes of each array."""
    h = hashlib.sha256()
    for a in arrays:
        c = np.ascontiguousarray(a)
        h.update(f"{c.dtype.str}{c.shape}".encode())
        h.update(c.tobytes() if c.dtype.kind != "U" else "\x1f".join(c.ravel().tolist()).encode("utf-8"))
    return h.hexdigest()


def dataset_digest(ds: Dataset) -> str:
    """A hash of everything in the dataset that learning reads (the arrays, names and ``n_scan``)."""
    h = array_digest(ds.X, ds.y, ds.weight, ds.split, ds.session, ds.course, ds.track, ds.lap, ds.t_ns,
                     ds.help)
    return digest([h, ds.feature_names, ds.target_names, ds.n_scan])


@cache
def code_version(files: tuple[str, ...] | None = None) -> str:
    """A hash of the learning code (``files`` in ``ladpipe/learn/``, default all) and the libraries' versions."""
    libs = " ".join(f"{name} {version(name)}" for name in ("numpy", "scikit-learn", "torch", "optuna"))
    h = hashlib.sha256(f"ladpipe {__version__} {libs}".encode())
    paths = sorted(_LEARN_DIR.glob("*.py")) if files is None else [_LEARN_DIR / f for f in sorted(files)]
    for path in paths:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Write a fitted reducer's arrays as ``.npz`` (no pickle), atomically."""
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez(fh, **state)


def load_state(path: Path) -> dict[str, Any] | None:
    """Read what :func:`save_state` wrote, or None if absent or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError):
        return None
