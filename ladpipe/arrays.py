"""The array types the code is annotated with, one name each: numpy only, so every layer (the runtime too) uses
the same ones, and a name always means the same dtype."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["F32", "F64", "I64", "AnyFloat", "Bools"]

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]
#: float32 or float64: a scan as it arrives (a LaserScan's ranges are float32, a simulated or merged one float64).
AnyFloat = npt.NDArray[np.floating]
