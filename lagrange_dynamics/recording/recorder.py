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
``<stem>_<k>.mcap`` files.

A path that is not a ``.mcap`` file (an existing directory, a path ending in ``/``, or any name
without the ``.mcap`` suffix) records a bag directory, as ``ros2 bag record -o <dir>`` does:
``<dir>/<dir name>_<k>.mcap`` files and ``metadata.yaml`` (rosbag2 Jazzy's BagMetadata,
:mod:`.bag_metadata`). ``metadata.yaml`` is written when each file starts and when it ends, so a
killed recording's directory still opens. A non-empty existing directory is never written into:
``<dir>_<k>`` is taken instead. No rclpy here.
"""

from __future__ import annotations

import collections
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.recording.bag_metadata import FileSummary, TopicSummary, bag_metadata, write_metadata_yaml
from lagrange_dynamics.recording.mcap_file import Ros2McapFile, free_path
from lagrange_dynamics.recording.schemas import ros2msg_schema, type_description_hash

__all__ = ["RecorderStats", "TorqueRecorder", "is_bag_directory"]


def is_bag_directory(path: str | Path) -> bool:
    """Whether a record path names a bag directory (not a ``.mcap`` file)."""
    text = str(path)
    return text.endswith(("/", "\\")) or Path(text).is_dir() or Path(text).suffix != ".mcap"


def free_directory(path: Path) -> Path:
    """``path`` if it does not exist or is an empty directory, else the first free ``<path>_<k>``."""
    def free(candidate: Path) -> bool:
        return not candidate.exists() or (candidate.is_dir() and not any(candidate.iterdir()))
    if free(path):
        return path
    k = 1
    while not free(candidate := path.with_name(f"{path.name}_{k}")):
        k += 1
    return candidate


@dataclass
class RecorderStats:
    """Counts since start (read from any thread; updated by the writer thread)."""

    queued: int = 0
    written: int = 0
    dropped: int = 0
    files: int = 0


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
        idle_priority: run the writer thread under ``SCHED_IDLE`` (only CPU time nothing else
            wants; where refused, as usual); on a machine that is never idle, call :meth:`drain`
            from a thread of normal policy to keep up.

    Raises:
        RecordingError: the file cannot be created.
    """

    def __init__(self, path: str | Path, *, flush_period: float = 1.0, queue_size: int = 100_000,
                 split_bytes: int = 0, split_seconds: float = 0.0, chunk_size: int = 256 * 1024,
                 batch_period: float = 0.01, idle_priority: bool = False) -> None:
        requested = Path(path)
        self.bag_directory = is_bag_directory(path)
        self.path = free_directory(requested) if self.bag_directory else free_path(requested)
        self.renamed = self.path != requested
        self.paths: list[Path] = []  # the MCAP files, in order
        self._finished_files: list[FileSummary] = []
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
        self._topics: dict[str, TopicSummary] = {}
        self._closed = False
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()  # the file: the writer thread or drain()
        self._next_flush = time.monotonic() + flush_period
        self._idle_priority = idle_priority
        if self.bag_directory:
            try:
                self.path.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RecordingError(f"{self.path}: cannot create the bag directory: {exc.strerror or exc}") from None
        self._open(self._file_path(0))  # fail now, in the caller, if the file cannot be created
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
            self._topics.setdefault(topic, TopicSummary(topic, type_name, offered_qos_profiles,
                                                        type_description_hash(type_name)))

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
        self.drain()  # the rest, and the file's end, in the caller's thread (not an idle-priority one)
        self._flush()
        try:
            self._finish_file()
        except OSError as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def __enter__(self) -> "TorqueRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- writer thread ---------------------------------------------------------------------------------
    def _file_path(self, index: int) -> Path:
        """The path of file ``index``: ``<dir>/<dir name>_<index>.mcap``, or ``<stem>_<index>.mcap``
        beside the first file (index 0: the path itself)."""
        if self.bag_directory:
            return self.path / f"{self.path.name}_{index}.mcap"
        if index == 0:
            return self.path
        return free_path(self.path.with_name(f"{self.path.stem}_{index}{self.path.suffix}"))

    def _bag_metadata(self) -> dict:
        files = self._finished_files + [self._file.summary]
        with self._lock:
            topics = list(self._topics.values())
        return bag_metadata(files, topics)

    def _open(self, path: Path) -> None:
        self._file = Ros2McapFile(path, chunk_size=self._chunk_size)
        self._file_start_ns: int | None = None
        self.paths.append(path)
        self.stats.files += 1
        if self.bag_directory:
            write_metadata_yaml(self.path, self._bag_metadata())

    def _finish_file(self) -> None:
        """Finish the open file (its ``rosbag2`` record: the bag so far) and, for a bag directory,
        rewrite ``metadata.yaml``."""
        metadata = self._bag_metadata() if self.bag_directory else None
        self._file.finish(metadata)
        self._finished_files.append(self._file.summary)
        if self.bag_directory:
            write_metadata_yaml(self.path, metadata)

    def _maybe_split(self, log_time_ns: int) -> None:
        if self._file_start_ns is None:
            self._file_start_ns = log_time_ns
        too_big = self._split_bytes and self._file.tell() >= self._split_bytes
        too_long = self._split_ns and log_time_ns - self._file_start_ns >= self._split_ns
        if too_big or too_long:
            self._finish_file()
            self._open(self._file_path(len(self.paths)))
            self._file_start_ns = log_time_ns

    def _run(self) -> None:
        if self._idle_priority:
            try:
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # this thread only (Linux)
            except (OSError, AttributeError):
                pass
        while not self._stop.wait(self._batch_period):
            self.drain()
            with self._write_lock:
                self._flush_if_due()

    def drain(self, keep: int = 0) -> int:
        """Write queued messages in the calling thread until at most ``keep`` are left (the writer
        thread does this every ``batch_period``; see ``idle_priority``). Returns how many were written."""
        written = 0
        while len(self._queue) > keep:
            with self._write_lock:
                if not self._queue:
                    break
                self._write_one(self._queue.popleft())
                self._flush_if_due()  # behind or not, the file is readable up to a second ago
            written += 1
        return written

    def _flush_if_due(self) -> None:
        if time.monotonic() >= self._next_flush:
            self._flush()
            self._next_flush = time.monotonic() + self._flush_period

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
