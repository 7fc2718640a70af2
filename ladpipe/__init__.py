"""ladpipe: from smart-wheelchair ROS logs to verified assistive policies (Learning Assistance by Demonstration)."""

from ladpipe.errors import LadpipeError

__version__ = "0.1.0"
__all__ = ["LadpipeError", "__version__"]
