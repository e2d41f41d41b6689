"""What recording costs the thread that records, with the writer process's shared-memory ring.

Run: ``python benchmarks/recorder_ring.py [--messages 20000] [--large 20]``. Against a real
:class:`~lagrange_dynamics.recording.writer_process.RecorderProcess` (its child writes a real
MCAP file in a temporary folder):

* the caller's time of one ``write`` of the node's own messages (a 12-joint JointState, its
  effort command), p50/p99/max over ``--messages`` writes, beside a ``deque.append`` (what the
  caller paid before the sender thread did the rest);
* a 6.5 MB message (a 20,000-point, 12-joint JointTrajectory with positions, velocities and
  accelerations) written ``--large`` times: the caller's time, and how late a second thread that
  sleeps 100 µs at a time gets the GIL back meanwhile (the cycle, had it been that thread). Once
  as the ring does it (os.pwrite, the GIL released), once with the copy forced under the GIL
  (``LARGE_PAYLOAD_BYTES`` raised), and once without any write (the machine's own lateness).

Nothing is asserted; figures are printed.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from lagrange_dynamics.recording import shm_ring
from lagrange_dynamics.recording.writer_process import RecorderProcess


def node_messages() -> dict[str, bytes]:
    """The node's messages as it records them (rclpy's serialisation)."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
    from rclpy.serialization import serialize_message
    from ros_harness import joint_state, make_trajectory
    from std_msgs.msg import Float64MultiArray
    names = [f"j{k}" for k in range(12)]
    zeros = np.zeros((20_000, 12))
    return {"joint_state": serialize_message(joint_state(names, [0.1] * 12, [0.2] * 12)),
            "command": serialize_message(Float64MultiArray(data=[0.5] * 12)),
            "trajectory": serialize_message(make_trajectory(names, np.arange(1, 20_001) * 0.001, zeros, zeros, zeros))}


def percentiles(values_ns: list[int]) -> str:
    a = np.asarray(values_ns) / 1e3
    return f"p50 {np.percentile(a, 50):.1f} µs, p99 {np.percentile(a, 99):.1f} µs, max {a.max():.0f} µs"


def small_writes(recorder: RecorderProcess, messages: dict[str, bytes], count: int) -> None:
    for name in ("joint_state", "command"):
        data = messages[name]
        times = []
        for k in range(count):
            started = time.perf_counter_ns()
            recorder.write("/small", data, k)
            times.append(time.perf_counter_ns() - started)
            if k % 500 == 499:
                time.sleep(0.005)  # let the child keep up, as at 1 kHz
        queue: collections.deque = collections.deque()
        appends = []
        for k in range(count):
            started = time.perf_counter_ns()
            queue.append(("/small", data, k, k))
            appends.append(time.perf_counter_ns() - started)
        print(f"| write, {name} ({len(data)} B) | {percentiles(times)} | deque.append {percentiles(appends)} |")


def ticker_lateness(work, repeats: int, settle=lambda: time.sleep(0.05)) -> tuple[list[int], list[float]]:
    """Run ``work()`` ``repeats`` times (``settle()`` before each) while a thread sleeps 100 µs at a
    time; return the ticker's lateness [ns] during the work windows and the work's durations [ms]."""
    windows: list[tuple[int, int]] = []
    wakes: list[tuple[int, int]] = []
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            before = time.perf_counter_ns()
            time.sleep(0.0001)
            wakes.append((before, time.perf_counter_ns() - before - 100_000))

    ticker = threading.Thread(target=tick)
    ticker.start()
    durations = []
    for _ in range(repeats):
        settle()
        started = time.perf_counter_ns()
        work()
        ended = time.perf_counter_ns()
        windows.append((started, ended))
        durations.append((ended - started) / 1e6)
    time.sleep(0.05)
    stop.set()
    ticker.join()
    late = [lateness for at, lateness in wakes if any(a - 200_000 <= at <= b for a, b in windows)]
    return late, durations


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=20_000)
    parser.add_argument("--large", type=int, default=20)
    args = parser.parse_args()
    messages = node_messages()
    load = os.getloadavg()
    print(f"# recorder ring — Python {platform.python_version()}, {os.cpu_count()} cores, "
          f"load average {load[0]:.1f} at start")
    with tempfile.TemporaryDirectory() as folder:
        recorder = RecorderProcess(Path(folder) / "ring.mcap", ring_bytes=32 * 1024 * 1024)
        try:
            recorder.add_topic("/small", "std_msgs/msg/Float64MultiArray", "")
            recorder.add_topic("/large", "trajectory_msgs/msg/JointTrajectory", "")
            print("| what | the caller's time | for comparison |")
            print("|---|---|---|")
            small_writes(recorder, messages, args.messages)
            large = messages["trajectory"]
            results = {}
            results["none (a 2 ms sleep instead)"] = ticker_lateness(lambda: time.sleep(0.002), args.large)

            def write_large() -> None:
                assert recorder.write("/large", large, 1), "the ring refused the large message"

            def child_took_it() -> None:  # outside the measured window: the next one starts on an empty ring
                deadline = time.monotonic() + 10
                while recorder.backlog and time.monotonic() < deadline:
                    time.sleep(0.005)
                    recorder.poll()
                time.sleep(0.05)
            results["ring (os.pwrite, GIL released)"] = ticker_lateness(write_large, args.large, child_took_it)
            saved = shm_ring.LARGE_PAYLOAD_BYTES
            shm_ring.LARGE_PAYLOAD_BYTES = 1 << 40
            try:
                results["copy under the GIL (for comparison)"] = ticker_lateness(write_large, args.large, child_took_it)
            finally:
                shm_ring.LARGE_PAYLOAD_BYTES = saved
            for name, (late, durations) in results.items():
                late_us = np.asarray(late) / 1e3
                print(f"| {len(large) / 1e6:.1f} MB message: {name} | write: median "
                      f"{np.median(durations):.1f} ms | a 100 µs sleeper's lateness: p50 {np.percentile(late_us, 50):.0f} µs, "
                      f"p99 {np.percentile(late_us, 99):.0f} µs, max {late_us.max():.0f} µs |")
        finally:
            recorder.close()
        recorder.poll()
        print(f"\nwritten by the child: {recorder.stats.written}, dropped {recorder.stats.dropped}, "
              f"error {recorder.error}; load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
