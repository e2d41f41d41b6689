"""Recover the readable part of an MCAP file that was cut short (a killed recorder, a full disk).

The file is read record by record (``mcap``'s streaming reader) up to the first incomplete or
corrupt record; every schema, channel and message before it is written into a new, complete
MCAP (with summary and index) that every reader opens.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from lagrange_dynamics.errors import RecordingError

__all__ = ["RecoveryReport", "recover_mcap", "scan_records"]


@dataclass(frozen=True)
class RecoveryReport:
    """What was recovered: messages per topic, and why reading stopped (None: the file was complete)."""

    messages: int
    per_topic: dict[str, int]
    stopped_by: str | None


def scan_records(path: str | Path):
    """Yield the records of ``path`` in order; the generator's return value is the error text (or None)."""
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                yield record
        except (McapError, EOFError, struct.error, ValueError, OSError) as exc:
            return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return None


def recover_mcap(source: str | Path, target: str | Path) -> RecoveryReport:
    """Copy every complete message of ``source`` into a new, complete MCAP at ``target``.

    Raises:
        RecordingError: ``source`` is not an MCAP file, or ``target`` exists or cannot be written.
    """
    source, target = Path(source), Path(target)
    try:
        out = open(target, "xb")
    except OSError as exc:
        raise RecordingError(f"{target}: cannot create: {exc.strerror or exc}") from None
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    topics: dict[int, str] = {}
    per_topic: dict[str, int] = {}
    count = 0
    with out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="lagrange_dynamics recover")
        records = scan_records(source)
        stopped_by = None
        while True:
            try:
                record = next(records)
            except StopIteration as done:
                stopped_by = done.value
                break
            if isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                              schemas.get(record.schema_id, 0), record.metadata)
                topics[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in channels:
                writer.add_message(channels[record.channel_id], record.log_time, record.data, record.publish_time,
                                   record.sequence)
                count += 1
                topic = topics[record.channel_id]
                per_topic[topic] = per_topic.get(topic, 0) + 1
        writer.finish()
    if count == 0 and stopped_by and "Magic" in stopped_by:
        target.unlink()
        raise RecordingError(f"{source}: not an MCAP file ({stopped_by})")
    return RecoveryReport(count, per_topic, stopped_by)
