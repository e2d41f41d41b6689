"""The newest value of each of a few inputs, handed from one writer process to one reader in
shared memory: a slot per input, written without ever blocking the reader and read without a lock.

Why: the node's cycle must take the newest wrench of each arm without a callback, a thread or a
system call in its process (issue 27). A child process takes the wrenches and writes them here;
the cycle reads each slot once per cycle (a few hundred nanoseconds when nothing is new).

How (a *latch*, Linux's ``raw_write_seqcount_latch``): each slot has a sequence counter ``seq``
and two copies of its value. To publish value number ``k`` (``k`` = 1, 2, …) the writer
increments ``seq`` to ``2k − 1`` (odd: readers use copy 1), writes copy 0, increments ``seq`` to
``2k`` (even: readers use copy 0), writes copy 1. A reader reads ``seq``, copies the value out of
copy ``seq & 1``, and reads ``seq`` again: the writer never touches the copy a reader is told to
use while ``seq`` stays as it was, so an unchanged ``seq`` means an untorn copy. A writer stalled
in the middle (preempted, killed) never blocks the reader: it gets the previous complete value.
Each copy also carries its value's number ``k`` (so the reader knows whether it took it already)
and a CRC-32 of the whole copy: on a processor that reorders stores (not x86-64, where this was
measured) a copy torn despite the counter is refused too. The counters are aligned 8-byte words,
read and written whole (``memoryview.cast("Q")``).

Layout of a slot (``SLOT_BYTES``): word 0 ``seq``, then two copies of ``COPY_BYTES`` each:
word 0 ``k``, 1 CRC-32 of the rest of the copy (from word 2 to the end of its payload),
2 payload length [bytes], 3–7 the caller's five int64 ``ints``, 8–15 the caller's eight float64
``floats``, then ``PAYLOAD_BYTES`` of payload. No rclpy here: the reader is the node, the writer
any process.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

__all__ = ["COPY_BYTES", "LatestSlots", "PAYLOAD_BYTES", "SLOT_BYTES", "SlotValue", "slots_bytes"]

WORD = 8
N_INTS, N_FLOATS = 5, 8
HEADER_WORDS = 3 + N_INTS + N_FLOATS  # k, crc, length, ints, floats
PAYLOAD_BYTES = 1024
"""The longest payload a slot holds [bytes] (a WrenchStamped is 84 bytes with a 10-character frame)."""
COPY_BYTES = HEADER_WORDS * WORD + PAYLOAD_BYTES
SLOT_BYTES = WORD + 2 * COPY_BYTES
READ_ATTEMPTS = 4  # a reader that saw the writer move on under it tries again this often, then gives up


def slots_bytes(count: int) -> int:
    """The size of a buffer for ``count`` slots [bytes]."""
    return count * SLOT_BYTES


@dataclass(frozen=True)
class SlotValue:
    """One value as read from a slot: ``number`` k (1 for the first value ever written, …), the
    caller's ``ints`` (5) and ``floats`` (8), and ``payload`` (bytes, at most PAYLOAD_BYTES)."""

    number: int
    ints: tuple[int, ...]
    floats: tuple[float, ...]
    payload: bytes


class LatestSlots:
    """``count`` slots over ``buffer`` (writable, at least :func:`slots_bytes` ``(count)`` bytes,
    8-byte aligned: an mmap). One process writes a slot (:meth:`write`), another reads it (:meth:`read`)."""

    def __init__(self, buffer, count: int) -> None:
        view = memoryview(buffer)
        if len(view) < slots_bytes(count):
            raise ValueError(f"buffer: {len(view)} bytes, {count} slots need {slots_bytes(count)}")
        self.count = count
        self._bytes = view[:slots_bytes(count)].cast("B")
        self._u64 = self._bytes.cast("Q")
        self._i64 = self._bytes.cast("q")
        self._f64 = self._bytes.cast("d")

    def _seq_word(self, index: int) -> int:
        if not 0 <= index < self.count:
            raise IndexError(f"slot {index}: not one of {self.count}")
        return index * SLOT_BYTES // WORD

    def written(self, index: int) -> int:
        """How many values were ever completely written to slot ``index`` (its latest ``number``)."""
        return self._u64[self._seq_word(index)] // 2  # 2k when k is complete, 2k − 1 while k is written

    def repair(self, index: int) -> None:
        """Make both copies of slot ``index`` hold its newest complete value: a new writer calls it
        first, as the writer before it may have died in the middle of a copy (the one readers are not
        told to use); readers go on reading meanwhile."""
        seq = self._seq_word(index)
        s = self._u64[seq]
        if s == 0:
            return
        good, torn = (seq + 1 + COPY_BYTES // WORD, seq + 1) if s & 1 else (seq + 1, seq + 1 + COPY_BYTES // WORD)
        self._bytes[torn * WORD:(torn + COPY_BYTES // WORD) * WORD] = self._bytes[good * WORD:(good + COPY_BYTES // WORD) * WORD]
        if s & 1:
            self._u64[seq] = s - 1  # even: readers use copy 0, now the same complete value

    def write(self, index: int, ints, floats, payload: bytes) -> int:
        """Publish a new value in slot ``index`` (one writer per slot); returns its number k.
        Raises ValueError for a payload longer than PAYLOAD_BYTES (nothing is written then)."""
        if len(payload) > PAYLOAD_BYTES:
            raise ValueError(f"payload: {len(payload)} bytes, more than the slot's {PAYLOAD_BYTES}")
        if len(ints) != N_INTS or len(floats) != N_FLOATS:
            raise ValueError(f"ints, floats: {N_INTS} and {N_FLOATS} values, got {len(ints)} and {len(floats)}")
        seq = self._seq_word(index)
        number = self._u64[seq] // 2 + 1
        self._u64[seq] = 2 * number - 1  # readers use copy 1 (the previous value) while copy 0 changes
        self._fill(seq + 1, number, ints, floats, payload)
        self._u64[seq] = 2 * number  # readers use copy 0 (this value) while copy 1 changes
        self._fill(seq + 1 + COPY_BYTES // WORD, number, ints, floats, payload)
        return number

    def _fill(self, word: int, number: int, ints, floats, payload: bytes) -> None:
        self._u64[word] = number
        self._u64[word + 2] = len(payload)
        for k, v in enumerate(ints):
            self._i64[word + 3 + k] = int(v)
        for k, v in enumerate(floats):
            self._f64[word + 3 + N_INTS + k] = float(v)
        start = (word + HEADER_WORDS) * WORD
        self._bytes[start:start + len(payload)] = payload
        self._u64[word + 1] = zlib.crc32(self._bytes[(word + 2) * WORD:start + len(payload)])

    def read(self, index: int, after: int = 0) -> SlotValue | None:
        """The newest complete value of slot ``index`` if its number is above ``after`` (the last one
        the caller took), else None; None too when the writer moved on under every attempt (the
        newest is taken by the next read)."""
        seq = self._seq_word(index)
        u64 = self._u64
        for _ in range(READ_ATTEMPTS):
            s1 = u64[seq]
            word = seq + 1 + (COPY_BYTES // WORD if s1 & 1 else 0)
            number = u64[word]
            if number <= after:
                if u64[seq] == s1:
                    return None  # nothing new (the common case: two words read)
                continue
            length = min(u64[word + 2], PAYLOAD_BYTES)
            start = (word + HEADER_WORDS) * WORD
            header = self._bytes[(word + 2) * WORD:start].tobytes()
            payload = self._bytes[start:start + length].tobytes()
            crc = u64[word + 1]
            if u64[seq] != s1 or zlib.crc32(payload, zlib.crc32(header)) != crc:
                continue  # the writer moved on while we copied: read again
            ints = tuple(memoryview(header).cast("q")[1:1 + N_INTS])
            floats = tuple(memoryview(header).cast("d")[1 + N_INTS:])
            return SlotValue(int(number), ints, floats, payload)
        return None
