"""A node as its own process: ROS arguments, SIGINT/SIGTERM, spinning, exit codes (0 clean, 2 bad config)."""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from lagrange_dynamics.errors import LagrangeError

__all__ = ["init_ros", "make_executor", "parse_error", "run_node", "spin_until_stopped", "stop_on_signals"]


def parse_error(exc: Exception) -> str:
    """rcl's multi-line argument errors on one line."""
    text = str(exc).strip().splitlines()
    return " ".join(line.strip() for line in text if line.strip()) or type(exc).__name__


PARENT_PID_ENV = "LAGRANGE_PARENT_PID"  # set by a parent that wants its nodes gone with it (the demo)
PARENT_CHECK_S = 0.2


def stop_on_signals() -> threading.Event:
    """An event that SIGINT and SIGTERM set (rclpy's own handlers are off: the node finishes cleanly).

    Also set when the process that started this one is gone, if it asked for that: its pid in
    ``LAGRANGE_PARENT_PID`` and that pid this process's parent at start (a grandchild that
    inherited the variable is not watched). A parent killed with SIGKILL cannot stop its children;
    this way they stop themselves within ``PARENT_CHECK_S`` (the demo's simulated device runs at
    SCHED_FIFO: left running, it would hold a core until someone noticed).
    """
    stop = threading.Event()
    stop.reason = "stopped"  # what set it, for the exit's log line and recorded stop event

    def on_signal(signum, _frame) -> None:
        stop.reason = signal.Signals(signum).name
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    parent = os.environ.get(PARENT_PID_ENV, "")
    if parent.isdigit() and int(parent) == os.getppid():
        def watch() -> None:
            while not stop.wait(PARENT_CHECK_S):
                if os.getppid() != int(parent):
                    print(f"{os.path.basename(sys.argv[0])}: the process that started it (pid {parent}) is gone; "
                          "stopping", file=sys.stderr, flush=True)
                    stop.reason = f"parent {parent} gone"
                    stop.set()
        threading.Thread(target=watch, name="lagrange_parent_watch", daemon=True).start()
    return stop


def spin_until_stopped(executor, stop: threading.Event) -> None:
    """Spin ``executor`` until ``stop`` is set or rclpy shuts down."""
    try:
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def init_ros(argv: list[str], program: str) -> bool:
    """rclpy.init with rclpy's signal handlers off; False (the reason printed) if rcl refuses the arguments."""
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl's argument parser: an unreadable --params-file, a bad -p
        print(f"{program}: error: cannot read the ROS arguments (--params-file, -p): {parse_error(exc)}",
              file=sys.stderr)
        return False
    return True


def make_executor(kind: str):
    """"events" (rclpy's EventsExecutor: less CPU, lower latency) or "single" (SingleThreadedExecutor)."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def run_node(factory: Callable[[], Node], argv: list[str] | None, program: str, executor: str = "events") -> int:
    """Run one node until SIGINT/SIGTERM (exit 0), or exit 2 saying why it cannot start.

    Args:
        factory: builds the node (raises LagrangeError, ValueError or a ParameterException on bad config).
        program: the executable's name, for error lines. executor: "events" or "single".
    """
    argv = argv if argv is not None else sys.argv
    ours = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in ours or "--help" in ours:
        module = sys.modules.get(getattr(factory, "__module__", ""))
        text = re.sub(r":\w+:`([^`]*)`", r"\1", (getattr(module, "__doc__", None) or program)).replace("``", "")
        print(f"usage: {program} [--ros-args ...]\n\n{text.strip()}\n\nParameters: doc/nodes.md.")
        return 0
    if not init_ros(argv, program):
        return 2
    stop = stop_on_signals()
    try:
        node = factory()
    except (LagrangeError, ValueError, rclpy.exceptions.ParameterException) as exc:
        print(f"{program}: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    spinner = make_executor(executor)
    spinner.add_node(node)
    try:
        spin_until_stopped(spinner, stop)
    finally:
        spinner.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
