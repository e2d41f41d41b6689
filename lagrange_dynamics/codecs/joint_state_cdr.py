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

import struct
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.errors import ReplayError

__all__ = ["DecodedStates", "JointStateEncoder", "StateGroup", "decode_joint_states"]

TYPE = "sensor_msgs/msg/JointState"
_STAMP = struct.Struct("<iI")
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
class StateGroup:
    """Messages of one layout: rows (G,) into the batch; names; stamp_ns (G,); position, velocity,
    effort: (G, m) arrays (width 0 where the messages had none)."""

    rows: np.ndarray
    names: tuple[str, ...]
    stamp_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass
class DecodedStates:
    """A decoded batch: groups of equal layout, ``errors``: {row: why it could not be decoded}, and
    ``log_ns`` (rows,) the bag's log time of each row where a bag reader filled it in, else None."""

    groups: list[StateGroup]
    errors: dict[int, str]
    log_ns: np.ndarray | None = None

    def row(self, k: int) -> tuple[tuple[str, ...], int, np.ndarray, np.ndarray, np.ndarray]:
        """(names, stamp_ns, position, velocity, effort) of one row (for tests and errors)."""
        for g in self.groups:
            hit = np.nonzero(g.rows == k)[0]
            if hit.size:
                j = hit[0]
                return g.names, int(g.stamp_ns[j]), g.position[j], g.velocity[j], g.effort[j]
        raise KeyError(k)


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
    out = DecodedStates([], {})
    by_length: dict[int, list[int]] = {}
    for k, raw in enumerate(raws):
        by_length.setdefault(len(raw), []).append(k)
    for length, rows in by_length.items():
        while rows:
            rows = _decode_group(raws, rows, length, out)
    return out


def _single(k: int, msg: Any) -> StateGroup:
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    return StateGroup(np.array([k]), tuple(msg.name), np.array([stamp], dtype=np.int64),
                      *(np.asarray(a, float).reshape(1, -1) for a in (msg.position, msg.velocity, msg.effort)))


def _decode_group(raws: Sequence[bytes], rows: list[int], length: int, out: DecodedStates) -> list[int]:
    """Decode every row that shares the first row's layout; return the rows left over."""
    first = rows[0]
    try:
        msg = _decode_one(raws[first])
    except ReplayError as exc:
        out.errors[first] = str(exc)
        return rows[1:]
    single = _single(first, msg)
    if len(rows) == 1:
        out.groups.append(single)
        return []
    counts = (single.position.shape[1], single.velocity.shape[1], single.effort.shape[1])
    for pad_empty in (False, True):  # canonical CDR, then Fast CDR's variant
        layout = _layout(single.names, msg.header.frame_id, counts, pad_empty)
        if layout.length <= length and _matches(raws[first], layout, single):
            break
    else:
        out.groups.append(single)  # this one decodes only the slow way; the next row tries again
        return rows[1:]
    mask = np.zeros(length, dtype=bool)
    mask[:layout.length] = layout.significant  # trailing final padding may hold anything
    block = np.frombuffer(b"".join(raws[k] for k in rows), dtype=np.uint8).reshape(len(rows), length)
    same = (block[:, mask] == block[0, mask]).all(axis=1)
    fast = block[same]
    sec = fast[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nanosec = fast[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    arrays = [fast[:, offset:offset + 8 * count].copy().view("<f8") if count else np.empty((fast.shape[0], 0))
              for count, offset in zip(layout.counts, layout.data_offsets)]
    row_index = np.asarray(rows)
    out.groups.append(StateGroup(row_index[same], layout.names, sec * 1_000_000_000 + nanosec, *arrays))
    return row_index[~same].tolist()


def _matches(raw: bytes, layout: _Layout, single: StateGroup) -> bool:
    """The offsets reproduce rosbags' (or rclpy's) decoding of this message exactly."""
    row = np.frombuffer(raw, dtype=np.uint8)
    for count, offset, values in zip(layout.counts, layout.data_offsets,
                                     (single.position[0], single.velocity[0], single.effort[0])):
        if count and not np.array_equal(row[offset:offset + 8 * count].copy().view("<f8"), values):
            return False
    return True


class JointStateEncoder:
    """Canonical CDR of JointStates of one layout, many at a time or one by one.

    Args:
        names: the joint names of every message. frame_id: their header's frame_id.
        counts: lengths of position, velocity, effort (default: full, ``len(names)`` each).

    Raises:
        ReplayError: rosbags serialises this layout differently from the CDR rules used here.
    """

    def __init__(self, names: Sequence[str], frame_id: str = "", counts: tuple[int, int, int] | None = None) -> None:
        n = len(names)
        self.counts = counts if counts is not None else (n, n, n)
        self.layout = _layout(list(names), frame_id, self.counts)
        msg_type = _STORE.types[TYPE]
        header = _STORE.types["std_msgs/msg/Header"](stamp=_STORE.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                      frame_id=frame_id)
        template = bytes(_STORE.serialize_cdr(msg_type(header=header, name=list(names), position=np.zeros(self.counts[0]),
                                                       velocity=np.zeros(self.counts[1]), effort=np.zeros(self.counts[2])),
                                              TYPE))
        if len(template) < self.layout.length:
            raise ReplayError("JointState layout does not match rosbags' serialisation")
        self._template_bytes = template
        self._template = np.frombuffer(template, dtype=np.uint8)
        self.n = n

    def encode(self, stamp_ns: np.ndarray, position: np.ndarray, velocity: np.ndarray,
               effort: np.ndarray) -> list[bytes]:
        """Messages for stamps (N,) and (N, count) arrays, as bytes each."""
        block = self.encode_block(stamp_ns, position, velocity, effort)
        width = block.shape[1]
        flat = block.tobytes()
        return [flat[k * width:(k + 1) * width] for k in range(block.shape[0])]

    def encode_block(self, stamp_ns: np.ndarray, position: np.ndarray, velocity: np.ndarray,
                     effort: np.ndarray) -> np.ndarray:
        """The messages of :meth:`encode` as the rows of one (N, message bytes) uint8 array."""
        count = stamp_ns.shape[0]
        block = np.tile(self._template, (count, 1))
        sec, nanosec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), 1_000_000_000)
        block[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(count, 4)
        block[:, 8:12] = nanosec.astype("<u4").view(np.uint8).reshape(count, 4)
        for values, offset, width in zip((position, velocity, effort), self.layout.data_offsets, self.counts):
            if width:
                block[:, offset:offset + 8 * width] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8)
        return block

    def encode_one(self, sec: int, nanosec: int, position: Sequence[float], velocity: Sequence[float],
                   effort: Sequence[float]) -> bytes:
        """One message (the live recorder's path: about 4 µs, no numpy batch set-up)."""
        out = bytearray(self._template_bytes)
        _STAMP.pack_into(out, 4, sec, nanosec)
        for values, offset, width in zip((position, velocity, effort), self.layout.data_offsets, self.counts):
            if width:
                out[offset:offset + 8 * width] = np.asarray(values, dtype="<f8").tobytes()
        return bytes(out)
