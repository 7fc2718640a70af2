"""Where the report's inputs lie, and the one way the report reads what the stages wrote: a missing file means
its stage has not run (the section says so), a broken one is an error naming it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.errors import DataError
from ladpipe.io import read_json
from ladpipe.yamlfile import read_yaml

__all__ = ["ReportInputs", "cell_predictions", "read_output", "read_params"]


@dataclass(frozen=True)
class ReportInputs:
    """Where the stage outputs lie (all relative to the working directory unless absolute)."""

    sessions: Path = Path("data/raw/sessions.yaml")
    ingested: Path = Path("data/ingested")
    synced: Path = Path("data/synced")
    dataset: Path = Path("data/dataset")
    sweep: Path = Path("reports/sweep")
    artifact: Path = Path("models/assist-policy")
    closed_loop: Path = Path("data/closed_loop/sessions.yaml")
    params: Path = Path("params.yaml")

    @classmethod
    def from_params(cls, params_path: Path) -> ReportInputs:
        """The paths ``params.yaml``'s ``report`` section names, the defaults above for the rest."""
        doc = read_params(params_path)
        section = doc.get("report") or {}
        return cls(**{k: Path(v) for k, v in section.items() if k in cls.__dataclass_fields__}, params=params_path)


def read_params(path: Path) -> dict[str, Any]:
    """``params.yaml`` as a mapping; empty where the file is absent or holds no mapping."""
    if not path.exists():
        return {}
    try:
        doc = read_yaml(path, DataError, fix="check the file")
    except FileNotFoundError as err:
        raise DataError("not found", path=path, fix="check the file") from err
    return doc if isinstance(doc, dict) else {}


def read_output(path: Path) -> Any:
    """The JSON file a stage wrote at ``path``, or None where that stage has not written it."""
    return read_json(path, fix="rerun the stage that writes it", missing_ok=True)


def cell_predictions(inputs: ReportInputs, cell: str) -> npt.NDArray[np.float64] | None:
    """The sweep's test predictions of ``cell`` (``cells/<cell>.pred.npz``), or None where it saved none."""
    path = inputs.sweep / "cells" / f"{cell}.pred.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        return np.asarray(z["pred"], dtype=np.float64)
