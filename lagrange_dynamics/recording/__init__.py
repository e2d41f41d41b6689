"""MCAP logs: writing (rosbag2 layout), schemas from installed .msg files, recovery of killed logs."""

from lagrange_dynamics.recording.mcap_file import Ros2McapFile, free_path
from lagrange_dynamics.recording.recorder import RecorderStats, TorqueRecorder
from lagrange_dynamics.recording.recover import RecoveryReport, recover_mcap
from lagrange_dynamics.recording.schemas import find_msg_file, ros2msg_schema

__all__ = ["RecorderStats", "RecoveryReport", "Ros2McapFile", "TorqueRecorder", "find_msg_file", "free_path", "recover_mcap",
           "ros2msg_schema"]
