"""The recorder's shared-memory ring (recording/shm_ring.py) and the writer process that drains it:
every frame handed over comes out once, in order, byte for byte; a full ring refuses (counted),
never waits; a reader in another process never sees a torn frame; a parent killed with SIGKILL
still leaves a finished file with everything it wrote, and no traceback."""

import inspect
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader

from lagrange_dynamics.recording.shm_ring import (FRAME_ALIGN, LARGE_PAYLOAD_BYTES, RingReader, RingWriter,
                                                  create_ring_memory, frame_bytes)


def pattern(sequence: int, length: int) -> bytes:
    """A payload that says which frame it is in every byte run (a torn or misplaced one cannot match)."""
    unit = sequence.to_bytes(4, "little") + bytes([sequence % 251, 0xA5, 0x5A, (sequence * 7) % 256])
    return (unit * (length // 8 + 1))[:length]


def ring_pair(ring_bytes: int) -> tuple[RingWriter, RingReader]:
    fd = create_ring_memory(ring_bytes)
    return RingWriter(fd), RingReader(os.dup(fd))


@settings(max_examples=60, deadline=None)
@given(ring_kib=st.sampled_from([1, 4, 96, 300]),
       steps=st.lists(st.one_of(st.tuples(st.just("put"), st.integers(0, 2000)),
                                st.tuples(st.just("put"), st.integers(LARGE_PAYLOAD_BYTES - 8, LARGE_PAYLOAD_BYTES + 90_000)),
                                st.tuples(st.just("take"), st.integers(1, 50))), max_size=120))
def test_every_frame_the_ring_took_comes_out_once_in_order_and_a_full_ring_refuses(ring_kib, steps):
    """Random puts (small, and large ones that take os.pwrite, wrapping around the end) and takes:
    what put accepted comes out in order and equal; it refused exactly what did not fit in the free space."""
    writer, reader = ring_pair(ring_kib * 1024)
    accepted, out, used, refused = [], [], 0, 0
    try:
        for action, n in steps:
            if action == "put":
                k = len(accepted) + refused
                fits = frame_bytes(n) <= writer.ring_bytes - used
                assert writer.put(2, k % 65536, k, -k, pattern(k, n)) == fits
                if fits:
                    accepted.append((k, n))
                    used += frame_bytes(n)
                else:
                    refused += 1
            else:
                for frame in reader.take(limit=n):
                    out.append(frame)
                    used -= frame_bytes(len(frame[4]))
        out += reader.take(limit=10_000)
        assert writer.refused == refused and writer.waiting == 0
        assert [(kind, index, log, pub, payload) for kind, index, log, pub, payload in out] == \
               [(2, k % 65536, k, -k, pattern(k, n)) for k, n in accepted]
    finally:
        writer.close()
        reader.close()


def test_a_full_ring_refuses_at_once_and_takes_again_once_read():
    writer, reader = ring_pair(64 * FRAME_ALIGN)
    try:
        frame = pattern(1, 3 * FRAME_ALIGN - 32)  # 3 slots a frame
        fitted = 0
        while writer.put(2, 0, fitted, fitted, frame):
            fitted += 1
        assert fitted == 64 // 3 and writer.refused == 1
        started = time.perf_counter()
        for _ in range(1000):
            assert not writer.put(2, 0, 0, 0, frame)
        assert writer.refused == 1001
        print(f"a refused put: {(time.perf_counter() - started) * 1e3:.2f} µs each")
        assert len(reader.take()) == fitted and writer.waiting == 0
        assert writer.put(2, 0, 0, 0, frame)
        assert not writer.put(2, 0, 0, 0, bytes(64 * FRAME_ALIGN))  # larger than the whole ring: never fits
    finally:
        writer.close()
        reader.close()


def test_a_frame_whose_copy_failed_is_skipped_and_an_unfinished_one_stops_the_reader():
    writer, reader = ring_pair(4096)
    try:
        assert writer.put(2, 0, 1, 1, b"first") and writer.put(2, 0, 2, 2, bytes(3000))
        assert [f[2] for f in reader.take()] == [1, 2]  # the next frame wraps around the end
        with pytest.raises(TypeError):
            writer.put(2, 0, 0, 0, object())  # not a buffer: the caller's error, before anything is reserved
        original = writer._copy
        writer._copy = lambda position, view: (_ for _ in ()).throw(OSError("copy failed"))  # say ENOMEM
        assert not writer.put(2, 0, 3, 3, bytes(2000))
        writer._copy = original
        assert writer.put(2, 0, 4, 4, b"after")
        assert [f[2] for f in reader.take()] == [4] and reader.skipped == 1
        assert writer.refused == 1
        # a writer killed between reservation and commit: the reader waits at that frame for ever
        with writer._lock:
            writer._reserved += frame_bytes(10)
            writer.frames += 1
        assert writer.put(2, 0, 5, 5, b"behind it")
        assert reader.take() == []
    finally:
        writer.close()
        reader.close()


READER_SCRIPT = inspect.getsource(pattern) + textwrap.dedent("""
    import sys, time
    from lagrange_dynamics.recording.shm_ring import RingReader
    reader, expected, count, bad = RingReader(int(sys.argv[1])), int(sys.argv[2]), 0, 0
    deadline = time.monotonic() + 120
    while count < expected and time.monotonic() < deadline:
        frames = reader.take()
        for kind, index, log, pub, payload in frames:
            if log != count or payload != pattern(count, pub):
                bad += 1
            count += 1
        if not frames:
            time.sleep(0.0002)
    print(count, bad)
""")


def test_a_reader_in_another_process_never_sees_a_torn_or_misplaced_frame():
    """The parent writes frames of many sizes (small, and large through os.pwrite) into a small ring
    as fast as it can while a child process reads and checks every byte of each: all arrive, none torn."""
    fd = create_ring_memory(256 * 1024)
    writer = RingWriter(fd)
    total = 20_000
    child = subprocess.Popen([sys.executable, "-c", READER_SCRIPT, str(fd), str(total)], pass_fds=(fd,),
                             stdout=subprocess.PIPE, text=True)
    try:
        sizes = [(k * 7919) % 3000 if k % 97 else LARGE_PAYLOAD_BYTES + (k % 5) * 10_000 for k in range(total)]
        refusals = 0
        for k, n in enumerate(sizes):
            while not writer.put(2, 0, k, n, pattern(k, n)):  # this test waits; the recorder never does
                refusals += 1
        out, _ = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            child.kill()
        writer.close()
    count, bad = map(int, out.split())
    print(f"{total} frames read by another process while written, {refusals} refusals (the ring was full)")
    assert (count, bad) == (total, 0)
    assert refusals > 0  # the reader really did lag behind the writer, so frames were read while written


# --- the writer process -----------------------------------------------------------------------------
def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as stream:
        return [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)]


def test_the_writer_process_writes_a_long_trajectory_and_reports_through_shared_memory(tmp_path):
    """A 6.5 MB message among small ones, in order; poll() brings the child's counts; the ring's
    refusals are the recorder's drops."""
    from lagrange_dynamics.recording.writer_process import RecorderProcess
    recorder = RecorderProcess(tmp_path / "long.mcap", ring_bytes=8 * 1024 * 1024)
    try:
        recorder.add_topic("/a", "std_msgs/msg/Float64MultiArray", "")
        long = pattern(7, 6_500_000)
        small = [pattern(k, 200) for k in range(300)]
        for k, data in enumerate(small[:150]):
            assert recorder.write("/a", data, k)
        assert recorder.write("/a", long, 150)
        for k, data in enumerate(small[150:], 151):
            assert recorder.write("/a", data, k)
        assert not recorder.write("/a", bytes(8 * 1024 * 1024), 999)  # larger than the ring
        assert recorder.stats.dropped == 1
        deadline = time.monotonic() + 30
        while recorder.stats.written < 301 and time.monotonic() < deadline:
            time.sleep(0.05)
            recorder.poll()
        assert recorder.stats.written == 301 and recorder.backlog == 0  # reported while running
    finally:
        recorder.close()
    assert recorder.error is None and recorder.stats.dropped == 1
    got = [data for _, _, data in _messages(recorder.paths[0])]
    assert got == small[:150] + [long] + small[150:]


PARENT_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from lagrange_dynamics.recording.writer_process import RecorderProcess
    recorder = RecorderProcess(sys.argv[1])
    recorder.add_topic("/a", "std_msgs/msg/Float64MultiArray", "")
    for k in range(int(sys.argv[2])):
        assert recorder.write("/a", k.to_bytes(8, "little") * 40, k)
    print(recorder._child.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # no close(): killed with everything in the ring
""")


def test_a_parent_killed_with_sigkill_leaves_a_finished_file_with_all_it_wrote_and_no_traceback(tmp_path):
    path = tmp_path / "orphan.mcap"
    total = 5000
    parent = subprocess.run([sys.executable, "-c", PARENT_SCRIPT, str(path), str(total)], capture_output=True,
                            text=True, timeout=120)  # returns when the writer, which shares the pipes, is gone too
    assert parent.returncode == -signal.SIGKILL, parent.stderr
    assert "Traceback" not in parent.stderr and "BrokenPipe" not in parent.stderr, parent.stderr
    got = _messages(path)  # a finished file: the reader needs its summary
    assert [log for _, log, _ in got] == list(range(total))
    assert [data for _, _, data in got] == [k.to_bytes(8, "little") * 40 for k in range(total)]
