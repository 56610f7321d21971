"""LeRobot interchange: read LeRobot datasets (format v3.0, and v2.1 through lerobot's
converter) and write v3.0, through lerobot's own classes in a child process
(:mod:`~dr_core.data.lerobot.bridge`); and write a demo as a Rerun recording."""

from dr_core.data.lerobot.client import LeRobotBridge, LeRobotError, find_lerobot_python
from dr_core.data.lerobot.export import ExportReport, export_lerobot
from dr_core.data.lerobot.layout import DatasetInfo, FeatureKeys, choose_keys, read_info
from dr_core.data.lerobot.rerun_export import RerunReport, export_rerun

__all__ = [
    "DatasetInfo",
    "ExportReport",
    "FeatureKeys",
    "LeRobotBridge",
    "LeRobotError",
    "RerunReport",
    "choose_keys",
    "export_lerobot",
    "export_rerun",
    "find_lerobot_python",
    "read_info",
]
