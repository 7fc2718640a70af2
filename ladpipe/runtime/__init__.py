"""The wheelchair runtime: loads a verified policy artifact and predicts with numpy only.

``import ladpipe.runtime`` loads numpy and nothing heavier (no torch, scikit-learn, polars or pyarrow);
``cryptography`` is imported only to check a signature; :mod:`ladpipe.runtime.replay` loads the log readers
(:mod:`ladpipe.ingest.messages`, with pyarrow) only when it reads a log.
"""

from ladpipe.runtime.features import ScannerGeometry
from ladpipe.runtime.format import FORMAT_NAME, FORMAT_VERSION
from ladpipe.runtime.observation import Command, Gaze, Observation, Prediction, Scan
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.runtime.verify import verify_artifact

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "AssistPolicy",
    "Command",
    "Gaze",
    "Observation",
    "Prediction",
    "Scan",
    "ScannerGeometry",
    "verify_artifact",
]
