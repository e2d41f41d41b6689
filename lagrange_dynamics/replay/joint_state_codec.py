"""JointState CDR in bulk: many messages of one layout decoded or encoded as numpy rows.

A replayed hour at 1 kHz is 3.6 M JointStates; decoding each with rosbags costs ~12 µs, encoding
~9 µs (measured here), most of the time budget. Messages that share a layout (same joint names,
same array lengths: a stream from one driver) differ only in their stamp and float arrays, so a
batch is stacked as an (N, L) byte array and those fields are read or written through numpy views
at offsets computed once from the canonical CDR rules. The first message of every group is
decoded by rosbags too and must agree exactly, and every row must carry the same significant
structure bytes (counts and names); rows that do not fall back to per-message decoding
(rosbags, then rclpy, which also reads Fast CDR's padding after empty sequences).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.errors import ReplayError

__all__ = ["DecodedStates", "JointStateEncoder", "decode_joint_states"]

TYPE = "sensor_msgs/msg/JointState"
_STORE = get_typestore(Stores.ROS2_JAZZY)


def _align(pos: int, size: int) -> int:
    body = pos - 4  # CDR alignment counts from the end of the 4-byte encapsulation header
    return pos + (-body % size)


@dataclass(frozen=True)
class _Layout:
    length: int
    names: tuple[str, ...]
    counts: tuple[int, int, int]  # position, velocity, effort
    data_offsets: tuple[int, int, int]
    significant: np.ndarray  # bool (length,): bytes outside stamp, floats and padding


def _layout(names: Sequence[str], frame_id: str, counts: tuple[int, int, int], pad_empty: bool = False) -> _Layout:
    """Byte layout of a JointState; ``pad_empty``: Fast CDR's 8-byte padding after empty sequences too."""
    significant: list[tuple[int, int]] = []
    pos = 12  # encapsulation 4 + stamp 8
    encoded = frame_id.encode()
    significant.append((pos, pos + 4 + len(encoded) + 1))
    pos += 4 + len(encoded) + 1
    pos = _align(pos, 4)
    significant.append((pos, pos + 4))
    pos += 4
    for name in names:
        pos = _align(pos, 4)
        raw = name.encode()
        significant.append((pos, pos + 4 + len(raw) + 1))
        pos += 4 + len(raw) + 1
    offsets = []
    for count in counts:
        pos = _align(pos, 4)
        significant.append((pos, pos + 4))
        pos += 4
        if count or pad_empty:
            pos = _align(pos, 8)
        offsets.append(pos)
        pos += 8 * count
    mask = np.zeros(pos, dtype=bool)
    mask[:4] = True
    for start, stop in significant:
        mask[start:stop] = True
    return _Layout(pos, tuple(names), counts, tuple(offsets), mask)  # type: ignore[arg-type]


@dataclass
class DecodedStates:
    """A batch of JointStates as arrays.

    Attributes:
        names: per row, the joint names (a shared tuple for a group).
        stamp_ns: (N,) header stamps. position: list of (m,) arrays, velocity/effort likewise
        (empty arrays where the message had none). errors: per row, None or the decode error text.
    """

    names: list[tuple[str, ...]]
    stamp_ns: np.ndarray
    position: list[np.ndarray]
    velocity: list[np.ndarray]
    effort: list[np.ndarray]
    errors: list[str | None]


def _decode_one(raw: bytes) -> Any:
    try:
        return _STORE.deserialize_cdr(raw, TYPE)
    except Exception as rosbags_error:  # noqa: BLE001 - try the Fast CDR-tolerant decoder next
        try:
            from rclpy.serialization import deserialize_message
            from sensor_msgs.msg import JointState
        except ImportError:
            raise ReplayError(f"cannot decode JointState: {rosbags_error}") from None
        try:
            return deserialize_message(bytes(raw), JointState)
        except Exception as exc:  # noqa: BLE001
            raise ReplayError(f"cannot decode JointState: {rosbags_error}; rclpy: {exc}") from None


def decode_joint_states(raws: Sequence[bytes]) -> DecodedStates:
    """Decode a batch of serialised JointStates (see the module docstring for the fast path)."""
    count = len(raws)
    empty = np.empty(0)
    out = DecodedStates([()] * count, np.zeros(count, dtype=np.int64), [empty] * count, [empty] * count,
                        [empty] * count, [None] * count)
    by_length: dict[int, list[int]] = {}
    for k, raw in enumerate(raws):
        by_length.setdefault(len(raw), []).append(k)
    for length, rows in by_length.items():
        while rows:
            rows = _decode_group(raws, rows, length, out)
    return out


def _decode_slow(raws: Sequence[bytes], k: int, out: DecodedStates) -> Any:
    try:
        msg = _decode_one(raws[k])
    except ReplayError as exc:
        out.errors[k] = str(exc)
        return None
    out.names[k] = tuple(msg.name)
    out.stamp_ns[k] = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    out.position[k] = np.asarray(msg.position, float)
    out.velocity[k] = np.asarray(msg.velocity, float)
    out.effort[k] = np.asarray(msg.effort, float)
    return msg


def _decode_group(raws: Sequence[bytes], rows: list[int], length: int, out: DecodedStates) -> list[int]:
    """Decode every row that shares the first row's layout; return the rows left over."""
    first = rows[0]
    msg = _decode_slow(raws, first, out)
    if msg is None or len(rows) == 1:
        return rows[1:]
    counts = (len(out.position[first]), len(out.velocity[first]), len(out.effort[first]))
    for pad_empty in (False, True):  # canonical CDR, then Fast CDR's variant
        layout = _layout(out.names[first], msg.header.frame_id, counts, pad_empty)
        if layout.length <= length and _matches(raws[first], layout, out, first):
            break
    else:
        return rows[1:]  # this one decodes only the slow way; the next row tries again
    mask = np.zeros(length, dtype=bool)
    mask[:layout.length] = layout.significant  # trailing final padding may hold anything
    block = np.frombuffer(b"".join(raws[k] for k in rows), dtype=np.uint8).reshape(len(rows), length)
    same = (block[:, mask] == block[0, mask]).all(axis=1)
    fast_block = block[same]
    sec = fast_block[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nanosec = fast_block[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    arrays = [fast_block[:, offset:offset + 8 * count].copy().view("<f8") if count
              else np.empty((fast_block.shape[0], 0)) for count, offset in zip(layout.counts, layout.data_offsets)]
    fast_rows = [k for k, ok in zip(rows, same) if ok]
    stamp_ns = sec * 1_000_000_000 + nanosec
    for j, k in enumerate(fast_rows):
        out.names[k] = layout.names
        out.position[k], out.velocity[k], out.effort[k] = arrays[0][j], arrays[1][j], arrays[2][j]
    out.stamp_ns[np.asarray(fast_rows)] = stamp_ns
    return [k for k, ok in zip(rows, same) if not ok]


def _matches(raw: bytes, layout: _Layout, out: DecodedStates, k: int) -> bool:
    """The offsets reproduce rosbags' (or rclpy's) decoding of this message exactly."""
    row = np.frombuffer(raw, dtype=np.uint8)
    for count, offset, values in zip(layout.counts, layout.data_offsets,
                                     (out.position[k], out.velocity[k], out.effort[k])):
        if count and not np.array_equal(row[offset:offset + 8 * count].copy().view("<f8"), values):
            return False
    return True


class JointStateEncoder:
    """Canonical CDR of JointStates with fixed names and full arrays, many at a time.

    Args:
        names: the joint names of every message.
    """

    def __init__(self, names: Sequence[str]) -> None:
        n = len(names)
        self.layout = _layout(list(names), "", (n, n, n))
        msg_type = _STORE.types[TYPE]
        header = _STORE.types["std_msgs/msg/Header"](stamp=_STORE.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                      frame_id="")
        zeros = np.zeros(n)
        template = bytes(_STORE.serialize_cdr(msg_type(header=header, name=list(names), position=zeros,
                                                       velocity=zeros, effort=zeros), TYPE))
        if len(template) < self.layout.length:
            raise ReplayError("JointState layout does not match rosbags' serialisation")
        self._template = np.frombuffer(template, dtype=np.uint8)
        self.n = n

    def encode(self, stamp_ns: np.ndarray, position: np.ndarray, velocity: np.ndarray,
               effort: np.ndarray) -> list[bytes]:
        """Messages for stamps (N,) and (N, n) arrays, as bytes each."""
        count = stamp_ns.shape[0]
        block = np.tile(self._template, (count, 1))
        sec, nanosec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), 1_000_000_000)
        block[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(count, 4)
        block[:, 8:12] = nanosec.astype("<u4").view(np.uint8).reshape(count, 4)
        for values, offset in zip((position, velocity, effort), self.layout.data_offsets):
            block[:, offset:offset + 8 * self.n] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8)
        width = block.shape[1]
        flat = block.tobytes()
        return [flat[k * width:(k + 1) * width] for k in range(count)]
