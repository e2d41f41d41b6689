import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

# Real DDS, kept on this machine and apart from parallel runs: a domain id per test run (from the
# pid: 1…100) and discovery limited to localhost. Set before any rclpy import initialises.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
