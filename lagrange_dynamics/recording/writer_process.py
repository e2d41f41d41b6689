"""The recorder in a process of its own, so that writing MCAP never competes with the cycle for the GIL.

In the node's process, the writer thread's Python work (MCAP framing, indexes, chunking) competes
with the cycle for the GIL. Here the node's process only serialises what it has not already
serialised and frames it (about 15 µs per message); a node killed by SIGKILL (or crashing) still
leaves a finished file. Measured effect on latency: doc/safety.md, rule 13 (within this machine's
noise). :class:`RecorderProcess` keeps :class:`~.recorder.TorqueRecorder`'s interface
(``add_topic``, ``write``, ``stats``, ``backlog``, ``error``, ``paths``, ``close``) but only queues
messages: a sender thread frames each ``batch_period``'s worth and hands the buffers to a
non-blocking pipe with ``os.writev`` (no join: a 6.5 MB trajectory is not copied; the GIL is
released while the kernel copies), what the pipe does not take waiting for the next batch. A
child interpreter (``python -m lagrange_dynamics.recording.writer_process``) runs the
TorqueRecorder and reports its counts and errors back every ``report_period``. (Pumping inline
on the executor thread, right after each answer, measured no better: doc/safety.md.)

Scheduling of the child: it reads the pipe at nice 10; the TorqueRecorder's writer thread (MCAP
encoding, compression, file writes) runs under ``SCHED_IDLE``, on CPU time that nothing else
wants, so that a thread of the node or its driver that wakes preempts it at once. At nice 10 it
did not: recording raised the node's p99 latency 1.5× at normal scheduling on the 2-core
machine, against 1.02× with a child that read the pipe and discarded it (doc/safety.md, rule
13). On a machine that is never idle the reading thread catches up itself (an unprivileged
thread may not leave ``SCHED_IDLE``, but threads keep the policy they were created with): with
more than ``_CATCH_UP_HIGH`` messages waiting it writes them down to ``_CATCH_UP_LOW``, and at
end of file it writes the rest, so nothing is lost to the idle policy.

Pipe, parent → child: frames ``<B I q q I`` (kind, topic index, log time [ns], publish time [ns],
payload length) then the payload: kind 1 declares topic ``index`` (payload: JSON topic, type, QoS),
kind 2 is one serialised message. End of file closes the recording, so a node killed with SIGKILL
still leaves a finished file holding everything it had handed over; the child ignores SIGINT and
SIGTERM (a terminal's Ctrl-C reaches the whole process group) and finishes at end of file.
Child → parent, one JSON object per line: ``{"ready": …}`` (or ``{"refused": …}`` and exit 2),
then ``{"stats": …}`` reports, then ``{"closed": …}``.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Callable

from lagrange_dynamics.child_process import module_command
from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.realtime import mark_auxiliary
from lagrange_dynamics.recording.recorder import RecorderStats
from lagrange_dynamics.recording.schemas import ros2msg_schema

__all__ = ["RecorderProcess"]

_FRAME = struct.Struct("<BIqqI")
_TOPIC, _MESSAGE = 1, 2
_NICE = 10
_CATCH_UP_HIGH, _CATCH_UP_LOW = 1000, 100  # messages waiting in the child's recorder (0.5 s at 2 kHz)


class RecorderProcess:
    """:class:`~.recorder.TorqueRecorder` run in a child process (see the module docstring).

    Args: as TorqueRecorder's (``path``, ``split_bytes``, ``split_seconds``, ``queue_size``,
    ``batch_period`` [s]); ``start_timeout`` [s] for the child to open the file.

    Raises:
        RecordingError: the child could not create the file (its reason), or did not start.
    """

    def __init__(self, path: str | Path, *, split_bytes: int = 0, split_seconds: float = 0.0,
                 queue_size: int = 100_000, batch_period: float = 0.01, start_timeout: float = 30.0) -> None:
        config = {"path": str(path), "split_bytes": int(split_bytes), "split_seconds": float(split_seconds)}
        self._child = subprocess.Popen(module_command(__name__, json.dumps(config)),
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None, bufsize=0)
        first = self._read_line(start_timeout)
        if "ready" not in first:
            self._child.wait(timeout=5)
            raise RecordingError(first.get("refused", f"the writer process did not start (exit {self._child.returncode})"))
        ready = first["ready"]
        self.path, self.renamed, self.bag_directory = Path(ready["path"]), ready["renamed"], ready["bag_directory"]
        self.paths: list[Path] = [Path(p) for p in ready["paths"]]
        self.stats = RecorderStats(files=len(self.paths))
        self._child_error: str | None = None
        self._pipe_error: str | None = None
        self._child_backlog = 0
        self._child_dropped = 0
        #: times the child's reading thread wrote because its idle-priority writer fell behind
        self.catch_ups = 0
        self._dropped = 0
        self._topics: dict[str, int] = {}
        self._topic_lock = threading.Lock()
        self._queue: collections.deque = collections.deque()
        self._pending: collections.deque = collections.deque()  # framed, not yet in the pipe (memoryviews)
        self._queue_size = queue_size
        self._batch_period = batch_period
        self._fd = self._child.stdin.fileno()
        os.set_blocking(self._fd, False)
        try:  # a bigger pipe takes a long trajectory in fewer pumps (Linux; up to pipe-max-size, 1 MB)
            import fcntl
            fcntl.fcntl(self._fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
        except (OSError, ImportError):
            pass
        self._closed = False
        self._stop = threading.Event()
        self._sender = threading.Thread(target=self._pump_loop, name="mcap-sender", daemon=True)
        self._sender.start()
        self._reader = threading.Thread(target=self._read_loop, name="mcap-reports", daemon=True)
        self._reader.start()

    # --- caller side (same interface as TorqueRecorder) ------------------------------------------------
    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: str = "") -> None:
        """Declare a topic (``pkg/msg/Type``) before its first :meth:`write`.

        Raises:
            RecordingError: no ``.msg`` definition is installed for the type.
        """
        ros2msg_schema(type_name)  # check now, in the caller
        payload = json.dumps({"topic": topic, "type": type_name, "qos": offered_qos_profiles}).encode()
        with self._topic_lock:  # callers on several threads: one index per topic, declared before its messages
            if topic in self._topics:
                return
            index = len(self._topics)
            self._queue.append((_TOPIC, index, 0, 0, payload))
            self._topics[topic] = index

    def has_topic(self, topic: str) -> bool:
        """Whether :meth:`add_topic` was called for ``topic``."""
        return topic in self._topics

    @property
    def backlog(self) -> int:
        """Messages queued here (or framed, waiting for the pipe) or in the child, not yet written."""
        return len(self._queue) + len(self._pending) // 2 + self._child_backlog

    @property
    def error(self) -> str | None:
        """Why recording stopped (the child's error, or a broken pipe), else None."""
        return self._child_error or self._pipe_error

    def write(self, topic: str, data: bytes | Callable[[], bytes], log_time_ns: int,
              publish_time_ns: int | None = None) -> bool:
        """Queue one serialised message (or a function that serialises it, run in the sender thread).

        Returns False, and counts the message as dropped, if the queue is full or closed."""
        index = self._topics.get(topic)
        if (self._closed or index is None or self.error is not None
                or len(self._queue) + len(self._pending) // 2 >= self._queue_size):
            self._dropped += 1
            self.stats.dropped = self._dropped + self._child_dropped
            return False
        self._queue.append((_MESSAGE, index, log_time_ns, publish_time_ns or log_time_ns, data))
        self.stats.queued += 1
        return True

    def close(self, timeout: float = 30.0) -> None:
        """Send what is queued, end the pipe, wait for the child to finish the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._sender.join()
        try:
            os.set_blocking(self._fd, True)
        except OSError:
            pass
        self._pump()  # everything left, waiting for the pipe as long as the child reads
        try:
            self._child.stdin.close()
        except OSError:
            pass
        try:
            self._child.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._child.kill()
            self._child.wait()
            self._pipe_error = self._pipe_error or f"the writer process did not finish within {timeout:g} s"
        self._reader.join(timeout=5.0)

    def __enter__(self) -> "RecorderProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- pumping and reports ----------------------------------------------------------------------------
    def _pump_loop(self) -> None:
        mark_auxiliary("mcap_sender")  # below the cycle under thread_priority (lagrange_dynamics.realtime)
        while not self._stop.wait(self._batch_period):
            self._pump()

    def _pump(self) -> None:
        """Frame what is queued and write what the pipe takes now (the rest waits for the next batch)."""
        self._frame_queue()
        self._write_pending()
        self.stats.dropped = self._dropped + self._child_dropped

    def _frame_queue(self) -> None:
        while self._queue:
            kind, index, log_ns, pub_ns, data = self._queue.popleft()
            if self._pipe_error is not None:
                self._dropped += 1
                continue
            try:
                if callable(data):
                    data = data()
            except Exception as exc:  # noqa: BLE001 - a message that cannot be serialised is dropped, counted
                self._dropped += 1
                self._pipe_error = self._pipe_error or f"cannot serialise a message: {type(exc).__name__}: {exc}"
                continue
            self._pending.append(memoryview(_FRAME.pack(kind, index, log_ns, pub_ns, len(data))))
            self._pending.append(memoryview(data))

    def _write_pending(self) -> None:
        """os.writev of the framed buffers (no join: a 6.5 MB trajectory is not copied), as far as the pipe takes."""
        pending = self._pending
        while pending and self._pipe_error is None:
            try:
                written = os.writev(self._fd, [pending[k] for k in range(min(len(pending), 512))])
            except BlockingIOError:
                return
            except OSError as exc:
                self._pipe_error = f"the writer process is gone ({exc.strerror or exc}); nothing more is recorded"
                break
            while written and pending:
                head = pending[0]
                if written >= len(head):
                    written -= len(head)
                    pending.popleft()
                else:
                    pending[0] = head[written:]
                    written = 0
        if self._pipe_error is not None:
            self._dropped += len(pending) // 2
            pending.clear()

    def _read_line(self, timeout: float) -> dict:
        result: list[bytes] = []
        reader = threading.Thread(target=lambda: result.append(self._child.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout)
        if not result or not result[0]:
            return {}
        return json.loads(result[0])

    def _read_loop(self) -> None:
        mark_auxiliary("mcap_reports")
        for line in self._child.stdout:
            try:
                report = json.loads(line)
            except ValueError:  # not ours (a library printing to stdout): ignored
                continue
            stats = report.get("stats") or report.get("closed")
            if stats is None:
                continue
            self._child_backlog = stats["backlog"]
            self._child_dropped = stats["dropped"]
            self.catch_ups = stats.get("catch_ups", 0)
            self.stats.written, self.stats.files = stats["written"], stats["files"]
            self.stats.dropped = self._dropped + self._child_dropped
            self.paths = [Path(p) for p in stats["paths"]]
            if stats["error"]:
                self._child_error = stats["error"]
        if self._child.wait() != 0 and self._child_error is None and not self._closed:
            self._pipe_error = f"the writer process exited with {self._child.returncode}; nothing more is recorded"


# --- the child ----------------------------------------------------------------------------------------
def _report(out, key: str, recorder, **extra) -> None:
    stats = recorder.stats
    out.write(json.dumps({key: {"written": stats.written, "dropped": stats.dropped, "files": stats.files,
                                "backlog": recorder.backlog, "error": recorder.error,
                                "paths": [str(p) for p in recorder.paths], **extra}}) + "\n")
    out.flush()


def _read_exact(stream, size: int) -> bytes | None:
    data = stream.read(size)
    return data if data is not None and len(data) == size else None


def child_main(config_json: str, report_period: float = 0.2) -> int:
    """Run a TorqueRecorder fed from stdin until end of file (see the module docstring)."""
    from lagrange_dynamics.recording.recorder import TorqueRecorder
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:
        os.nice(_NICE)  # background work: the node and its driver come first on a busy machine
    except OSError:
        pass
    out = sys.stdout
    config = json.loads(config_json)
    try:
        recorder = TorqueRecorder(config["path"], split_bytes=config["split_bytes"], split_seconds=config["split_seconds"],
                                  idle_priority=True)
    except RecordingError as exc:
        out.write(json.dumps({"refused": str(exc)}) + "\n")
        out.flush()
        return 2
    out.write(json.dumps({"ready": {"path": str(recorder.path), "renamed": recorder.renamed,
                                    "bag_directory": recorder.bag_directory,
                                    "paths": [str(p) for p in recorder.paths]}}) + "\n")
    out.flush()
    stop = threading.Event()
    counters = {"catch_ups": 0}  # times the reading thread wrote because the idle writer fell behind

    def report_loop() -> None:
        while not stop.wait(report_period):
            _report(out, "stats", recorder, **counters)

    reporter = threading.Thread(target=report_loop, daemon=True)
    reporter.start()
    topics: dict[int, str] = {}
    source = sys.stdin.buffer
    while (header := _read_exact(source, _FRAME.size)) is not None:
        kind, index, log_ns, pub_ns, length = _FRAME.unpack(header)
        payload = _read_exact(source, length)
        if payload is None:
            break
        if kind == _TOPIC:
            spec = json.loads(payload)
            topics[index] = spec["topic"]
            recorder.add_topic(spec["topic"], spec["type"], spec["qos"])
        else:
            recorder.write(topics[index], payload, log_ns, pub_ns)
            if recorder.backlog > _CATCH_UP_HIGH:  # the idle-priority writer is not getting CPU time
                counters["catch_ups"] += 1
                recorder.drain(keep=_CATCH_UP_LOW)
    recorder.close()
    stop.set()
    reporter.join()
    _report(out, "closed", recorder, **counters)
    return 0


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1]))
