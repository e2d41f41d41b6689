"""A ring of frames in shared memory, from the threads of one process to one reader in another.

The node's recorder hands its messages to the writer process through this ring
(:mod:`.writer_process`): the writing side is a copy and a few stores, with no thread, no wake-up
and no system call for a small frame, so the cycle that records never waits and never lets another
thread take the GIL from it. The reader (the writer process) polls.

Memory: one ``memfd`` (anonymous shared memory, Linux; passed to the child with ``pass_fds``, gone
when both ends close it, so nothing is left in ``/dev/shm``), allocated whole at creation
(``posix_fallocate``) and mapped with ``MAP_POPULATE``: writing never page-faults. It holds a
control area of ``CONTROL_BYTES`` (the reader's position and counts, its report) and then the ring
of ``ring_bytes``.

Frames: a 32-byte header ``<Q q q I H B x>`` (commit word, log time [ns], publish time [ns],
payload length [bytes], topic index, kind) then the payload, padded to 32 bytes; positions are
absolute byte counts (offset = position mod ``ring_bytes``), a payload may wrap around the end, a
header never does. Writers (any thread) reserve space under a lock (a few hundred ns, no I/O in
it), copy outside it, and commit by writing the frame's commit word, ``sequence + 1``, last. The
reader takes frames in sequence order and stops at the first whose commit word is not the one it
expects, so a frame still being copied (or torn by a writer killed half-way) is never read; after
taking a frame it zeroes its bytes and only then advances its position, so that a stale word can
never pass for a commit. The order of those stores is what x86-64 gives (TSO: stores become
visible in program order, loads are not reordered with loads); this module refuses other machines
(:class:`RingWriter` raises) rather than rely on it there.

Payloads above ``LARGE_PAYLOAD_BYTES`` are written with ``os.pwrite`` into the same memory: the
kernel copies, with the GIL released (a 6.5 MB trajectory costs the other threads no GIL time).
Smaller ones are copied by a slice assignment under the GIL (a few µs). A frame that does not fit
in the free space is refused (``put`` returns False, the caller counts it): never a wait.

Reports, reader → writer: a JSON text in the control area under a sequence lock (odd while being
written); :meth:`RingWriter.read_report` returns the last whole one, or None.
"""

from __future__ import annotations

import mmap
import os
import platform
import struct
import threading
import time

__all__ = ["CONTROL_BYTES", "FRAME_ALIGN", "HEADER", "LARGE_PAYLOAD_BYTES", "RingReader", "RingWriter",
           "SKIP", "create_ring_memory", "frame_bytes"]

HEADER = struct.Struct("<QqqIHBx")  # commit word, log [ns], publish [ns], length, topic index, kind
FRAME_ALIGN = 32  # = HEADER.size: a header never wraps around the ring's end
CONTROL_BYTES = 64 * 1024
LARGE_PAYLOAD_BYTES = 64 * 1024  # above: os.pwrite (the GIL released while the kernel copies)
SKIP = 0  # the kind of a frame whose copy failed: committed so the reader goes on, and skipped
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_HEADER_SIZE, _pack_header, _unpack_u64, _pack_u64_into = HEADER.size, HEADER.pack, _U64.unpack_from, _U64.pack_into
# control area (byte offsets; 8-byte words written whole by one aligned store)
_READ_POS, _READ_FRAMES, _REPORT_SEQ, _REPORT_LEN, _REPORT = 0, 8, 16, 24, 64
REPORT_BYTES = CONTROL_BYTES - _REPORT
_ZEROS = bytes(1 << 20)
_ORDERED_MACHINES = ("x86_64", "amd64", "AMD64")


def frame_bytes(payload_bytes: int) -> int:
    """Ring bytes one frame takes: header and payload, padded to :data:`FRAME_ALIGN` [bytes]."""
    return -(-(HEADER.size + payload_bytes) // FRAME_ALIGN) * FRAME_ALIGN


def create_ring_memory(ring_bytes: int) -> int:
    """A new memfd of ``CONTROL_BYTES + ring_bytes``, allocated whole (zeros); returns its descriptor.

    Raises:
        ValueError: ``ring_bytes`` not a positive multiple of :data:`FRAME_ALIGN`.
        OSError: no memory for it.
    """
    if ring_bytes <= 0 or ring_bytes % FRAME_ALIGN:
        raise ValueError(f"ring_bytes: a positive multiple of {FRAME_ALIGN}, got {ring_bytes}")
    fd = os.memfd_create("lagrange_recorder_ring", os.MFD_CLOEXEC)
    try:
        os.ftruncate(fd, CONTROL_BYTES + ring_bytes)
        os.posix_fallocate(fd, 0, CONTROL_BYTES + ring_bytes)
    except OSError:
        os.close(fd)
        raise
    return fd


def _map(fd: int) -> tuple[mmap.mmap, int]:
    size = os.fstat(fd).st_size
    flags = mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)
    return mmap.mmap(fd, size, flags=flags), size - CONTROL_BYTES


class RingWriter:
    """The writing side: :meth:`put` from any thread of this process.

    Args:
        fd: the ring's memfd (:func:`create_ring_memory`); this object uses it and closes it in :meth:`close`.

    Raises:
        RuntimeError: not an x86-64 machine (the commit relies on its store order: module docstring).
    """

    def __init__(self, fd: int) -> None:
        if platform.machine() not in _ORDERED_MACHINES:
            raise RuntimeError(f"the recorder's shared-memory ring needs x86-64's memory ordering; "
                               f"this machine is {platform.machine()}")
        self._fd = fd
        self._mm, self.ring_bytes = _map(fd)
        self._lock = threading.Lock()
        self._reserved = 0  # bytes reserved so far (absolute position of the next frame)
        self.frames = 0  #: frames reserved so far (each is committed, or in flight)
        self.refused = 0  #: frames refused: no room (or closed)
        self._in_flight = 0
        self._accepting = True

    def put(self, kind: int, index: int, log_ns: int, publish_ns: int, payload) -> bool:
        """Copy one frame into the ring (``payload``: bytes-like); False if it does not fit now (or
        after :meth:`stop`): refused, counted in :attr:`refused`, never a wait. Any thread."""
        if type(payload) is not bytes:
            payload = memoryview(payload)
            if payload.ndim != 1 or payload.itemsize != 1:
                payload = payload.cast("B")
        length = len(payload)
        size = (_HEADER_SIZE + length + FRAME_ALIGN - 1) & -FRAME_ALIGN
        try:  # before anything is reserved: a field out of range refuses the frame
            header = _pack_header(0, log_ns, publish_ns, length, index, kind)
        except struct.error:
            with self._lock:
                self.refused += 1
            return False
        ring, mm = self.ring_bytes, self._mm
        with self._lock:
            start = self._reserved
            if not self._accepting or size > ring - (start - _unpack_u64(mm, _READ_POS)[0]):
                self.refused += 1
                return False
            self._reserved = start + size
            sequence = self.frames
            self.frames = sequence + 1
            self._in_flight += 1
        offset = CONTROL_BYTES + start % ring
        at = offset + _HEADER_SIZE
        copied = False
        try:
            if length <= LARGE_PAYLOAD_BYTES and at + length <= CONTROL_BYTES + ring:
                mm[at:at + length] = payload  # the usual case: one copy, no wrap
            else:
                self._copy(start + _HEADER_SIZE, memoryview(payload))
            copied = True
        except Exception:  # noqa: BLE001 - refused like a full ring: the caller counts it, the cycle goes on
            pass
        finally:  # committed even if the copy failed (then as a frame to skip: the reader must not stop here)
            if not copied:
                header = _pack_header(0, log_ns, publish_ns, length, index, SKIP)
            mm[offset:offset + _HEADER_SIZE] = header
            _pack_u64_into(mm, offset, sequence + 1)  # the commit: last
            with self._lock:
                self._in_flight -= 1
                if not copied:
                    self.refused += 1
        return copied

    def _copy(self, position: int, view: memoryview) -> None:
        offset = position % self.ring_bytes
        first = min(view.nbytes, self.ring_bytes - offset)
        for at, piece in ((CONTROL_BYTES + offset, view[:first]), (CONTROL_BYTES, view[first:])):
            if not piece.nbytes:
                continue
            if piece.nbytes <= LARGE_PAYLOAD_BYTES:
                self._mm[at:at + piece.nbytes] = piece
                continue
            while piece.nbytes:  # the kernel copies; the GIL is released meanwhile
                written = os.pwrite(self._fd, piece, at)
                piece, at = piece[written:], at + written

    @property
    def waiting(self) -> int:
        """Frames in the ring not yet taken by the reader (committed or still being copied)."""
        return self.frames - _U64.unpack_from(self._mm, _READ_FRAMES)[0]

    def stop(self, timeout: float = 5.0) -> bool:
        """Refuse every later :meth:`put` and wait (up to ``timeout`` [s]) until the frames being
        copied are committed; True if none is left in flight."""
        with self._lock:
            self._accepting = False
        deadline = time.monotonic() + timeout
        while self._in_flight and time.monotonic() < deadline:
            time.sleep(0.001)
        return not self._in_flight

    def read_report(self) -> bytes | None:
        """The reader's last whole report, or None (none yet, or being written right now)."""
        mm = self._mm
        before = _U64.unpack_from(mm, _REPORT_SEQ)[0]
        if before == 0 or before % 2:
            return None
        length = min(_U32.unpack_from(mm, _REPORT_LEN)[0], REPORT_BYTES)
        data = mm[_REPORT:_REPORT + length]
        return data if _U64.unpack_from(mm, _REPORT_SEQ)[0] == before else None

    def close(self) -> None:
        """Unmap and close the descriptor. Idempotent; no :meth:`put` may run during or after it."""
        if self._fd >= 0:
            self._mm.close()
            os.close(self._fd)
            self._fd = -1


class RingReader:
    """The reading side, in the other process (one thread).

    Args:
        fd: the ring's memfd, inherited; closed by :meth:`close`.
    """

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._mm, self.ring_bytes = _map(fd)
        self._position = _U64.unpack_from(self._mm, _READ_POS)[0]
        self._sequence = _U64.unpack_from(self._mm, _READ_FRAMES)[0]
        self._report_sequence = _U64.unpack_from(self._mm, _REPORT_SEQ)[0]
        self.skipped = 0  #: frames a writer could not finish copying (committed as SKIP)

    def take(self, limit: int = 1000) -> list[tuple[int, int, int, int, bytes]]:
        """Up to ``limit`` committed frames, in order: ``(kind, index, log_ns, publish_ns, payload)``.
        Their bytes are zeroed and given back to the writer before this returns."""
        mm, ring = self._mm, self.ring_bytes
        end = CONTROL_BYTES + ring
        frames = []
        first = self._position
        while len(frames) < limit:
            offset = CONTROL_BYTES + self._position % ring
            if _unpack_u64(mm, offset)[0] != self._sequence + 1:
                break  # not committed yet (or never will be: a writer killed while copying)
            _, log_ns, publish_ns, length, index, kind = HEADER.unpack_from(mm, offset)
            size = frame_bytes(length)
            if size > ring:
                raise RuntimeError(f"recorder ring: frame {self._sequence} claims {length} bytes, "
                                   f"more than the ring ({ring})")
            at = offset + _HEADER_SIZE
            payload = mm[at:at + length] if at + length <= end else self._read(self._position + _HEADER_SIZE, length)
            self._position += size
            self._sequence += 1
            if kind == SKIP:
                self.skipped += 1
            else:
                frames.append((kind, index, log_ns, publish_ns, payload))
        if self._position != first:
            self._zero(first, self._position - first)  # then the positions: the writer may reuse these bytes
            _pack_u64_into(mm, _READ_FRAMES, self._sequence)
            _pack_u64_into(mm, _READ_POS, self._position)
        return frames

    def _pieces(self, position: int, length: int):
        offset = position % self.ring_bytes
        first = min(length, self.ring_bytes - offset)
        yield CONTROL_BYTES + offset, first
        if length > first:
            yield CONTROL_BYTES, length - first

    def _read(self, position: int, length: int) -> bytes:
        return b"".join(self._mm[at:at + n] for at, n in self._pieces(position, length))

    def _zero(self, position: int, length: int) -> None:
        for at, n in self._pieces(position, length):
            self._mm[at:at + n] = _ZEROS[:n] if n <= len(_ZEROS) else bytes(n)

    def publish_report(self, report: bytes) -> None:
        """Put ``report`` (at most ``REPORT_BYTES``) where :meth:`RingWriter.read_report` finds it.

        Raises:
            ValueError: too long.
        """
        if len(report) > REPORT_BYTES:
            raise ValueError(f"report: at most {REPORT_BYTES} bytes, got {len(report)}")
        mm = self._mm
        self._report_sequence += 1  # odd: being written
        _U64.pack_into(mm, _REPORT_SEQ, self._report_sequence)
        _U32.pack_into(mm, _REPORT_LEN, len(report))
        mm[_REPORT:_REPORT + len(report)] = report
        self._report_sequence += 1
        _U64.pack_into(mm, _REPORT_SEQ, self._report_sequence)

    def close(self) -> None:
        """Unmap and close the descriptor. Idempotent."""
        if self._fd >= 0:
            self._mm.close()
            os.close(self._fd)
            self._fd = -1
