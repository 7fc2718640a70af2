"""The on-disk dataset format: file names, format version, units (in the manner of LeRobot's ``meta/``)."""

from __future__ import annotations

__all__ = [
    "DATA_FILE",
    "FORMAT",
    "FORMAT_VERSION",
    "INFO_FILE",
    "QUALITY_FILE",
    "SESSIONS_FILE",
    "STATS_FILE",
    "TRAINING_DELAY_FILE",
    "UNITS",
]

FORMAT = "ladpipe-dataset"
#: Bump on any change a reader must know about; ``load_dataset`` refuses other versions.
FORMAT_VERSION = 1
DATA_FILE = "data.parquet"
#: The test sessions sampled with the training courses' steady delay, where their own delay path was used
#: (``info.json`` ``alignment.test_with_training_delay``); absent otherwise.
TRAINING_DELAY_FILE = "test-training-delay.parquet"
INFO_FILE = "info.json"
STATS_FILE = "stats.json"
SESSIONS_FILE = "sessions.json"
QUALITY_FILE = "quality.json"

#: Units of the synced columns a protocol may use as features or targets.
UNITS = {
    "scan": "1/m (inverted range; 0 = no return)",
    "min_range": "m",
    "gaze_yaw": "rad",
    "user_lin": "m/s",
    "user_ang": "rad/s",
    "assist_lin": "m/s",
    "assist_ang": "rad/s",
    "joint_lin": "m/s",
    "joint_ang": "rad/s",
    "help": "bool",
    "x": "m",
    "y": "m",
    "yaw": "rad",
}
