"""The recorder in a process of its own, so that writing MCAP never competes with the cycle for the GIL.

:class:`RecorderProcess` keeps :class:`~.recorder.TorqueRecorder`'s interface (``add_topic``,
``write``, ``stats``, ``backlog``, ``error``, ``paths``, ``close``) and adds :meth:`~RecorderProcess.poll`.
The node's process runs no thread for it: ``write`` serialises what is not serialised yet, in the
caller, and copies the frame into a shared-memory ring (:mod:`.shm_ring`: a copy and a few stores,
no system call, no wake-up; a payload above 64 KiB, a long trajectory, is copied by the kernel with
the GIL released); a full ring refuses the message, counted as dropped (``record_dropped`` in the
node's diagnostics), never a wait. A child interpreter
(``python -m lagrange_dynamics.recording.writer_process``) polls the ring every ``poll_period``
(10 ms), hands the frames to a TorqueRecorder and puts its counts and errors in the same shared
memory every ``report_period`` (0.2 s), where :meth:`~RecorderProcess.poll` reads them (the node's
diagnostics timer calls it: no reading thread, no system call but one ``waitpid``).

Scheduling of the child: its reading thread runs at nice 10; the TorqueRecorder's writer thread
(MCAP encoding, compression, file writes) runs under ``SCHED_IDLE``, on CPU time that nothing else
wants, so that a thread of the node or its driver that wakes preempts it at once. At nice 10 it
did not: recording raised the node's p99 latency 1.5× at normal scheduling on the 2-core
machine, against 1.02× with a child that read the frames and discarded them (doc/safety.md, rule
13). On a machine that is never idle the reading thread catches up itself (an unprivileged
thread may not leave ``SCHED_IDLE``, but threads keep the policy they were created with): with
more than ``_CATCH_UP_HIGH`` messages waiting it writes them down to ``_CATCH_UP_LOW``, and at
the end it writes the rest, so nothing is lost to the idle policy.

Frames (kind 1 declares topic ``index``, payload JSON topic, type and QoS; kind 2 is one
serialised message) keep the order in which the node's threads committed them. The child's stdin
is a pipe the parent never writes to: its end of file is the end of the recording, an orderly
``close`` or the parent's death, SIGKILL included. The child then takes every frame committed
(a frame a killed writer was still copying, and any after it, are not: they were not handed over),
finishes the file and exits, so a node killed with SIGKILL still leaves a finished file holding
everything it had handed over. The child ignores SIGINT and SIGTERM (a terminal's Ctrl-C reaches
the whole process group). Child → parent on its stdout, one JSON object a line: ``{"ready": …}``
(or ``{"refused": …}`` and exit 2) at start, ``{"closed": …}`` at the end; a parent gone by then
is no error (nothing is printed).
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from lagrange_dynamics.child_process import module_command
from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.recording.recorder import RecorderStats
from lagrange_dynamics.recording.schemas import ros2msg_schema
from lagrange_dynamics.recording.shm_ring import REPORT_BYTES, RingReader, RingWriter, create_ring_memory

__all__ = ["DEFAULT_RING_BYTES", "RecorderProcess"]

DEFAULT_RING_BYTES = 16 * 1024 * 1024  # ~10 s of a 1 kHz node's inputs and outputs; a 20,000-point trajectory twice
_TOPIC, _MESSAGE = 1, 2
_MAX_TOPICS = 65535  # the frame's topic index is 16 bits
_NICE = 10
_CATCH_UP_HIGH, _CATCH_UP_LOW = 1000, 100  # messages waiting in the child's recorder (0.5 s at 2 kHz)
_REPORTED_PATHS = 64  # the newest file names in each report (all of them at the end)


class RecorderProcess:
    """:class:`~.recorder.TorqueRecorder` run in a child process (see the module docstring).

    Args: ``path``, ``split_bytes``, ``split_seconds`` as TorqueRecorder's; ``ring_bytes``: the
    shared-memory ring [bytes] (a multiple of 32; messages are refused while it is full);
    ``start_timeout`` [s] for the child to open the file.

    Raises:
        RecordingError: the child could not create the file (its reason), or did not start.
    """

    def __init__(self, path: str | Path, *, split_bytes: int = 0, split_seconds: float = 0.0,
                 ring_bytes: int = DEFAULT_RING_BYTES, start_timeout: float = 30.0) -> None:
        config = {"path": str(path), "split_bytes": int(split_bytes), "split_seconds": float(split_seconds)}
        try:
            memory = create_ring_memory(ring_bytes)
        except OSError as exc:
            raise RecordingError(f"no shared memory for the recorder's ring of {ring_bytes} bytes: "
                                 f"{exc.strerror or exc}") from None
        try:
            self._ring = RingWriter(memory)
        except RuntimeError as exc:  # not x86-64 (shm_ring.py)
            os.close(memory)
            raise RecordingError(str(exc)) from None
        try:
            self._child = subprocess.Popen(module_command(__name__, json.dumps(config), str(memory)),
                                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None,
                                           pass_fds=(memory,), bufsize=0)
        except OSError as exc:
            self._ring.close()
            raise RecordingError(f"cannot start the writer process: {exc.strerror or exc}") from None
        self._out = b""  # the child's stdout, read so far and not yet a whole line
        first = self._read_line(time.monotonic() + start_timeout)
        if "ready" not in first:
            self._child.stdin.close()
            try:
                self._child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._child.kill()
                self._child.wait()
            self._ring.close()
            raise RecordingError(first.get("refused", f"the writer process did not start (exit {self._child.returncode})"))
        ready = first["ready"]
        self.path, self.renamed, self.bag_directory = Path(ready["path"]), ready["renamed"], ready["bag_directory"]
        self.paths: list[Path] = [Path(p) for p in ready["paths"]]
        self.stats = RecorderStats(files=len(self.paths))
        self._child_error: str | None = None
        self._own_error: str | None = None
        self._child_backlog = 0
        self._child_dropped = 0
        self._dropped = 0  # refused here: not declared, closed, stopped, or unserialisable
        #: times the child's reading thread wrote because its idle-priority writer fell behind
        self.catch_ups = 0
        self._topics: dict[str, int] = {}
        self._topic_lock = threading.Lock()
        self._closed = False

    # --- caller side (same interface as TorqueRecorder) ------------------------------------------------
    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: str = "") -> None:
        """Declare a topic (``pkg/msg/Type``) before its first :meth:`write` (a declaration the ring
        has no room for is not kept: the next :meth:`has_topic` is False, and the caller tries again).

        Raises:
            RecordingError: no ``.msg`` definition is installed for the type, or too many topics.
        """
        ros2msg_schema(type_name)  # check now, in the caller
        payload = json.dumps({"topic": topic, "type": type_name, "qos": offered_qos_profiles}).encode()
        with self._topic_lock:  # callers on several threads: one index per topic, declared before its messages
            if topic in self._topics:
                return
            index = len(self._topics)
            if index > _MAX_TOPICS:
                raise RecordingError(f"{topic}: more than {_MAX_TOPICS + 1} topics to record")
            if self._ring.put(_TOPIC, index, 0, 0, payload):
                self._topics[topic] = index
            else:
                self._count_drop(here=False)

    def has_topic(self, topic: str) -> bool:
        """Whether :meth:`add_topic` was called for ``topic`` (and its declaration handed over)."""
        return topic in self._topics

    @property
    def backlog(self) -> int:
        """Messages handed over and not yet written: in the ring, or in the child (as of the last :meth:`poll`)."""
        return self._ring.waiting + self._child_backlog

    @property
    def error(self) -> str | None:
        """Why recording stopped (the child's error, or its death as of the last :meth:`poll`), else None."""
        return self._child_error or self._own_error

    def write(self, topic: str, data: bytes | memoryview | Callable[[], bytes], log_time_ns: int,
              publish_time_ns: int | None = None) -> bool:
        """Hand one serialised message (or a function that serialises it, called here) to the writer
        process: copied into the ring, never a wait, any thread.

        Returns False, and counts the message as dropped, if the ring is full, the topic undeclared,
        or recording stopped or closed."""
        index = self._topics.get(topic)
        if self._closed or index is None or self.error is not None:
            self._count_drop()
            return False
        if callable(data):
            try:
                data = data()
            except Exception as exc:  # noqa: BLE001 - a message that cannot be serialised stops the recording, named
                self._own_error = self._own_error or f"cannot serialise a message on {topic}: {type(exc).__name__}: {exc}"
                self._count_drop()
                return False
        if not self._ring.put(_MESSAGE, index, log_time_ns, publish_time_ns or log_time_ns, data):
            self._count_drop(here=False)  # the ring counted it
            return False
        self.stats.queued += 1  # a counter for diagnostics: an increment lost to a thread switch is harmless
        return True

    def _count_drop(self, here: bool = True) -> None:
        self._dropped += here
        self.stats.dropped = self._dropped + self._ring.refused + self._child_dropped

    def poll(self) -> None:
        """Take the child's last report (counts, files, error) from the shared memory, and notice a
        child that exited. Non-blocking; call it now and then (the node's diagnostics timer does)."""
        report = self._ring.read_report() if not self._closed else None
        if report is not None:
            self._apply(json.loads(report))
        if not self._closed and self._own_error is None and self._child.poll() is not None:
            self._own_error = f"the writer process exited with {self._child.returncode}; nothing more is recorded"

    def _apply(self, stats: dict) -> None:
        self._child_backlog = stats["backlog"]
        self._child_dropped = stats["dropped"]
        self.catch_ups = stats.get("catch_ups", 0)
        self.stats.written, self.stats.files = stats["written"], stats["files"]
        self.stats.dropped = self._dropped + self._ring.refused + self._child_dropped
        tail = [Path(p) for p in stats["paths"]]
        self.paths = self.paths[:max(stats["files"] - len(tail), 0)] + tail
        if stats["error"]:
            self._child_error = stats["error"]

    def close(self, timeout: float = 30.0) -> None:
        """Stop taking messages, let the child take what is in the ring and finish the file, wait for it.
        Idempotent."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + timeout
        self._ring.stop()  # the frames other threads are copying are committed first
        try:
            self._child.stdin.close()  # end of file: the child takes the rest and finishes
        except OSError:
            pass
        closed = {}
        while "closed" not in closed and (line := self._read_line(deadline)):
            closed = line
        try:
            self._child.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            self._child.kill()
            self._child.wait()
            self._own_error = self._own_error or f"the writer process did not finish within {timeout:g} s"
        if "closed" in closed:
            self._apply(closed["closed"])
        elif self._own_error is None and self._child.returncode != 0:
            self._own_error = f"the writer process exited with {self._child.returncode}; the file may be unfinished"
        self._child.stdout.close()
        self._ring.close()

    def __enter__(self) -> "RecorderProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _read_line(self, deadline: float) -> dict:
        """The child's next JSON line on its stdout (lines that are not JSON objects are skipped),
        or {} at end of file or at ``deadline`` (monotonic [s])."""
        fd = self._child.stdout.fileno()
        while True:
            while b"\n" in self._out:
                line, self._out = self._out.split(b"\n", 1)
                try:
                    message = json.loads(line)
                except ValueError:  # not ours (a library printing to stdout): skipped
                    continue
                if isinstance(message, dict):
                    return message
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([fd], [], [], wait)[0]:
                return {}
            chunk = os.read(fd, 65536)
            if not chunk:
                return {}
            self._out += chunk


# --- the child ----------------------------------------------------------------------------------------
class _ParentLines:
    """The child's lines to its parent (stdout). A parent already gone is no error: from then on
    stdout is /dev/null, so that nothing (not even the interpreter's last flush) raises BrokenPipeError."""

    def __init__(self) -> None:
        self.gone = False

    def send(self, key: str, value) -> None:
        if self.gone:
            return
        data = (json.dumps({key: value}) + "\n").encode()
        try:
            while data:
                data = data[os.write(1, data):]
        except OSError:  # EPIPE (SIGPIPE is ignored in Python): nobody reads any more
            self.gone = True
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.close(devnull)


def _stats(recorder, counters: dict, paths_kept: int | None) -> dict:
    stats = recorder.stats
    paths = [str(p) for p in recorder.paths]
    return {"written": stats.written, "dropped": stats.dropped, "files": stats.files, "backlog": recorder.backlog,
            "error": recorder.error, "paths": paths if paths_kept is None else paths[-paths_kept:], **counters}


def _report(ring: RingReader, recorder, counters: dict) -> None:
    """Put the counts in the shared memory (the newest file names: as many as fit)."""
    kept = _REPORTED_PATHS
    while True:
        data = json.dumps(_stats(recorder, counters, kept)).encode()
        if len(data) <= REPORT_BYTES or kept == 1:
            break
        kept //= 2
    ring.publish_report(data[:REPORT_BYTES])


def child_main(config_json: str, ring_fd: int, poll_period: float = 0.01, report_period: float = 0.2) -> int:
    """Run a TorqueRecorder fed from the ring until end of file on stdin (see the module docstring)."""
    from lagrange_dynamics.recording.recorder import TorqueRecorder
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:
        os.nice(_NICE)  # background work: the node and its driver come first on a busy machine
    except OSError:
        pass
    parent = _ParentLines()
    config = json.loads(config_json)
    ring = RingReader(ring_fd)
    try:
        recorder = TorqueRecorder(config["path"], split_bytes=config["split_bytes"], split_seconds=config["split_seconds"],
                                  idle_priority=True)
    except RecordingError as exc:
        parent.send("refused", str(exc))
        return 2
    parent.send("ready", {"path": str(recorder.path), "renamed": recorder.renamed,
                          "bag_directory": recorder.bag_directory, "paths": [str(p) for p in recorder.paths]})
    counters = {"catch_ups": 0, "unknown_topic": 0}
    topics: dict[int, str] = {}

    def take() -> int:
        frames = ring.take()
        for kind, index, log_ns, pub_ns, payload in frames:
            if kind == _TOPIC:
                spec = json.loads(payload)
                topics[index] = spec["topic"]
                recorder.add_topic(spec["topic"], spec["type"], spec["qos"])
            elif index in topics:
                recorder.write(topics[index], payload, log_ns, pub_ns)
                if recorder.backlog > _CATCH_UP_HIGH:  # the idle-priority writer is not getting CPU time
                    counters["catch_ups"] += 1
                    recorder.drain(keep=_CATCH_UP_LOW)
            else:
                counters["unknown_topic"] += 1
                recorder.stats.dropped += 1
        return len(frames)

    next_report = 0.0
    while True:
        while True:
            if time.monotonic() >= next_report:  # also while catching up on a long backlog
                _report(ring, recorder, counters)
                next_report = time.monotonic() + report_period
            if not take():
                break
        if select.select([0], [], [], poll_period)[0] and not os.read(0, 4096):
            break  # the parent closed the pipe, or died: nothing more can come
    while take():  # what was committed before the end
        pass
    recorder.close()
    _report(ring, recorder, counters)
    parent.send("closed", _stats(recorder, counters, None))
    ring.close()
    return 0


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1], int(sys.argv[2])))
