"""MCAP torque logs that ``ros2 bag``, Foxglove, ``rosbags`` and ``mcap_ros2`` read.

:class:`TorqueRecorder` takes already-serialised CDR messages and never blocks its caller: they
are appended to a bounded buffer (a ``deque``: no lock, no thread wake-up per message; a full
buffer drops the message and counts it) that a writer thread empties in batches every
``batch_period`` (10 ms), so recording costs the control thread one append per message.
The file follows rosbag2's MCAP layout (design.md §2): profile ``ros2``, message encoding
``cdr``, ``ros2msg`` schemas from the installed ``.msg`` files, channel metadata
``offered_qos_profiles``. Chunks are finished at least every ``flush_period`` seconds, so a killed
process leaves everything up to the last flush readable (see :mod:`.recover`); :meth:`close`
writes the summary and index. An existing file is never overwritten: a free name
``<stem>_<k>.mcap`` is taken instead. Optional splitting by size or duration continues in
``<stem>_<k>.mcap`` files. No rclpy here.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from lagrange_dynamics.recording.mcap_file import Ros2McapFile, free_path
from lagrange_dynamics.recording.schemas import ros2msg_schema

__all__ = ["RecorderStats", "TorqueRecorder"]



@dataclass
class RecorderStats:
    """Counts since start (read from any thread; updated by the writer thread)."""

    queued: int = 0
    written: int = 0
    dropped: int = 0
    files: int = 0


@dataclass(frozen=True)
class _Topic:
    name: str
    type_name: str
    offered_qos_profiles: str


class TorqueRecorder:
    """Threaded MCAP writer of serialised ROS 2 messages.

    Args:
        path: the file to write (``.mcap``); taken as given unless a file is there already.
        flush_period: finish the open chunk at least this often [s].
        queue_size: messages waiting for the writer before new ones are dropped.
        batch_period: how often the writer thread takes what has been queued [s].
        split_bytes: start a new file after this many bytes (0: never).
        split_seconds: start a new file after this much log time [s] (0: never).
        chunk_size: bytes of one chunk before it is finished (smaller = less lost on a kill).

    Raises:
        RecordingError: the file cannot be created.
    """

    def __init__(self, path: str | Path, *, flush_period: float = 1.0, queue_size: int = 100_000,
                 split_bytes: int = 0, split_seconds: float = 0.0, chunk_size: int = 256 * 1024,
                 batch_period: float = 0.01) -> None:
        requested = Path(path)
        self.path = free_path(requested)
        self.renamed = self.path != requested
        self.paths: list[Path] = []
        self.stats = RecorderStats()
        self.error: str | None = None
        self._flush_period = flush_period
        self._split_bytes = split_bytes
        self._split_ns = int(split_seconds * 1e9)
        self._chunk_size = chunk_size
        self._queue: collections.deque = collections.deque()
        self._queue_size = queue_size
        self._batch_period = batch_period
        self._stop = threading.Event()
        self._topics: dict[str, _Topic] = {}
        self._closed = False
        self._lock = threading.Lock()
        self._open(self.path)  # fail now, in the caller, if the file cannot be created
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    # --- caller side ---------------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: str = "") -> None:
        """Declare a topic (``pkg/msg/Type``) before its first :meth:`write`.

        Raises:
            RecordingError: no ``.msg`` definition is installed for the type.
        """
        ros2msg_schema(type_name)  # check now, not in the writer thread
        with self._lock:
            self._topics.setdefault(topic, _Topic(topic, type_name, offered_qos_profiles))

    @property
    def backlog(self) -> int:
        """Messages queued and not yet written."""
        return len(self._queue)

    def has_topic(self, topic: str) -> bool:
        """Whether :meth:`add_topic` was called for ``topic``."""
        return topic in self._topics

    def write(self, topic: str, data: bytes | Callable[[], bytes], log_time_ns: int,
              publish_time_ns: int | None = None) -> bool:
        """Queue one serialised message (or a function that serialises it, run in the writer thread).

        Returns False, and counts the message as dropped, if the queue is full or closed.
        """
        if self._closed or topic not in self._topics or len(self._queue) >= self._queue_size:
            self.stats.dropped += 1
            return False
        self._queue.append((topic, data, log_time_ns, publish_time_ns or log_time_ns))
        self.stats.queued += 1
        return True

    def close(self) -> None:
        """Write what is queued, then the summary and index. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()

    def __enter__(self) -> "TorqueRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- writer thread ---------------------------------------------------------------------------------
    def _open(self, path: Path) -> None:
        self._file = Ros2McapFile(path, chunk_size=self._chunk_size)
        self._file_start_ns: int | None = None
        self.paths.append(path)
        self.stats.files += 1

    def _maybe_split(self, log_time_ns: int) -> None:
        if self._file_start_ns is None:
            self._file_start_ns = log_time_ns
        too_big = self._split_bytes and self._file.tell() >= self._split_bytes
        too_long = self._split_ns and log_time_ns - self._file_start_ns >= self._split_ns
        if too_big or too_long:
            self._file.finish()
            self._open(free_path(self.path.with_name(f"{self.path.stem}_{len(self.paths)}{self.path.suffix}")))
            self._file_start_ns = log_time_ns

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_period
        while True:
            stopping = self._stop.wait(self._batch_period)
            while self._queue:
                self._write_one(self._queue.popleft())
                if time.monotonic() >= next_flush:  # behind or not, the file is readable up to a second ago
                    self._flush()
                    next_flush = time.monotonic() + self._flush_period
            if time.monotonic() >= next_flush:
                self._flush()
                next_flush = time.monotonic() + self._flush_period
            if stopping:
                break
        self._flush()
        try:
            self._file.finish()
        except OSError as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def _write_one(self, item) -> None:
        if self.error is not None:
            self.stats.dropped += 1
            return
        topic, data, log_ns, pub_ns = item
        try:
            if callable(data):
                data = data()
            self._maybe_split(log_ns)
            if not self._file.has_topic(topic):
                spec = self._topics[topic]
                self._file.add_topic(topic, spec.type_name, spec.offered_qos_profiles)
            self._file.write(topic, data, log_ns, pub_ns)
            self.stats.written += 1
        except Exception as exc:  # noqa: BLE001 - reported in diagnostics and the node's log; the thread goes on
            self.error = f"{type(exc).__name__}: {exc}"

    def _flush(self) -> None:
        if self.error is None:
            try:
                self._file.flush()
            except OSError as exc:
                self.error = f"{type(exc).__name__}: {exc}"
