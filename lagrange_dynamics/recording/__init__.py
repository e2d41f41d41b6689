"""MCAP logs: writing (rosbag2 layout), schemas from installed .msg files, recovery of killed logs.

The names below are imported when first used (PEP 562): the node imports
:mod:`lagrange_dynamics.recording.names` whether it records or not, and must run where ``mcap`` and
``rosbags`` are not installed until recording is asked for (README, "Dependencies").
"""

from __future__ import annotations

import importlib

__all__ = ["RecorderStats", "RecoveryReport", "Ros2McapFile", "TorqueRecorder", "find_msg_file", "free_path", "recover_mcap",
           "ros2msg_schema"]

_HOMES = {"Ros2McapFile": "mcap_file", "free_path": "mcap_file", "RecorderStats": "recorder",
          "TorqueRecorder": "recorder", "RecoveryReport": "recover", "recover_mcap": "recover",
          "find_msg_file": "schemas", "ros2msg_schema": "schemas"}


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
