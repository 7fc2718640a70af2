"""Byte-reproducible ``.npz`` files: ``np.savez`` stamps each member with the current time; this does not."""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["write_npz"]

_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: Mapping[str, npt.NDArray[Any]]) -> None:
    """Write ``arrays`` (sorted by name, uncompressed, fixed timestamps) so ``np.load(allow_pickle=False)``
    reads
    them back and the same arrays always give the same bytes."""
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name in sorted(arrays):
            a = np.asarray(arrays[name])
            a = a if a.flags.c_contiguous else a.copy(order="C")
            if a.dtype.kind not in "biuf":
                raise TypeError(f"array {name!r} has dtype {a.dtype}: only numbers go into an artifact")
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            with zf.open(info, mode="w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, a, allow_pickle=False)
