"""Where the report's inputs lie, and the one way the report reads what the stages wrote: a missing file means
its stage has not run (the section says so), a broken one is an error naming it."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.io import read_json
from ladpipe.params import ReportParams, load_params

__all__ = ["ReportInputs", "cell_predictions", "read_output"]


@dataclass(frozen=True)
class ReportInputs(ReportParams):
    """Where the stage outputs lie (``params.yaml``'s ``report:`` section, :class:`ReportParams`) and the params
    file itself, whose every value the report lists."""

    params: Path = Path("params.yaml")

    @classmethod
    def from_params(cls, params_path: Path) -> ReportInputs:
        """The paths ``params.yaml``'s ``report`` section names, the defaults for the rest."""
        section = load_params(params_path).report
        return cls(**{f.name: getattr(section, f.name) for f in fields(ReportParams)}, params=params_path)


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
