"""One ROS 2 MCAP file, written synchronously: rosbag2 Jazzy's layout (design.md §2).

Profile ``ros2``; per topic a ``ros2msg`` schema from the installed ``.msg`` files and a ``cdr``
channel with ``offered_qos_profiles`` and ``topic_type_hash`` metadata; at the end a metadata
record ``rosbag2`` with the serialized BagMetadata (:mod:`.bag_metadata`), as rosbag2's MCAP
storage plugin writes it. Opened with "x": an existing file is never overwritten. Used by the
node's threaded recorder and by replay.

Two writers make the same records: the ``mcap`` library (pure Python, the default: it keeps each
message's publish time and sequence) and, where every message's publish time is its log time (as
in replay's output), foxglove-sdk's MCAP writer (Rust, through ``engine="foxglove"``; sequences
are its own, from 1; the header names it as the library): 3.1x less time per message on this
machine (2.6 against 8.0 µs, measured beside a test run), which is most of replay's writing time.
``engine="fastest"`` takes foxglove-sdk where it is installed (the ``ros`` extra), else mcap.
"""

from __future__ import annotations

from pathlib import Path

from mcap.writer import CompressionType, Writer

from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.recording.bag_metadata import FileSummary, TopicSummary, bag_metadata, serialized_metadata
from lagrange_dynamics.recording.schemas import ros2msg_schema, type_description_hash

__all__ = ["Ros2McapFile", "free_path", "ENGINES"]

LIBRARY = "lagrange_dynamics"
ENGINES = ("mcap", "foxglove", "fastest")


def free_path(path: Path) -> Path:
    """``path`` if no file is there, else the first free ``<stem>_<k><suffix>``."""
    if not path.exists():
        return path
    k = 1
    while (candidate := path.with_name(f"{path.stem}_{k}{path.suffix}")).exists():
        k += 1
    return candidate


class Ros2McapFile:
    """Args: path: a new file. chunk_size: bytes per chunk before it is finished. engine: one of
    ``ENGINES`` (module docstring); ``self.engine`` says which writes.

    Raises:
        RecordingError: the file exists or cannot be created; engine "foxglove" without foxglove-sdk.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 1024 * 1024, engine: str = "mcap") -> None:
        self.path = Path(path)
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, not {engine!r}")
        self._foxglove = None
        if engine != "mcap":
            try:
                import foxglove
                from foxglove.mcap import MCAPCompression, MCAPWriteOptions
            except ImportError:
                if engine == "foxglove":
                    raise RecordingError(f"{self.path}: engine 'foxglove' needs foxglove-sdk (pip install "
                                         "foxglove-sdk)") from None
            else:
                self._foxglove = foxglove
        self.engine = "mcap" if self._foxglove is None else "foxglove"
        try:
            self._stream = open(self.path, "xb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create: {exc.strerror or exc}") from None
        if self._foxglove is None:
            self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            self._writer.start(profile="ros2", library=LIBRARY)
        else:
            self._context = self._foxglove.Context()  # its own: nothing else logs into this file
            options = MCAPWriteOptions(profile="ros2", compression=MCAPCompression.Zstd, compression_level=1,
                                       chunk_size=chunk_size,
                                       compression_threads=0)  # compress on the writing thread, as mcap does
            try:
                self._writer = self._foxglove.open_mcap(self._stream, context=self._context, writer_options=options)
            except Exception as exc:  # noqa: BLE001 - the SDK raises its own FoxgloveError
                self._stream.close()
                raise RecordingError(f"{self.path}: cannot start writing: {exc}") from None
            self._foxglove_channels: dict[str, object] = {}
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
        type_hash = type_description_hash(type_name)
        metadata = {"offered_qos_profiles": offered_qos_profiles, "topic_type_hash": type_hash}
        if self._foxglove is None:
            schema = self._schemas.get(type_name)
            if schema is None:
                schema = self._writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
                self._schemas[type_name] = schema
            self._channels[topic] = self._writer.register_channel(topic, "cdr", schema, metadata)
        else:
            schema = self._foxglove.Schema(name=type_name, encoding="ros2msg", data=ros2msg_schema(type_name).encode())
            channel = self._foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self._context,
                                             metadata=metadata)
            self._channels[topic] = channel.id()
            self._foxglove_channels[topic] = channel
        self._sequence[topic] = 0
        self.topics[topic] = TopicSummary(topic, type_name, offered_qos_profiles, type_hash)

    def has_topic(self, topic: str) -> bool:
        return topic in self._channels

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Add one serialised message to a registered topic."""
        if self._foxglove is not None:
            if publish_time_ns != log_time_ns:
                raise RecordingError(f"{self.path}: the foxglove engine writes a message's log time as its publish "
                                     f"time; {topic} has {publish_time_ns} against {log_time_ns}: use engine 'mcap'")
            self._foxglove_channels[topic].log(data, log_time=log_time_ns)
            self.summary.add(topic, log_time_ns)
            return
        sequence = self._sequence[topic]
        self._sequence[topic] = sequence + 1
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns, sequence=sequence)
        self.summary.add(topic, log_time_ns)

    def write_many(self, topic: str, datas: list[bytes], log_times_ns: list[int]) -> None:
        """Add serialised messages to a registered topic, each published at its log time [ns] (in
        non-decreasing order)."""
        if not datas:
            return
        if self._foxglove is not None:
            log = self._foxglove_channels[topic].log
            for data, stamp in zip(datas, log_times_ns):
                log(data, log_time=stamp)
        else:
            add, channel, sequence = self._writer.add_message, self._channels[topic], self._sequence[topic]
            for data, stamp in zip(datas, log_times_ns):
                add(channel, log_time=stamp, data=data, publish_time=stamp, sequence=sequence)
                sequence += 1
            self._sequence[topic] = sequence
        self.summary.add_many(topic, log_times_ns[0], log_times_ns[-1], len(datas))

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
            record = {"serialized_metadata": serialized_metadata(metadata)}
            if self._foxglove is None:
                self._writer.add_metadata("rosbag2", record)
                self._writer.finish()
            else:
                self._writer.write_metadata("rosbag2", record)
                self._writer.close()
            self._stream.close()

    def __enter__(self) -> "Ros2McapFile":
        return self

    def __exit__(self, *exc) -> None:
        self.finish()
