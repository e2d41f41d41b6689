"""Canonical CDR bytes of rclpy messages, for logs that every reader opens.

Fast CDR (rclpy's ``serialize_message``, what rosbag2 stores) pads to 8 bytes after an *empty*
float64/int64 sequence. rclpy and mcap_ros2 read that, but ``rosbags`` refuses such a message
("CDR message size mismatch"). A JointState without efforts, or a trajectory point without
accelerations, has one. The recorder stores those inputs re-encoded by rosbags' serialiser
(canonical CDR, same content, read by all three); other messages keep rclpy's bytes. The
conversion runs in the recorder's sender thread, not in the control callback.

JointStates (one per cycle) take a fast path: replay's
:class:`~lagrange_dynamics.codecs.joint_state_cdr.JointStateEncoder`, one per layout (frame_id,
names, array lengths), writes stamp and float64 arrays into a template rosbags serialised once:
about 4 µs against 16 µs through rosbags' objects, GIL time that raised the node's p99
latency with recording on (doc/safety.md, rule 13). Equal byte for byte (tested).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.errors import ReplayError
from lagrange_dynamics.codecs.joint_state_cdr import JointStateEncoder  # numpy + rosbags only

__all__ = ["canonical_cdr", "needs_canonical_cdr", "rosbags_cdr"]

_STORE = get_typestore(Stores.ROS2_JAZZY)
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_DTYPES = {"float64": np.float64, "float32": np.float32, "int8": np.int8, "uint8": np.uint8, "byte": np.uint8,
           "char": np.uint8, "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
           "int64": np.int64, "uint64": np.uint64, "bool": np.bool_}


def _convert(value: Any, type_name: str) -> Any:
    _, fields = _STORE.fielddefs[type_name]
    return _STORE.types[type_name](**{name: _field(getattr(value, name), int(kind), detail)
                                      for name, (kind, detail) in fields})


def _field(value: Any, kind: int, detail: Any) -> Any:
    if kind == _NAME:
        return _convert(value, detail)
    if kind == _BASE:
        return int(value[0]) if isinstance(value, bytes) and detail[0] in ("byte", "char") else value
    (sub_kind, sub_detail), _ = detail
    if int(sub_kind) == _BASE and sub_detail[0] in _DTYPES:
        return np.asarray(value, dtype=_DTYPES[sub_detail[0]])
    if int(sub_kind) == _BASE:
        return list(value)
    return [_convert(item, sub_detail) for item in value]


def rosbags_cdr(msg: Any, type_name: str) -> bytes:
    """CDR bytes of an rclpy message (``pkg/msg/Type``) through rosbags' serialiser (any type)."""
    return bytes(_STORE.serialize_cdr(_convert(msg, type_name), type_name))


def canonical_cdr(msg: Any, type_name: str) -> bytes:
    """CDR bytes of an rclpy message (``pkg/msg/Type``) as rosbags serialises them."""
    if type_name == _JOINT_STATE:
        return _joint_state_cdr(msg)
    return rosbags_cdr(msg, type_name)


_JOINT_STATE = "sensor_msgs/msg/JointState"
_ENCODERS: dict[tuple, JointStateEncoder | None] = {}  # by layout; None: not one the encoder knows
_MAX_ENCODERS = 64


def _joint_state_cdr(msg: Any) -> bytes:
    key = (msg.header.frame_id, tuple(msg.name), (len(msg.position), len(msg.velocity), len(msg.effort)))
    encoder = _ENCODERS.get(key, False)
    if encoder is False:
        if len(_ENCODERS) >= _MAX_ENCODERS:
            _ENCODERS.clear()
        try:
            encoder = _ENCODERS[key] = JointStateEncoder(key[1], key[0], key[2])
        except ReplayError:
            encoder = _ENCODERS[key] = None
    if encoder is None:
        return rosbags_cdr(msg, _JOINT_STATE)
    stamp = msg.header.stamp
    return encoder.encode_one(stamp.sec, stamp.nanosec, msg.position, msg.velocity, msg.effort)


def needs_canonical_cdr(msg: Any, type_name: str) -> bool:
    """Whether rclpy's bytes of this message would carry padding that rosbags refuses."""
    if type_name == "sensor_msgs/msg/JointState":
        return not (len(msg.position) and len(msg.velocity) and len(msg.effort))
    return True  # trajectories and anything else: rare messages, always canonical
