"""Does a reliable publish that Fast DDS blocks hold up the other threads of the process (the GIL)?

Run: ``python benchmarks/publish_block.py [--seconds 5] [--joints 12]``. A helper process
subscribes to the topic, reliable, and is then stopped (SIGSTOP): it takes nothing and
acknowledges nothing. This process publishes Float64MultiArray commands of ``--joints`` values
as fast as it can, while a ticker thread sleeps 1 ms at a time and notes when it ran. Two histories:

- ``keep_last``: keep-last 10, the node's ``COMMAND_QOS`` (its effort commands and ``~/torques``);
- ``keep_all``: keep-all, which Fast DDS blocks once its history is full (up to its
  ``max_blocking_time``, then the publish fails).

Prints per history the publishes made, the longest publish, each failed publish with its
duration, and the ticker's longest gap around the longest publish (or a failed one): a gap as
long as the publish means that rclpy held the GIL while rcl waited. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import threading
import time

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

TOPIC = "/publish_block_probe"
HISTORIES = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}


def qos(history: str) -> QoSProfile:
    return QoSProfile(depth=10, history=HISTORIES[history], reliability=ReliabilityPolicy.RELIABLE)


def reader_main(history: str) -> None:
    """The helper: subscribe, say ready, spin until stopped."""
    rclpy.init()
    node = rclpy.create_node("publish_block_reader")
    node.create_subscription(Float64MultiArray, TOPIC, lambda msg: None, qos(history))
    print("ready", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


class Ticker:
    """A thread that wants the GIL every 1 ms; ``gap(t0, t1)``: its longest gap ending in [t0, t1]."""

    def __init__(self) -> None:
        self.ticks: list[tuple[float, float]] = []  # (gap, end) in perf_counter seconds
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = time.perf_counter()
        while not self._stop.is_set():
            time.sleep(0.001)
            now = time.perf_counter()
            self.ticks.append((now - last, now))
            last = now

    def gap(self, start: float, end: float) -> float:
        return max((g for g, t in self.ticks if start < t <= end), default=0.0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def probe(node, history: str, seconds: float, joints: int, max_failures: int = 3) -> str:
    pub = node.create_publisher(Float64MultiArray, TOPIC, qos(history))
    reader = subprocess.Popen([sys.executable, __file__, "--reader", history], stdout=subprocess.PIPE, text=True)
    try:
        reader.stdout.readline()
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)  # the reader has matched us too
        os.kill(reader.pid, signal.SIGSTOP)
        ticker = Ticker()
        msg = Float64MultiArray(data=[0.1] * joints)
        made, longest, failures = 0, (0.0, 0.0), []
        began = time.perf_counter()
        end = began + seconds
        while time.perf_counter() < end and len(failures) < max_failures:
            started = time.perf_counter()
            try:
                pub.publish(msg)
            except Exception as exc:  # noqa: BLE001 - rclpy's RCLError once the wait runs out
                took = time.perf_counter() - started
                failures.append((took, started, type(exc).__name__))
                continue
            took = time.perf_counter() - started
            made += 1
            if took > longest[0]:
                longest = (took, started)
        elapsed = time.perf_counter() - began
        time.sleep(0.005)
        ticker.stop()
    finally:
        os.kill(reader.pid, signal.SIGCONT)
        reader.send_signal(signal.SIGINT)
        reader.wait(timeout=10)
        node.destroy_publisher(pub)
    took, started = longest
    line = (f"{history:9s}: {made} publishes in {elapsed:.2f} s, longest {took * 1e3:.1f} ms, ticker's longest gap "
            f"around it {ticker.gap(started, started + took + 0.002) * 1e3:.1f} ms")
    for took, started, kind in failures:
        line += (f"\n           failed after {took * 1e3:.1f} ms ({kind}), ticker's longest gap around it "
                 f"{ticker.gap(started, started + took + 0.002) * 1e3:.1f} ms")
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--joints", type=int, default=12)
    parser.add_argument("--reader", choices=sorted(HISTORIES), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.reader:
        reader_main(args.reader)
        return
    print(f"publish_block: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"rmw {os.environ.get('RMW_IMPLEMENTATION', 'default (Fast DDS)')}, reader stopped with SIGSTOP")
    rclpy.init()
    node = rclpy.create_node("publish_block_writer")
    try:
        for history in HISTORIES:
            print(probe(node, history, args.seconds, args.joints), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
