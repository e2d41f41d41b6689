"""The frame stream between a child of ours and its parent (lagrange_dynamics.frame_pipe), on real
pipes: every frame written is read back as written, and everything else — garbage, another version,
an unknown kind, an oversize frame, a stream cut anywhere, a failed read, silence — is a FrameError
that names it, never a frame."""

import os
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lagrange_dynamics.frame_pipe import FRAME_HEADER, MAGIC, FrameError, FrameReader, FrameWriter, Kind

INT64 = st.integers(-2**63, 2**63 - 1)
FRAMES = st.lists(st.one_of(
    st.tuples(st.just(Kind.MESSAGE), st.binary(max_size=300), st.tuples(INT64, INT64, INT64, INT64)),
    st.tuples(st.sampled_from([Kind.HEARTBEAT, Kind.REFUSED, Kind.LIMIT]), st.integers(0, 2**40),
              st.tuples(INT64, INT64, INT64, INT64))), max_size=12)


def encoded(frames) -> bytes:
    """The bytes FrameWriter puts on the pipe for ``frames``."""
    read_end, write_end = os.pipe()
    chunks = []

    def drain():
        while chunk := os.read(read_end, 1 << 16):
            chunks.append(chunk)
    drainer = threading.Thread(target=drain)
    drainer.start()
    writer = FrameWriter(write_end)
    for kind, body, values in frames:
        if kind is Kind.MESSAGE:
            writer.write(kind, body, values=values)
        else:
            writer.write(kind, length=body, values=values)
    os.close(write_end)
    drainer.join()
    os.close(read_end)
    return b"".join(chunks)


def read_all(data: bytes, max_payload: int = 1 << 20, deadline_s: float = 5.0):
    """Frames read from a pipe holding ``data`` then closed; (frames, the FrameError that ended them)."""
    read_end, write_end = os.pipe()
    feeder = threading.Thread(target=lambda: (os.write(write_end, data) if data else None, os.close(write_end)))
    feeder.start()
    reader, frames = FrameReader(read_end, max_payload), []
    try:
        while True:
            frames.append(reader.read(deadline_s))
    except FrameError as exc:
        return frames, str(exc)
    finally:
        feeder.join()
        os.close(read_end)


def as_written(frame):
    if frame.kind is Kind.MESSAGE:
        return frame.kind, frame.payload.tobytes(), frame.values
    return frame.kind, frame.length, frame.values


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(FRAMES)
def test_every_frame_written_is_read_as_written_and_the_end_is_said(frames):
    got, error = read_all(encoded(frames))
    assert [as_written(f) for f in got] == [(k, b, v) for k, b, v in frames]
    assert error == "end of its frame stream"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(FRAMES.filter(bool), st.data())
def test_a_stream_cut_anywhere_gives_the_whole_frames_before_the_cut_then_says_where(frames, data):
    stream = encoded(frames)
    cut = data.draw(st.integers(0, len(stream) - 1))
    got, error = read_all(stream[:cut])
    whole = encoded(frames[:len(got)])
    assert len(whole) <= cut and [as_written(f) for f in got] == [(k, b, v) for k, b, v in frames[:len(got)]]
    if cut == len(whole):
        assert error == "end of its frame stream"
    else:
        assert error.startswith("end of its frame stream inside ") and "short read" in error


@settings(max_examples=150, deadline=None)
@given(st.binary(min_size=1, max_size=200).filter(lambda b: not b.startswith(MAGIC[:3])), FRAMES)
def test_garbage_is_never_read_as_a_frame(garbage, frames):
    """What Fast DDS printed on stdout, or any other bytes not starting with the magic word:
    detected at the first header, whatever follows."""
    got, error = read_all(garbage + encoded(frames))
    assert got == [] and (error.startswith("bad frame magic") or error.startswith("end of its frame stream inside"))


def test_the_fast_dds_message_that_deafened_the_intake_is_named():
    got, error = read_all(b"\x1b[37;1m2026-12-22 02:04:27.130 [XMLPARSER Error] realpath failed" + encoded(
        [(Kind.MESSAGE, b"trajectory", (1, 2, 3, 4))]))
    assert got == [] and error.startswith("bad frame magic b'\\x1b[37;1m2026-12-2'")


def test_another_version_an_unknown_kind_and_an_oversize_frame_are_protocol_errors():
    header = lambda magic, kind, length: FRAME_HEADER.pack(magic, kind, length, 0, 0, 0, 0)  # noqa: E731
    assert read_all(header(b"LDF\x02", 0, 0))[1] == "frame protocol version 2, expected 1"
    assert read_all(header(MAGIC, 9, 0))[1] == "unknown frame kind 9: its frame stream is corrupt"
    assert read_all(header(MAGIC, 0, 101) + bytes(101), max_payload=100)[1] == \
        "frame of 101 bytes, more than the 100 bytes allowed"
    assert read_all(header(MAGIC, 0, -1))[1] == "frame of -1 bytes, more than the 1048576 bytes allowed"
    got, error = read_all(header(MAGIC, 0, 100) + bytes(100), max_payload=100)  # the bound itself is allowed
    assert len(got) == 1 and got[0].length == 100 and error == "end of its frame stream"


def test_silence_and_a_stall_inside_a_frame_are_named_after_the_deadline():
    read_end, write_end = os.pipe()
    try:
        reader = FrameReader(read_end, 1000)
        started = time.monotonic()
        with pytest.raises(FrameError, match=r"^nothing received for 0.2 s: the child is hung$"):
            reader.read(0.2)
        assert 0.19 <= time.monotonic() - started < 2.0
        os.write(write_end, FRAME_HEADER.pack(MAGIC, 0, 10, 0, 0, 0, 0) + b"abc")
        with pytest.raises(FrameError, match=r"^nothing received for 0.2 s inside a frame of 10 bytes \(3 of 10 bytes\)"):
            reader.read(0.2)
    finally:
        os.close(read_end)
        os.close(write_end)


def test_a_failed_read_is_named():
    read_end, write_end = os.pipe()
    reader = FrameReader(read_end, 1000)
    os.write(write_end, b"x")
    os.close(read_end)
    os.close(write_end)
    with pytest.raises(FrameError, match=r"^reading its frames failed: \[Errno 9\] Bad file descriptor"):
        reader.read(1.0)


def test_a_large_message_crosses_a_small_pipe_whole():
    payload = np.random.default_rng(3).integers(0, 256, 3 << 20, dtype=np.uint8)
    got, error = read_all(encoded([(Kind.MESSAGE, payload.tobytes(), (5, 6, 7, 8))]), max_payload=3 << 20)
    assert len(got) == 1 and np.array_equal(got[0].payload, payload) and got[0].values == (5, 6, 7, 8)
    assert struct.calcsize("<4sI5q") == FRAME_HEADER.size == 48
