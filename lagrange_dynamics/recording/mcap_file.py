"""One ROS 2 MCAP file, written synchronously: rosbag2 Jazzy's layout (design.md §2).

Profile ``ros2``; per topic a ``ros2msg`` schema from the installed ``.msg`` files and a ``cdr``
channel with ``offered_qos_profiles`` and ``topic_type_hash`` metadata; at the end a metadata
record ``rosbag2`` with the serialized BagMetadata (:mod:`.bag_metadata`), as rosbag2's MCAP
storage plugin writes it. Opened with "x": an existing file is never overwritten. Used by the
node's threaded recorder and by replay.
"""

from __future__ import annotations

from pathlib import Path

from mcap.writer import CompressionType, Writer

from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.recording.bag_metadata import FileSummary, TopicSummary, bag_metadata, serialized_metadata
from lagrange_dynamics.recording.schemas import ros2msg_schema, type_description_hash

__all__ = ["Ros2McapFile", "free_path"]

LIBRARY = "lagrange_dynamics"


def free_path(path: Path) -> Path:
    """``path`` if no file is there, else the first free ``<stem>_<k><suffix>``."""
    if not path.exists():
        return path
    k = 1
    while (candidate := path.with_name(f"{path.stem}_{k}{path.suffix}")).exists():
        k += 1
    return candidate


class Ros2McapFile:
    """Args: path: a new file. chunk_size: bytes per chunk before it is finished.

    Raises:
        RecordingError: the file exists or cannot be created.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1024 * 1024) -> None:
        self.path = Path(path)
        try:
            self._stream = open(self.path, "xb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create: {exc.strerror or exc}") from None
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.topics: dict[str, TopicSummary] = {}
        self.summary = FileSummary(self.path.name)
        self._finished = False

    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: str = "") -> None:
        """Register a topic of type ``pkg/msg/Type`` (once; later calls are ignored)."""
        if topic in self._channels:
            return
        schema = self._schemas.get(type_name)
        if schema is None:
            schema = self._writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
            self._schemas[type_name] = schema
        type_hash = type_description_hash(type_name)
        self._channels[topic] = self._writer.register_channel(
            topic, "cdr", schema, {"offered_qos_profiles": offered_qos_profiles, "topic_type_hash": type_hash})
        self._sequence[topic] = 0
        self.topics[topic] = TopicSummary(topic, type_name, offered_qos_profiles, type_hash)

    def has_topic(self, topic: str) -> bool:
        return topic in self._channels

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Add one serialised message to a registered topic."""
        sequence = self._sequence[topic]
        self._sequence[topic] = sequence + 1
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns, sequence=sequence)
        self.summary.add(topic, log_time_ns)

    def tell(self) -> int:
        """Bytes written to the file so far."""
        return self._stream.tell()

    def flush(self) -> None:
        """Finish the open chunk and hand everything to the OS (a killed process keeps it)."""
        self._writer.flush()

    def finish(self, metadata: dict | None = None) -> None:
        """Write the ``rosbag2`` metadata record (``metadata``: the bag's BagMetadata; None: this file
        as a bag of its own), then summary and index, and close. Idempotent."""
        if not self._finished:
            self._finished = True
            if metadata is None:
                metadata = bag_metadata([self.summary], list(self.topics.values()))
            self._writer.add_metadata("rosbag2", {"serialized_metadata": serialized_metadata(metadata)})
            self._writer.finish()
            self._stream.close()

    def __enter__(self) -> "Ros2McapFile":
        return self

    def __exit__(self, *exc) -> None:
        self.finish()
