"""rosbag2's BagMetadata (Jazzy, version 9), as ``metadata.yaml`` and as the MCAP ``rosbag2`` record.

Layout read from rosbag2 Jazzy (github.com/ros2/rosbag2, branch jazzy):
``rosbag2_storage/include/rosbag2_storage/yaml.hpp`` (the fields and their order, durations as
``{nanoseconds}``, times as ``{nanoseconds_since_epoch}``; from version 9 ``offered_qos_profiles``
is a YAML list, not a string), ``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp``
(``metadata.yaml`` = ``{rosbag2_bagfile_information: <BagMetadata>}``),
``rosbag2_storage_mcap/src/mcap_storage.cpp`` (each file carries a metadata record named
``rosbag2`` whose ``serialized_metadata`` is the BagMetadata YAML; channels carry
``offered_qos_profiles`` and ``topic_type_hash``) and
``rosbag2_cpp/src/rosbag2_cpp/writers/sequential_writer.cpp`` (files ``<bag name>_<k>.mcap``;
``ros_distro`` from the ROS_DISTRO environment variable). No rclpy here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

__all__ = ["BAG_METADATA_VERSION", "FileSummary", "TopicSummary", "bag_metadata", "metadata_yaml",
           "serialized_metadata", "write_metadata_yaml"]

BAG_METADATA_VERSION = 9  # rosbag2_storage/bag_metadata.hpp in Jazzy
STORAGE_IDENTIFIER = "mcap"


@dataclass
class TopicSummary:
    """One topic: name, ``pkg/msg/Type``, offered QoS (rosbag2's YAML text), RIHS01 type hash, count."""

    name: str
    type_name: str
    offered_qos_profiles: str
    type_description_hash: str
    message_count: int = 0


@dataclass
class FileSummary:
    """One bag file: its name relative to the bag directory, log-time span [ns], message count."""

    path: str
    start_ns: int | None = None
    end_ns: int | None = None
    message_count: int = 0
    topic_counts: dict[str, int] = field(default_factory=dict)

    def add(self, topic: str, log_time_ns: int) -> None:
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)
        self.message_count += 1
        self.topic_counts[topic] = self.topic_counts.get(topic, 0) + 1

    def add_many(self, topic: str, first_ns: int, last_ns: int, count: int) -> None:
        """``count`` messages of ``topic`` logged between ``first_ns`` and ``last_ns`` (inclusive)."""
        if count:
            self.add(topic, first_ns)
            self.add(topic, last_ns)
            self.message_count += count - 2
            self.topic_counts[topic] += count - 2


def _qos_list(text: str) -> list:
    return yaml.safe_load(text) or [] if text else []


def bag_metadata(files: list[FileSummary], topics: list[TopicSummary]) -> dict:
    """The BagMetadata mapping (version 9, field order as rosbag2 writes it) of a bag of ``files``.

    Topic counts are summed over the files; ``topics`` gives names, types, QoS and hashes.
    """
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start = min(starts) if starts else 0
    counts = {t.name: sum(f.topic_counts.get(t.name, 0) for f in files) for t in topics}
    return {
        "version": BAG_METADATA_VERSION,
        "storage_identifier": STORAGE_IDENTIFIER,
        "duration": {"nanoseconds": (max(ends) - start) if ends else 0},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [{
            "topic_metadata": {
                "name": t.name, "type": t.type_name, "serialization_format": "cdr",
                "offered_qos_profiles": _qos_list(t.offered_qos_profiles),
                "type_description_hash": t.type_description_hash,
            },
            "message_count": counts[t.name],
        } for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [{
            "path": f.path,
            "starting_time": {"nanoseconds_since_epoch": f.start_ns or 0},
            "duration": {"nanoseconds": (f.end_ns - f.start_ns) if f.start_ns is not None else 0},
            "message_count": f.message_count,
        } for f in files],
        "custom_data": {},
        # rosbag2 takes ROS_DISTRO from the environment; the PyPI wheels set none, and this is a Jazzy package.
        "ros_distro": os.environ.get("ROS_DISTRO") or "jazzy",
    }


def serialized_metadata(metadata: dict) -> str:
    """The ``serialized_metadata`` value of the MCAP ``rosbag2`` metadata record."""
    return yaml.safe_dump(metadata, sort_keys=False)


def metadata_yaml(metadata: dict) -> str:
    """The text of a bag directory's ``metadata.yaml``."""
    return yaml.safe_dump({"rosbag2_bagfile_information": metadata}, sort_keys=False)


def write_metadata_yaml(directory: Path, metadata: dict) -> None:
    """Write ``directory/metadata.yaml`` atomically (a reader never sees half a file)."""
    target = Path(directory) / "metadata.yaml"
    partial = target.with_name(".metadata.yaml.partial")
    partial.write_text(metadata_yaml(metadata), encoding="utf-8")
    os.replace(partial, target)
