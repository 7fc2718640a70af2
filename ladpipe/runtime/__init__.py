"""The wheelchair runtime: loads a verified policy artifact and predicts with numpy only.

``import ladpipe.runtime`` loads numpy and nothing heavier (no torch, scikit-learn, polars or pyarrow);
``cryptography`` is imported only to check a signature. It reads no log: :mod:`ladpipe.replay` feeds it
recorded logs through the log readers, a ROS node live topics.

Importing it first (before anything loads numpy) pins numpy's BLAS to one thread
(:func:`ladpipe.blas.pin_blas_threads`): a tick's linear algebra is one small matrix-vector product, and
OpenBLAS's default of a thread per core makes it wait on threads that ROS drivers and a planner keep off the
cores. A thread count the caller set in the environment is kept; a process that loaded numpy before this module
must set ``OPENBLAS_NUM_THREADS=1`` itself.
"""

from ladpipe.blas import BLAS_THREAD_VARS, pin_blas_threads

pin_blas_threads()

from ladpipe.runtime.features import ScannerGeometry  # noqa: E402  (after the thread settings)
from ladpipe.runtime.format import FORMAT_NAME, FORMAT_VERSION  # noqa: E402
from ladpipe.runtime.observation import Command, Gaze, Observation, Prediction, Scan  # noqa: E402
from ladpipe.runtime.policy import AssistPolicy  # noqa: E402
from ladpipe.runtime.verify import verify_artifact  # noqa: E402

__all__ = [
    "BLAS_THREAD_VARS",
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
