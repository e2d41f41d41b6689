"""A raw subscription taken in a child process of the node's own, handed over through a pipe.

Why: rclpy's executor takes a ``raw`` subscription's message and copies it into a Python ``bytes``
while holding the GIL (rclpy's ``src/rclpy/subscription.cpp``): for a 6.5 MB JointTrajectory that
held every other thread of the process, the cycle included, for 3 ms. Calling rcl directly to take
with the GIL released would need rcl's C structures declared by hand in the process that commands
motors, where a different rcl/rmw layout is memory corruption, not an error. So the take happens in
a child process with a normal rclpy subscription (public API only, its own GIL), and the bytes come
to the node through a pipe: the node's reading thread reads each message with ``os.readv`` into a
fresh buffer, and the kernel's copy runs with the GIL released. Only a fixed 40-byte header and the
Python around the reads hold the GIL (microseconds, independent of the message's size).

The child (``python -m lagrange_dynamics.ros.intake_process CONFIG``) is a node named
``<owner>_<suffix>`` in the owner's namespace, with the process's ``--enclave`` (SROS2), subscribed to
the topic as the owner resolved it, with the QoS the owner's overrides gave. Frames on its stdout:
``<5q`` header (length, source timestamp, received timestamp, publication and reception sequence
numbers; −1 where the middleware does not say) and the serialised message.

A child that dies (killed, crashed, its pipe broken) is never a silent loss: :attr:`IntakeProcess.deaths`
counts it, :attr:`IntakeProcess.last_death` says how it ended, the owner's log gets an ERROR, and
the child is started again (at most once a second); what was published meanwhile is lost, and the
node's diagnostics say so (ERROR in that period).
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from typing import Callable, NoReturn

import numpy as np

from lagrange_dynamics.child_process import module_command
from lagrange_dynamics.realtime import mark_auxiliary

__all__ = ["IntakeProcess"]

HEADER = struct.Struct("<5q")
RESTART_PERIOD_S = 1.0
LEAVE_TIMEOUT_S = 2.0  # the child's orderly leave after its stdin closes; then it exits regardless


class IntakeProcess:
    """Takes ``topic`` (already resolved) in a child process; ``callback(data, info)`` runs on a
    reading thread of this process for every message: ``data`` a memoryview of the serialised
    message, ``info`` rclpy's message info dict.

    Args:
        node_name, namespace: the child node's name. msg_type: ``pkg/msg/Type``. qos: a dict of
            ``history``, ``depth``, ``reliability``, ``durability`` (rclpy's enum values).
        ros_arguments: ROS arguments for the child's ``rclpy.init`` (its ``--enclave``).
        logger: the owner's logger (errors are said there).
    """

    def __init__(self, node_name: str, namespace: str, msg_type: str, topic: str, qos: dict,
                 callback: Callable[[memoryview, dict], None], logger, ros_arguments: list[str] | None = None) -> None:
        self.topic_name = topic
        self.node_name = node_name  #: the child's node, on the graph while the child runs
        self._config = json.dumps({"node": node_name, "namespace": namespace, "type": msg_type, "topic": topic,
                                   "qos": qos, "ros_arguments": list(ros_arguments or [])})
        self._callback = callback
        self._logger = logger
        self._closing = threading.Event()
        self.deaths = 0
        self.last_death: str | None = None
        self.delivered = 0
        self._child: subprocess.Popen | None = None
        self._start_child()
        self._thread = threading.Thread(target=self._read_loop, name=f"{node_name}_read", daemon=True)
        self._thread.start()

    def _start_child(self) -> None:
        # stderr is the node's own: the child's log lines show where the node's do (and a pipe that
        # nobody drains could block it)
        self._child = subprocess.Popen(module_command("lagrange_dynamics.ros.intake_process", self._config),
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(os.environ))
        try:  # fewer, larger reads of a long trajectory (Linux; up to pipe-max-size, 1 MB)
            import fcntl
            fcntl.fcntl(self._child.stdout.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
        except (OSError, ImportError):
            pass

    @property
    def pid(self) -> int | None:
        """The child's process id (None before it started)."""
        return None if self._child is None else self._child.pid

    def _read_exact(self, fd: int, buffer: memoryview) -> bool:
        """Fill ``buffer`` from ``fd`` (os.readv releases the GIL); False at the end of the stream."""
        done = 0
        while done < len(buffer):
            got = os.readv(fd, [buffer[done:]])
            if got == 0:
                return False
            done += got
        return True

    def _read_loop(self) -> None:
        mark_auxiliary("traj_intake_rd")  # below the cycle under thread_priority (lagrange_dynamics.realtime)
        header = bytearray(HEADER.size)
        while not self._closing.is_set():
            child = self._child
            fd = child.stdout.fileno()
            while self._read_exact(fd, memoryview(header)):
                length, source, received, publication, reception = HEADER.unpack(header)
                data = np.empty(length, dtype=np.uint8)  # not zero-filled: its pages are touched by the read
                if not self._read_exact(fd, memoryview(data)):
                    break
                info = {"source_timestamp": source, "received_timestamp": received,
                        "publication_sequence_number": None if publication < 0 else publication,
                        "reception_sequence_number": None if reception < 0 else reception}
                self.delivered += 1
                try:
                    self._callback(memoryview(data), info)
                except Exception as exc:  # noqa: BLE001 - one bad delivery must not end the intake
                    self._logger.error(f"intake of {self.topic_name}: callback failed: {type(exc).__name__}: {exc}")
            if self._closing.is_set():
                return
            code = child.wait()
            child.stdout.close()
            self.last_death = f"exit code {code}"
            self.deaths += 1
            self._logger.error(f"the intake process of {self.topic_name} ended ({self.last_death}): "
                               f"restarting it; messages published meanwhile are lost")
            time.sleep(RESTART_PERIOD_S)
            if self._closing.is_set():
                return
            self._start_child()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the child (its stdin closes; then SIGTERM, then SIGKILL) and the reading thread. Idempotent."""
        if self._closing.is_set():
            return
        self._closing.set()
        child = self._child
        if child is not None:
            try:
                child.stdin.close()
            except OSError:
                pass
            try:
                child.wait(timeout=timeout / 2)
            except subprocess.TimeoutExpired:
                child.send_signal(signal.SIGTERM)
                try:
                    child.wait(timeout=timeout / 2)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()
        self._thread.join(timeout=timeout)
        if child is not None and not child.stdout.closed:
            child.stdout.close()


def _child_main(config_text: str) -> NoReturn:
    """The child: subscribe raw, write each message as a frame to stdout; end when stdin closes."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    import importlib

    config = json.loads(config_text)
    try:  # the node's thread_priority is for its cycle: the intake runs at normal priority (issue 17 point 11)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    out = sys.stdout.buffer.raw if hasattr(sys.stdout.buffer, "raw") else sys.stdout.buffer
    fd = out.fileno()
    rclpy.init(args=["intake", *config["ros_arguments"]])
    node = rclpy.create_node(config["node"], namespace=config["namespace"], use_global_arguments=False,
                             start_parameter_services=False, enable_rosout=False)
    q = config["qos"]
    qos = QoSProfile(history=HistoryPolicy(q["history"]), depth=q["depth"],
                     reliability=ReliabilityPolicy(q["reliability"]), durability=DurabilityPolicy(q["durability"]))

    def write_all(data) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]

    def forward(raw: bytes, info) -> None:
        seq = lambda v: -1 if v is None or v >= 2**63 else int(v)  # noqa: E731 - unsupported → −1
        write_all(HEADER.pack(len(raw), int(info.get("source_timestamp", 0)), int(info.get("received_timestamp", 0)),
                              seq(info.get("publication_sequence_number")), seq(info.get("reception_sequence_number"))))
        write_all(raw)

    package, _, name = config["type"].split("/")
    msg_type = getattr(importlib.import_module(f"{package}.msg"), name)
    node.create_subscription(msg_type, config["topic"], forward, qos, raw=True)

    leaving = threading.Event()

    def watch_stdin() -> None:  # the parent closed our stdin (or died): leave the graph, then exit
        sys.stdin.buffer.read()
        leaving.set()
        time.sleep(LEAVE_TIMEOUT_S)  # the orderly leave below is stuck: exit regardless
        os._exit(0)

    threading.Thread(target=watch_stdin, daemon=True).start()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not leaving.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException, BrokenPipeError):
        pass
    # Leave in rclpy's order (no spinning, then the node, then the context): the participant says
    # goodbye, so its peers drop it at once instead of at the end of its lease (20 s later, at an
    # arbitrary moment of theirs), and Fast DDS unlinks its shared-memory segment (os._exit left one
    # of 0.5 MB in /dev/shm per run of the node).
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    rclpy.try_shutdown()
    os._exit(0)  # no interpreter teardown: nothing else here needs it


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent's terminal Ctrl-C: the parent stops us
    _child_main(sys.argv[1])
