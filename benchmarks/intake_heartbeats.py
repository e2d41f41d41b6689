"""How far apart the trajectory intake child's frames arrive when nothing is published: the margin
of its hang deadline (``FRAME_DEADLINE_S``) over the heartbeat period on this machine.

Run: ``python benchmarks/intake_heartbeats.py [--seconds 20] [--load 2]``. Starts
:class:`lagrange_dynamics.ros.intake_process.IntakeProcess` on an unused topic, as the node does,
with ``--load`` busy loops at normal priority beside it, and notes when each frame was read
(a wrapper around ``FrameReader.read``: the timing, nothing else). Prints the heartbeat gaps'
median, p99 and maximum, the startup time to the first frame, and the deaths (a false hang would
be one). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import time

import numpy as np

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from lagrange_dynamics import frame_pipe  # noqa: E402
from lagrange_dynamics.ros import intake_process  # noqa: E402


def _busy(stop) -> None:
    while not stop.is_set():
        pass


class _Logger:
    def error(self, text: str) -> None:
        print(f"ERROR {text}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--load", type=int, default=0, help="busy loops beside it (normal priority)")
    args = parser.parse_args()
    arrivals: list[float] = []
    read = frame_pipe.FrameReader.read

    def timed(self, deadline_s):
        frame = read(self, deadline_s)
        arrivals.append(time.monotonic())
        return frame
    frame_pipe.FrameReader.read = timed
    stop = multiprocessing.Event()
    loops = [multiprocessing.Process(target=_busy, args=(stop,), daemon=True) for _ in range(args.load)]
    for loop in loops:
        loop.start()
    started = time.monotonic()
    intake = intake_process.IntakeProcess("heartbeat_probe", "/", "trajectory_msgs/msg/JointTrajectory",
                                          "/heartbeat_probe", {"history": 1, "depth": 10, "reliability": 1,
                                                               "durability": 2}, lambda data, info: None, _Logger())
    time.sleep(args.seconds)
    intake.close()
    stop.set()
    for loop in loops:
        loop.join()
    gaps = np.diff(arrivals) * 1e3
    print(f"{platform.node()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}, {args.load} busy loops; "
          f"heartbeat period {frame_pipe.HEARTBEAT_PERIOD_S * 1e3:.0f} ms, deadline {intake_process.FRAME_DEADLINE_S} s")
    print(f"first frame {1e3 * (arrivals[0] - started):.0f} ms after start; {len(arrivals)} frames in {args.seconds:g} s; "
          f"gap median {np.median(gaps):.1f} ms, p99 {np.percentile(gaps, 99):.1f} ms, max {gaps.max():.1f} ms; "
          f"deaths {intake.deaths}")


if __name__ == "__main__":
    main()
