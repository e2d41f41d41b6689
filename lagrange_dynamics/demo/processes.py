"""Starting the demo's nodes as processes: where this package's executables are, the environment
that keeps the demo's DDS traffic on this machine and on a domain of its own, and stopping what
was started when the demo ends, however it ends.

Every process started here is kept (:func:`track`); :func:`stop_started` stops those still
running: SIGINT first (a node finishes its recording), SIGKILL after a grace period. The demo's
``main`` calls it last, so an error or a signal in any run leaves nothing behind. Before, a
SIGTERM to the demo ended it at once (rclpy's handler, then the default action) and left the
simulated device, the setpoint source and the node running, reparented to init: a device
simulator at SCHED_FIFO priority that nobody stops. A SIGKILL of the demo is beyond the demo
itself: its nodes then stop themselves within 0.2 s of seeing their parent gone (the demo's pid in
``LAGRANGE_PARENT_PID``, :func:`lagrange_dynamics.ros.process.stop_on_signals`)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from lagrange_dynamics.resources import PACKAGE
from lagrange_dynamics.ros.process import PARENT_PID_ENV

__all__ = ["demo_env", "find_executable", "spawn_node", "stop_started", "track"]

_STARTED: list[subprocess.Popen] = []  # every process this demo started, in order


def demo_env() -> dict[str, str]:
    """The environment for the demo's processes: its own domain id, discovery on this machine only."""
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))  # apart from other runs on this machine
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env[PARENT_PID_ENV] = str(os.getpid())  # the nodes stop themselves if the demo is killed (SIGKILL)
    return env


def find_executable(name: str) -> str:
    """Where this package's executable ``name`` is: beside the running script (a colcon install puts
    them all in ``lib/lagrange_dynamics/``, where ``ros2 run`` looks), beside the interpreter (a pip
    venv's ``bin/``), under each AMENT_PREFIX_PATH prefix, else on PATH."""
    places = [Path(sys.argv[0]).resolve().parent, Path(sys.executable).parent]
    places += [Path(prefix) / "lib" / PACKAGE for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
               if prefix]
    for place in places:
        if (place / name).is_file():
            return str(place / name)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name}: not found in {', '.join(map(str, places))} nor on PATH; "
                                "is lagrange_dynamics installed (pip install, or a sourced colcon workspace)?")
    return found


def spawn_node(name: str, params: dict, remaps: dict, env: dict, log: Path) -> subprocess.Popen:
    """Start this package's node ``name`` with ``-p`` params and ``-r`` remaps, its output into ``log``
    (whose first line is the command: which install ran)."""
    args = [find_executable(name), "--ros-args"]
    for key, value in params.items():
        args += ["-p", f"{key}:={value}"]
    for src, dst in remaps.items():
        args += ["-r", f"{src}:={dst}"]
    stream = log.open("w")
    stream.write(f"# {' '.join(args)}\n")  # which install ran, first line of each node's log
    stream.flush()
    return track(subprocess.Popen(args, stdout=stream, stderr=subprocess.STDOUT, env=env))


def track(process: subprocess.Popen) -> subprocess.Popen:
    """Keep ``process`` for :func:`stop_started`; returns it."""
    _STARTED.append(process)
    return process


def stop_started(grace_s: float = 10.0) -> int:
    """Stop every tracked process still running: SIGINT, then SIGKILL for any still running after
    ``grace_s`` [s]. Returns how many were running."""
    running = [p for p in _STARTED if p.poll() is None]
    for process in running:
        try:
            process.send_signal(signal.SIGINT)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + grace_s
    for process in running:
        try:
            process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    _STARTED.clear()
    return len(running)
