"""Frames from a child process of our own to its parent, on a pipe of their own.

A child that takes messages for the node (:mod:`lagrange_dynamics.ros.intake_process`) hands them
over as frames on a dedicated pipe, passed to it as an extra descriptor: never its stdout or
stderr, which the middleware and Python's own error reports write to (Fast DDS printed an XML
parser error on stdout when ``FASTRTPS_DEFAULT_PROFILES_FILE`` named a missing file, and the frame
stream read from stdout was corrupt from its first byte on).

A frame is a 48-byte header ``<4sI5q`` — the magic word :data:`MAGIC` (its last byte the protocol
version), the :class:`Kind`, a length [bytes] and four int64 values — followed, for a
:attr:`Kind.MESSAGE` only, by ``length`` bytes of payload. The reader trusts nothing: a header
without the magic word, of another version, of an unknown kind, a message longer than the bound
the reader was given, the stream ending (inside a frame or between frames), a read that fails,
and nothing at all arriving within the reader's deadline are each a :class:`FrameError` naming
what happened. The parent then knows the child can no longer be believed: it kills it and starts
another. A child writes a :attr:`Kind.HEARTBEAT` every :data:`HEARTBEAT_PERIOD_S` so that the
parent tells a quiet child from a hung one.

numpy and the standard library only (the dynamics library never imports rclpy, nor does this).
"""

from __future__ import annotations

import enum
import os
import select
import struct
import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["END_OF_STREAM", "FRAME_HEADER", "Frame", "FrameError", "FrameReader", "FrameWriter", "HEARTBEAT_PERIOD_S",
           "Kind", "MAGIC"]

MAGIC = b"LDF\x01"
"""Every frame header's first four bytes: ``LDF`` and the protocol version (1)."""
FRAME_HEADER = struct.Struct("<4sI5q")
"""magic, kind, length [bytes], four int64 values (their meaning is the kind's)."""
END_OF_STREAM = "end of its frame stream"
"""The FrameError message of a stream that ended between frames (the writer closed it, or exited)."""
HEARTBEAT_PERIOD_S = 0.1
"""How often a child writes a heartbeat [s] (from its own loop, so a hung loop stops them)."""


class Kind(enum.IntEnum):
    """What a frame is."""

    MESSAGE = 0  #: ``length`` bytes of payload follow; the values are the message's
    HEARTBEAT = 1  #: the child's loop is alive; nothing follows
    REFUSED = 2  #: a message of ``length`` bytes was longer than the child's bound: not sent
    LIMIT = 3  #: the child applies the bound ``length`` to the messages after this frame


class FrameError(Exception):
    """The frame stream can no longer be trusted; the message says what happened."""


@dataclass(frozen=True)
class Frame:
    """One frame read: its kind, its length [bytes], its four values and (a MESSAGE's) payload, shape (length,) uint8."""

    kind: Kind
    length: int
    values: tuple[int, int, int, int]
    payload: np.ndarray | None = None


class FrameReader:
    """Reads frames from ``fd`` (a pipe's read end), each read with the GIL released (poll, readv).

    Args:
        fd: the descriptor (not closed here).
        max_payload: the longest MESSAGE payload accepted [bytes]; longer is a protocol error.
            May be changed between reads (attribute).
    """

    def __init__(self, fd: int, max_payload: int) -> None:
        self.fd = fd
        self.max_payload = int(max_payload)
        self._poll = select.poll()
        self._poll.register(fd, select.POLLIN)
        self._header = bytearray(FRAME_HEADER.size)

    def _fill(self, buffer: memoryview, deadline_s: float, what: str) -> None:
        """Fill ``buffer``, waiting at most ``deadline_s`` [s] for each piece; FrameError otherwise."""
        done = 0
        while done < len(buffer):
            try:
                if not self._poll.poll(max(0, int(deadline_s * 1000))):
                    inside = f" inside {what} ({done} of {len(buffer)} bytes)" if done else ""
                    raise FrameError(f"nothing received for {deadline_s:g} s{inside}: the child is hung")
                got = os.readv(self.fd, [buffer[done:]])
            except OSError as exc:
                raise FrameError(f"reading its frames failed: {exc}") from exc
            if got == 0:
                if done == 0 and what == "a frame header":
                    raise FrameError(END_OF_STREAM)
                raise FrameError(f"{END_OF_STREAM} inside {what} (short read: {done} of {len(buffer)} bytes)")
            done += got

    def read(self, deadline_s: float) -> Frame:
        """The next frame; waits at most ``deadline_s`` [s] for each of its pieces. Raises FrameError."""
        self._fill(memoryview(self._header), deadline_s, "a frame header")
        magic, kind, length, *values = FRAME_HEADER.unpack(self._header)
        if magic[:3] != MAGIC[:3]:
            raise FrameError(f"bad frame magic {bytes(self._header[:16])!r}: its frame stream is corrupt")
        if magic != MAGIC:
            raise FrameError(f"frame protocol version {magic[3]}, expected {MAGIC[3]}")
        try:
            kind = Kind(kind)
        except ValueError:
            raise FrameError(f"unknown frame kind {kind}: its frame stream is corrupt") from None
        if kind is not Kind.MESSAGE:
            return Frame(kind, length, tuple(values))
        if not 0 <= length <= self.max_payload:
            raise FrameError(f"frame of {length} bytes, more than the {self.max_payload} bytes allowed")
        payload = np.empty(length, dtype=np.uint8)  # not zero-filled: its pages are touched by the read
        self._fill(memoryview(payload), deadline_s, f"a frame of {length} bytes")
        return Frame(kind, length, tuple(values), payload)


class FrameWriter:
    """Writes frames to ``fd`` (a pipe's write end); thread-safe (one frame at a time)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._lock = threading.RLock()  # locked() and write() nest

    def _write_all(self, data) -> None:
        view = memoryview(data).cast("B")
        while view:
            view = view[os.write(self.fd, view):]

    def write(self, kind: Kind, payload=b"", length: int | None = None, values: tuple[int, int, int, int] = (0, 0, 0, 0)) -> None:
        """One frame: a MESSAGE carries ``payload`` (length = its size); the other kinds carry
        ``length`` as their value and no payload. Raises OSError (BrokenPipeError: the reader is gone)."""
        size = len(memoryview(payload).cast("B")) if kind is Kind.MESSAGE else int(length or 0)
        header = FRAME_HEADER.pack(MAGIC, int(kind), size, *(int(v) for v in values))
        with self._lock:
            self._write_all(header)
            if kind is Kind.MESSAGE and size:
                self._write_all(payload)

    def locked(self):
        """The lock a frame is written under: hold it to make a decision and its frame one step."""
        return self._lock
