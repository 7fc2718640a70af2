"""ladpipe.interop: ladpipe's data in other tools' formats (``ladpipe export ...``).

``export_lerobot`` writes a dataset folder as a LeRobot v3.0 dataset that ``lerobot``'s ``LeRobotDataset`` loads;
``lerobot_stats`` computes its statistics as LeRobot does.
"""

from __future__ import annotations

from ladpipe.interop.lerobot import CODEBASE_VERSION, LeRobotExport, export_lerobot

__all__ = ["CODEBASE_VERSION", "LeRobotExport", "export_lerobot"]
