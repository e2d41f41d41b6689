"""Recorded bags as a time-ordered stream of raw messages, through ``rosbags``.

Reads rosbag2 directories (``.mcap`` or ``.db3`` storage), bare ``.mcap`` files and bare ``.db3``
files. Messages stream in log-time order, never the whole bag at once. Every failure becomes a
:class:`~lagrange_dynamics.errors.ReplayError` that names the file and says how much was read.
Long reads (more than ``PREFETCH_MESSAGES``) run in a child process ahead of the caller
(:mod:`.bag_prefetch`): the same messages in the same order, on the other core.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.codecs.bag_prefetch import prefetched_messages
from lagrange_dynamics.errors import ReplayError

__all__ = ["BagSource", "TopicInfo", "PREFETCH_MESSAGES"]

PREFETCH_MESSAGES = 200_000  # below this, starting a reading process (about 0.3 s) costs more than it saves


@dataclass(frozen=True)
class TopicInfo:
    """A topic of the bag: its message type (``pkg/msg/Type``) and message count."""

    msgtype: str
    count: int


class BagSource:
    """An open bag.

    Attributes:
        path: what was opened. topics: ``{topic: TopicInfo}``. start_ns, end_ns: log-time span.
        messages_read: how many messages :meth:`messages` has yielded so far.

    Raises:
        ReplayError: missing path, not a bag, or unreadable metadata.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise ReplayError(f"{self.path}: no such file or directory")
        self.messages_read = 0
        try:
            self._reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds; all mean "cannot open"
            hint = ""
            if self.path.suffix == ".mcap" or (self.path.is_dir() and any(self.path.glob("*.mcap"))):
                hint = ("; a recording killed before it finished has no summary: lagrange-replay "
                        f"{self.path if self.path.is_file() else '<file>.mcap'} --recover FIXED.mcap "
                        "copies its readable part into a complete file")
            raise ReplayError(f"{self.path}: cannot open as a bag: {exc}{hint}") from None
        self.topics: dict[str, TopicInfo] = {}
        for connection in self._reader.connections:
            info = self.topics.get(connection.topic)
            count = connection.msgcount + (info.count if info else 0)
            self.topics[connection.topic] = TopicInfo(connection.msgtype, count)
        self.start_ns, self.end_ns = int(self._reader.start_time), int(self._reader.end_time)

    def require(self, topic: str, msgtype: str) -> None:
        """Raise ReplayError unless the bag has ``topic`` of type ``msgtype``."""
        info = self.topics.get(topic)
        if info is None:
            listed = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(self.topics.items()))
            raise ReplayError(f"{self.path}: no topic {topic} in the bag (it has: {listed or 'nothing'})")
        if info.msgtype != msgtype:
            raise ReplayError(f"{self.path}: topic {topic} is {info.msgtype}, expected {msgtype}")

    def messages(self, topics: list[str], prefetch: bool | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time [ns], raw CDR) in log-time order.

        ``prefetch``: read in a child process (None: when ``topics`` hold more than
        ``PREFETCH_MESSAGES`` messages).

        Raises:
            ReplayError: the bag is truncated or corrupt (after yielding what could be read).
        """
        if prefetch is None:
            prefetch = sum(self.topics[t].count for t in topics if t in self.topics) > PREFETCH_MESSAGES
        if prefetch:
            counter = [self.messages_read]
            try:
                yield from prefetched_messages(self.path, [t for t in topics if t in self.topics], counter)
            finally:
                self.messages_read = counter[0]
            return
        connections = [c for c in self._reader.connections if c.topic in topics]
        try:
            for connection, log_time, raw in self._reader.messages(connections=connections):
                self.messages_read += 1
                yield connection.topic, int(log_time), bytes(raw)
        except ReplayError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise ReplayError(f"{self.path}: unreadable after {self.messages_read} messages ({type(exc).__name__}: "
                              f"{exc}); the file looks truncated or corrupt — lagrange-replay {self.path} --recover FIXED.mcap "
                              "copies its readable part into a complete file") from None

    def deserialize(self, raw: bytes, msgtype: str):
        """A rosbags message object."""
        return self._reader.deserialize(raw, msgtype)

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> "BagSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
