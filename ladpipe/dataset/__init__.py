"""ladpipe.dataset: gaze filter, help weights, course splits and LeRobot-like metadata over synced
sessions."""

from ladpipe.dataset.build import build_dataset, feature_spec
from ladpipe.dataset.layout import FORMAT_VERSION
from ladpipe.dataset.load import load_dataset
from ladpipe.dataset.model import Dataset

__all__ = ["FORMAT_VERSION", "Dataset", "build_dataset", "feature_spec", "load_dataset"]
