"""JointTrajectory CDR straight into numpy arrays, so a long trajectory never stalls the cycle.

rclpy turns a received message into Python objects on the executor thread before any callback
sees it: 260 ms for a 20,000-point trajectory here, every torque command waiting behind it. The
node therefore takes trajectories as serialised bytes (a ``raw`` subscription) and reads them
here: the header and joint names one by one, the points with numpy. Every point of a valid
trajectory carries the same fields (positions, velocities, accelerations, effort counts), so its
byte layout depends only on where it starts modulo 8: at most two layouts follow each other, and every
field of every point is gathered at once through float64/uint32 views. An empty float64 sequence
is read without padding after it (what rclpy's Fast CDR writes, checked byte by byte), then, if
that does not account for the points, with the 8-byte padding some writers add; bytes after the
last point are ignored (rclpy's serialised buffers carry some). A message whose points
differ in layout is reported at its first deviating point, named as the slow path would; anything
else unexpected returns None (the caller then falls back to rclpy). numpy only.
"""

from __future__ import annotations

import numpy as np

from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.messages import TrajectoryFields

__all__ = ["decode_trajectory", "trajectory_bytes"]

_FIELDS = ("positions", "velocities", "accelerations", "effort")


def trajectory_bytes(points: int, joints: int) -> int:
    """Serialised size [bytes] of a trajectory of ``points`` points with positions, velocities,
    accelerations and efforts for ``joints`` joints (an upper estimate: names and padding included)."""
    return 4096 + 64 * joints + points * (4 * (8 * joints + 8) + 8)


def _align(pos: int, size: int) -> int:
    return pos + (-(pos - 4) % size)  # CDR alignment counts from the end of the 4-byte encapsulation


def _layout(residue: int, counts: tuple[int, ...], pad_empty: bool) -> tuple[list[int], list[int], int, int]:
    """One point starting at body offset ≡ residue (mod 8): length-field and data offsets, time offset, size."""
    rel, lengths, data = 0, [], []
    for count in counts:
        lengths.append(rel)
        rel += 4
        if (count or pad_empty) and (residue + rel) % 8:
            rel += 4
        data.append(rel)
        rel += 8 * count
    return lengths, data, rel, rel + 8


class _Reader:
    def __init__(self, raw: memoryview) -> None:
        self.raw, self.pos = raw, 4

    def u32(self) -> int:
        self.pos = _align(self.pos, 4)
        value = int.from_bytes(self.raw[self.pos:self.pos + 4], "little")
        self.pos += 4
        return value

    def string(self) -> str:
        length = self.u32()
        text = bytes(self.raw[self.pos:self.pos + length])
        self.pos += length
        return text.rstrip(b"\0").decode("utf-8", errors="replace")


def _first_point_counts(raw: memoryview, start: int, pad_empty: bool) -> tuple[int, ...] | None:
    reader = _Reader(raw)
    reader.pos = start
    counts = []
    for _ in _FIELDS:
        count = reader.u32()
        if count > len(raw):
            return None
        if count or pad_empty:
            reader.pos = _align(reader.pos, 8)
        reader.pos += 8 * count
        counts.append(count)
    return tuple(counts)


def decode_trajectory(raw: bytes | memoryview, max_points: int | None = None) -> TrajectoryFields | None:
    """Read a serialised ``trajectory_msgs/msg/JointTrajectory`` (little-endian CDR), from any
    bytes-like object, without copying it (the arrays returned are copies of their own).

    Returns None where the fast path does not apply (big-endian, points of differing effort counts,
    a size it cannot account for): decode it another way then.

    Raises:
        StateError: more than ``max_points`` points, or a point whose fields differ from points[0]
            (named like :func:`lagrange_dynamics.feedforward.messages.trajectory_fields`).
    """
    raw = memoryview(raw).cast("B")
    if len(raw) < 16 or raw[1] != 1:  # CDR_LE / PL_CDR_LE only
        return None
    reader = _Reader(raw)
    sec = int.from_bytes(raw[4:8], "little", signed=True)
    nanosec = int.from_bytes(raw[8:12], "little")
    reader.pos = 12
    reader.string()  # frame_id
    name_count = reader.u32()
    if name_count > len(raw):
        return None
    names = [reader.string() for _ in range(name_count)]
    count = reader.u32()
    if max_points is not None and count > max_points:
        raise StateError(f"points: {count} points, more than max_trajectory_points ({max_points})")
    start = reader.pos
    m = len(names)
    empty = np.zeros((count, 0))
    if count == 0:
        return TrajectoryFields(sec * 1_000_000_000 + nanosec, names, np.zeros(0), np.zeros((0, m)), empty, empty, empty,
                                start)
    if count > len(raw):
        return None
    words = np.frombuffer(raw, dtype="<u4", count=len(raw) // 4)
    doubles = np.frombuffer(raw, dtype="<f8", offset=4, count=(len(raw) - 4) // 8)
    outcomes = []
    for pad_empty in (False, True):  # canonical first (what Fast CDR 2 writes, checked), then padded
        counts = _first_point_counts(raw, start, pad_empty)
        if counts is None:
            outcomes.append(None)
            continue
        bad_at, outcome = _gather(words, doubles, start, count, counts, pad_empty, m, len(raw))
        if bad_at is None:
            return TrajectoryFields(sec * 1_000_000_000 + nanosec, names, *outcome)
        outcomes.append(outcome)
    if isinstance(outcomes[0], StateError):
        raise outcomes[0]  # read the canonical way, this point breaks the layout of points[0]
    return None  # not for the fast path (e.g. effort on some points only): decode it another way


def _gather(words: np.ndarray, doubles: np.ndarray, start: int, count: int, counts: tuple[int, ...],
            pad_empty: bool, m: int, size_bytes: int):
    """(None, arrays) when every point has the layout of points[0]; else (first bad point, StateError or None)."""
    residue = (start - 4) % 8
    layout_a = _layout(residue, counts, pad_empty)
    k = np.arange(count)
    if layout_a[3] % 8 == 0:  # every point starts at the same residue
        starts = start + k * layout_a[3]
        odd = np.zeros(count, dtype=bool)
        layout_b = layout_a
    else:
        layout_b = _layout((residue + 4) % 8, counts, pad_empty)
        if layout_b[3] % 8 == 0:  # points[0] in layout A, all later ones in layout B
            odd = k > 0
            starts = start + np.where(odd, layout_a[3] + (k - 1) * layout_b[3], 0)
        else:  # A, B, A, B, …
            odd = (k % 2) == 1
            starts = start + (k // 2) * (layout_a[3] + layout_b[3]) + np.where(odd, layout_a[3], 0)
    size = np.where(odd, layout_b[3], layout_a[3])
    end = int(starts[-1] + size[-1])
    lengths = []
    limit = words.shape[0] - 1
    for f in range(4):
        offsets = starts + np.where(odd, layout_b[0][f], layout_a[0][f])
        lengths.append(words[np.clip(offsets // 4, 0, limit)])
    lengths = np.stack(lengths, axis=1)  # (K, 4)
    mismatch = (lengths != np.asarray(counts)).any(axis=1)
    if mismatch.any() or counts[0] != m or counts[3] not in (0, m):
        bad_point = int(np.argmax(mismatch)) if mismatch.any() else 0
        if counts[0] != m:
            bad_point = 0
        row = lengths[bad_point].tolist() if mismatch.any() else list(counts)
        for f, name in enumerate(_FIELDS):
            value = int(row[f])
            if f == 0 and value != m:
                return bad_point, StateError(f"points[{bad_point}].positions: {value} values for {m} joint_names")
            if f in (1, 2) and value != counts[f]:
                return bad_point, StateError(
                    f"points[{bad_point}].{name}: {value} values, expected {counts[f]} "
                    "(every point carries the same fields as points[0])")
            if f == 3 and value not in (0, m):
                return bad_point, StateError(f"points[{bad_point}].effort: {value} values for {m} joint_names")
            if f == 3 and value != counts[3]:
                return bad_point, None  # effort present on some points only: valid, not for the fast path
        return bad_point, None
    if end > size_bytes:
        return count, None
    arrays = []
    for f in range(4):
        width = counts[f]
        data_at = starts + np.where(odd, layout_b[1][f], layout_a[1][f])
        index = ((data_at - 4) // 8)[:, None] + np.arange(width)[None, :]
        arrays.append(doubles[index] if width else np.zeros((count, 0)))
    time_at = starts + np.where(odd, layout_b[2], layout_a[2])
    sec = words[time_at // 4].view("<i4").astype(np.int64)
    nanosec = words[time_at // 4 + 1].astype(np.int64)
    times = sec + nanosec * 1e-9
    return None, (times, arrays[0], arrays[1], arrays[2], arrays[3], end)
