"""A raw subscription taken in a child process of the node's own, handed over through a pipe.

Why: rclpy's executor takes a ``raw`` subscription's message and copies it into a Python ``bytes``
while holding the GIL (rclpy's ``src/rclpy/subscription.cpp``): for a 6.5 MB JointTrajectory that
held every other thread of the process, the cycle included, for 3 ms. Calling rcl directly to take
with the GIL released would need rcl's C structures declared by hand in the process that commands
motors, where a different rcl/rmw layout is memory corruption, not an error. So the take happens in
a child process with a normal rclpy subscription (public API only, its own GIL), and the bytes come
to the node through a pipe: the node's reading thread reads each message with ``os.readv`` into a
fresh buffer, and the kernel's copy runs with the GIL released. Only a fixed 48-byte header and the
Python around the reads hold the GIL (microseconds, independent of the message's size).

The child (``python -c … lagrange_dynamics.ros.intake_process CONFIG``, :mod:`lagrange_dynamics.child_process`)
is a node named ``<owner>_<suffix>`` in the owner's namespace, with the process's ``--enclave``
(SROS2), subscribed to the topic as the owner resolved it, with the QoS the owner's overrides gave.
It starts at normal scheduling (SCHED_OTHER) with the CPU affinity the node started with, set as
its interpreter's first statement, before its imports: never the cycle's SCHED_FIFO or cores
(``thread_priority``, ``cpu_affinity``), whichever thread of the node starts it.

Frames (:mod:`lagrange_dynamics.frame_pipe`) travel on a pipe of their own, the child's descriptor
named in its config (``pass_fds``); the child's stdout and stderr are the node's, where the
middleware's and Python's own messages go (a frame stream on stdout was corrupted by Fast DDS's
error for a missing ``FASTRTPS_DEFAULT_PROFILES_FILE``, and every trajectory was then ignored
while diagnostics said OK). A message frame carries the source and received timestamps and the
publication and reception sequence numbers (−1 where the middleware does not say). The child
writes a heartbeat every 100 ms from its own spinning loop. The owner bounds the messages
(:meth:`IntakeProcess.limit_messages`): the child does not send a longer one but says so (a
REFUSED frame, the owner's ``on_refused``), and a longer frame reaching the reader is a protocol
error.

The child's death is never a silent loss, and neither is anything that makes its stream
untrustworthy: the stream ending, a bad magic word, another protocol version, an unknown kind,
an oversize frame, a short read, a failed read, or no frame for :data:`FRAME_DEADLINE_S`
(:data:`STARTUP_DEADLINE_S` until its first heartbeat, while it imports and joins the graph) are
each counted as its death: it is killed, :attr:`IntakeProcess.deaths` counts it, :attr:`IntakeProcess.last_death`
says what happened, the owner's log gets an ERROR, and the child is started again (at most once a
second); what was published meanwhile is lost, and the node's diagnostics say so (ERROR in that
period, naming it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Callable, NoReturn

from lagrange_dynamics.child_process import module_command, start_child
from lagrange_dynamics.frame_pipe import (END_OF_STREAM, HEARTBEAT_PERIOD_S, FrameError, FrameReader, FrameWriter,
                                          Kind)
from lagrange_dynamics.realtime import mark_auxiliary
from lagrange_dynamics.ros.child_node import OWNER_WAIT_S, stop_child, wait_for_owner

__all__ = ["FRAME_DEADLINE_S", "IntakeProcess", "STARTUP_DEADLINE_S", "UNLIMITED_MESSAGE_BYTES"]

RESTART_PERIOD_S = 1.0
LEAVE_TIMEOUT_S = 2.0  # the child's orderly leave after its stdin closes; then it exits regardless
FRAME_DEADLINE_S = 2.0
"""[s] without any byte from a running child (20 heartbeats missed): it is hung. Heartbeat gaps
measured by ``benchmarks/intake_heartbeats.py`` on 2026-12-22 (this 2-core machine, shared with
other test runs, load average 8–12): max 107 ms, and 128 ms with two more busy loops; 2 s is a
margin of 15 over the worst, for machines busier still."""
STARTUP_DEADLINE_S = 20.0
"""[s] for a new child's first heartbeat: its imports, rclpy's start and its subscription (1.9 s,
and 3.0 s with two more busy loops, in the same measurement)."""
UNLIMITED_MESSAGE_BYTES = (1 << 31) - 1
"""The bound before :meth:`IntakeProcess.limit_messages` set one [bytes] (a CDR sequence's 32-bit size)."""
_END_WAIT_S = 1.0  # after the end of its stream, how long the child may take to exit before it is killed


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
                 callback: Callable[[memoryview, dict], None], logger, ros_arguments: list[str] | None = None,
                 owner: str | None = None) -> None:
        self.topic_name = topic
        self.node_name = node_name  #: the child's node, on the graph while the child runs
        self._config = {"node": node_name, "namespace": namespace, "type": msg_type, "topic": topic,
                        "qos": qos, "ros_arguments": list(ros_arguments or []), "max_message_bytes": None,
                        "owner": owner}
        self._callback = callback
        self._on_refused: Callable[[int, int], None] | None = None
        self._logger = logger
        self._closing = threading.Event()
        self._lock = threading.Lock()  # the child, its pipes and the bound, changed together
        self.deaths = 0  #: children that died or were killed (each said in last_death and the log)
        self.last_death: str | None = None  #: what happened to the last one that died
        self.delivered = 0  #: messages handed to the callback
        self.refused = 0  #: messages the child did not send: longer than the bound
        self._beating = threading.Event()  # the current child has sent a heartbeat: its subscription exists
        self._child: subprocess.Popen | None = None
        self._frames: int | None = None  # the read end of the current child's frame pipe
        self._child_bound: int | None = None  # the bound the current child was started with
        self._start_child()
        self._thread = threading.Thread(target=self._read_loop, name=f"{node_name}_read", daemon=True)
        self._thread.start()

    def _start_child(self) -> None:
        """Start a child with a frame pipe of its own; raises OSError when it cannot be started."""
        read_end, write_end = os.pipe()
        try:  # fewer, larger reads of a long trajectory (Linux; up to pipe-max-size, 1 MB)
            import fcntl
            fcntl.fcntl(read_end, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
        except (OSError, ImportError):
            pass
        try:
            with self._lock:
                if self._closing.is_set():  # close() came first: no child after it
                    os.close(read_end)
                    return
                self._beating.clear()  # before the child exists: a beat read from now on is its
                config = json.dumps({**self._config, "frame_fd": write_end})
                # stdout and stderr are the node's: the child's log lines, and whatever the
                # middleware prints, show where the node's do (and no pipe that nobody drains)
                self._child = start_child(  # the fork and exec at normal scheduling too
                    module_command("lagrange_dynamics.ros.intake_process", config, normal_scheduling=True),
                    stdin=subprocess.PIPE, pass_fds=(write_end,), env=dict(os.environ))
                self._frames = read_end
                self._child_bound = self._config["max_message_bytes"]  # the one the child starts with
        except BaseException:
            os.close(read_end)
            raise
        finally:
            os.close(write_end)  # the child's only: its end of the stream is the child's exit

    @property
    def pid(self) -> int | None:
        """The child's process id (None before it started)."""
        child = self._child
        return None if child is None else child.pid

    def limit_messages(self, max_bytes: int, on_refused: Callable[[int, int], None] | None = None) -> None:
        """Bound the messages to ``max_bytes`` [bytes]: the child sends none longer, and calls
        ``on_refused(length, max_bytes)`` here for each it did not send (else an ERROR in the log);
        a longer frame read is a protocol error (the child's death). For this child and every
        later one."""
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or not 0 <= max_bytes <= UNLIMITED_MESSAGE_BYTES:
            raise ValueError(f"max_bytes: not an integer in [0, {UNLIMITED_MESSAGE_BYTES}], got {max_bytes!r}")
        with self._lock:
            self._config["max_message_bytes"] = max_bytes
            self._on_refused = on_refused
            child = self._child
            if child is not None:  # the child applies it from its next message on, and says so (a LIMIT frame)
                try:
                    child.stdin.write((json.dumps({"max_message_bytes": max_bytes}) + "\n").encode())
                    child.stdin.flush()
                except (OSError, ValueError):
                    pass  # it is dying: the next one starts with the bound in its config

    def is_running(self) -> bool:
        """Whether the current child has beaten once: its node and subscription exist (its participant is
        on the graph), as :func:`~lagrange_dynamics.ros.child_node.wait_until_running` needs."""
        return self._beating.is_set()

    def _deliver(self, reader: FrameReader) -> str:
        """Hand every message of the current child to the callback until its stream fails; returns why."""
        deadline = STARTUP_DEADLINE_S
        while True:
            try:
                frame = reader.read(deadline)
            except FrameError as exc:
                return str(exc)
            if frame.kind is Kind.HEARTBEAT:
                deadline = FRAME_DEADLINE_S  # its loop runs (a LIMIT frame may come before, during its imports)
                self._beating.set()
            elif frame.kind is Kind.LIMIT:
                reader.max_payload = frame.length  # the frames after this one obey it
            elif frame.kind is Kind.REFUSED:
                self.refused += 1
                if self._on_refused is not None:
                    self._call(self._on_refused, frame.length, reader.max_payload)
                else:
                    self._logger.error(f"intake of {self.topic_name}: a message of {frame.length} bytes, more than "
                                       f"{reader.max_payload}, was not taken")
            elif frame.kind is Kind.MESSAGE:
                source, received, publication, reception = frame.values
                info = {"source_timestamp": source, "received_timestamp": received,
                        "publication_sequence_number": None if publication < 0 else publication,
                        "reception_sequence_number": None if reception < 0 else reception}
                self.delivered += 1
                self._call(self._callback, memoryview(frame.payload), info)

    def _call(self, function: Callable, *args) -> None:
        try:
            function(*args)
        except Exception as exc:  # noqa: BLE001 - one bad delivery must not end the intake
            self._logger.error(f"intake of {self.topic_name}: callback failed: {type(exc).__name__}: {exc}")

    def _end_child(self, reason: str) -> str:
        """Make sure the current child is gone (killed unless it already exited); how it ended."""
        with self._lock:
            child, frames = self._child, self._frames
            self._child = self._frames = None
            self._beating.clear()  # no child runs until the next one beats
        if frames is not None:
            os.close(frames)
        if child is None:
            return reason
        ended = reason == END_OF_STREAM
        try:
            code = child.wait(timeout=_END_WAIT_S if ended else 0)
            how = f"exit code {code}" if ended else f"{reason}; exit code {code}"
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
            how = f"{reason}; killed"
        try:
            child.stdin.close()
        except OSError:
            pass
        return how

    def _read_loop(self) -> None:
        mark_auxiliary("traj_intake_rd")  # below the cycle under thread_priority (lagrange_dynamics.realtime)
        while not self._closing.is_set():
            bound = self._child_bound
            reason = self._deliver(FrameReader(self._frames, UNLIMITED_MESSAGE_BYTES if bound is None else bound))
            if self._closing.is_set():
                return
            self._died(self._end_child(reason))
            while True:  # at most once a second
                if self._closing.wait(RESTART_PERIOD_S):
                    return
                try:
                    self._start_child()
                    break
                except OSError as exc:
                    self._died(f"cannot start it: {exc}")

    def _died(self, how: str) -> None:
        self.last_death = how  # before the count: whoever sees the count sees its reason
        self.deaths += 1
        self._logger.error(f"the intake process of {self.topic_name} ended ({how}): "
                           f"restarting it; messages published meanwhile are lost")

    def close(self, timeout: float = 5.0) -> None:
        """Stop the child (its stdin closes; then SIGTERM, then SIGKILL) and the reading thread. Idempotent."""
        with self._lock:  # no child is started after this (_start_child)
            if self._closing.is_set():
                return
            self._closing.set()
            child = self._child
        if child is not None:
            stop_child(child, timeout)
        self._thread.join(timeout=timeout)
        with self._lock:
            frames, self._frames = self._frames, None
        if frames is not None:
            os.close(frames)


def _child_main(config_text: str) -> NoReturn:
    """The child: subscribe raw, write each message as a frame on the frame pipe, a heartbeat every
    100 ms; apply the bounds that come as lines on stdin; end when stdin closes."""
    config = json.loads(config_text)
    writer = FrameWriter(config["frame_fd"])
    limit = [config["max_message_bytes"]]  # changed by the stdin watcher, under the writer's lock
    leaving = threading.Event()
    starting = threading.Lock()  # held while rclpy starts (its participant, its shared memory)
    started = threading.Event()

    def watch_stdin() -> None:  # bounds from the parent, until it closes our stdin (or dies): then leave
        try:
            for line in sys.stdin.buffer:
                bound = int(json.loads(line)["max_message_bytes"])
                with writer.locked():
                    limit[0] = bound
                    writer.write(Kind.LIMIT, length=bound)
        except (OSError, ValueError, KeyError, TypeError):
            pass  # the parent is gone, or wrote what it never writes: leave
        with starting:
            if not started.is_set():
                os._exit(0)  # closed while we import: nothing on the graph to leave yet, so at once
        leaving.set()
        time.sleep(LEAVE_TIMEOUT_S)  # the orderly leave below is stuck: exit regardless
        os._exit(0)

    threading.Thread(target=watch_stdin, daemon=True).start()
    import importlib
    import rclpy  # the heavy imports, after the watcher: a close meanwhile ends us at once
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    with starting:
        rclpy.init(args=["intake", *config["ros_arguments"]],
                   signal_handler_options=SignalHandlerOptions.NO)  # SIGINT stays ignored: the parent stops us
        started.set()
    node = rclpy.create_node(config["node"], namespace=config["namespace"], use_global_arguments=False,
                             start_parameter_services=False, enable_rosout=False)
    q = config["qos"]
    qos = QoSProfile(history=HistoryPolicy(q["history"]), depth=q["depth"],
                     reliability=ReliabilityPolicy(q["reliability"]), durability=DurabilityPolicy(q["durability"]))

    def forward(raw: bytes, info) -> None:
        seq = lambda v: -1 if v is None or v >= 2**63 else int(v)  # noqa: E731 - unsupported → −1
        values = (int(info.get("source_timestamp", 0)), int(info.get("received_timestamp", 0)),
                  seq(info.get("publication_sequence_number")), seq(info.get("reception_sequence_number")))
        with writer.locked():
            if limit[0] is not None and len(raw) > limit[0]:
                writer.write(Kind.REFUSED, length=len(raw), values=values)
            else:
                writer.write(Kind.MESSAGE, raw, values=values)

    if wait_for_owner(node, config.get("owner"), leaving=leaving.is_set) is False:  # child_node.wait_for_owner
        node.get_logger().warning(f"owner {config.get('owner')!r} not seen on the graph within {OWNER_WAIT_S:.0f} s: "
                                  "subscribing anyway")
    package, _, name = config["type"].split("/")
    msg_type = getattr(importlib.import_module(f"{package}.msg"), name)
    node.create_subscription(msg_type, config["topic"], forward, qos, raw=True)

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    next_beat = 0.0
    try:
        while not leaving.is_set():
            now = time.monotonic()
            if now >= next_beat:  # from this loop: a hung loop stops them (the parent then kills us)
                writer.write(Kind.HEARTBEAT)
                next_beat = now + HEARTBEAT_PERIOD_S
            executor.spin_once(timeout_sec=max(0.0, next_beat - time.monotonic()))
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
