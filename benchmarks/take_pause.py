"""How long taking one large serialised message holds up the other threads of the process (the GIL).

Run: ``python benchmarks/take_pause.py [--rounds 4] [--messages 5] [--points 20000]``. A helper
process publishes pre-serialised JointTrajectories of ``--points`` points × 12 joints with
positions, velocities and accelerations (6.2 MB for 20,000). In this process a ticker thread sleeps 0.2 ms at a time and notes when it ran; the
longest pause it sees around each message's arrival is how long the take blocked the process.
Two ways of taking, in interleaved rounds, on the same messages:

- ``rclpy``: a ``raw`` subscription spun by an rclpy executor on its own thread, heap kept
  resident (ros/realtime.py ``reserve_heap``);
- ``child``: :mod:`lagrange_dynamics.ros.intake_process`, as the node takes trajectories: a child
  process takes them and this process reads them from a pipe with the GIL released.

And a quiet reference: the longest pause in windows with no message. Prints per round and the
median over rounds. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_harness import RELIABLE  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from lagrange_dynamics.realtime import reserve_heap  # noqa: E402
from lagrange_dynamics.ros.intake_process import IntakeProcess  # noqa: E402
from lagrange_dynamics.codecs.trajectory_cdr import trajectory_bytes  # noqa: E402

PUBLISHER = """
import sys, time
import numpy as np
from rclpy.serialization import serialize_message
sys.path.insert(0, sys.argv[1])
from ros_harness import make_trajectory, matched_publisher
from trajectory_msgs.msg import JointTrajectory
count, joints, total = int(sys.argv[2]), 12, int(sys.argv[3])
zeros = np.zeros((count, joints))
data = serialize_message(make_trajectory([f"j{k}" for k in range(joints)], np.arange(1, count + 1) * 1e-3,
                                         zeros, zeros, zeros))
print(len(data), flush=True)
node, pub = matched_publisher("take_pause_publisher", JointTrajectory, "/take_pause")
for line in sys.stdin:  # one message per line asked for
    pub.publish(data)
    print(time.time_ns(), flush=True)
"""


class Ticker:
    """A thread that wakes every 0.2 ms and notes when (time.time_ns)."""

    def __init__(self) -> None:
        self.ticks: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            time.sleep(0.0002)
            self.ticks.append(time.time_ns())

    def longest_pause_ms(self, start_ns: int, end_ns: int) -> float:
        t = np.asarray(self.ticks, dtype=np.int64)
        t = t[(t >= start_ns) & (t <= end_ns)]
        return float(np.diff(t).max() * 1e-6) if t.size > 1 else float("nan")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def one_round(node, publisher: subprocess.Popen, ticker: Ticker, kind: str, messages: int) -> dict:
    arrived: list[int] = []
    on_message = lambda raw, *info: arrived.append(time.time_ns())  # noqa: E731
    stop = threading.Event()
    if kind == "rclpy":
        sub = node.create_subscription(JointTrajectory, "/take_pause", on_message, RELIABLE, raw=True)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        thread = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
        thread.start()
        while sub.get_publisher_count() == 0:
            time.sleep(0.05)
    else:
        take = IntakeProcess("take_pause_child", "/", "trajectory_msgs/msg/JointTrajectory", "/take_pause",
                             {"history": 1, "depth": RELIABLE.depth, "reliability": 1, "durability": 2},
                             on_message, node.get_logger())
        while node.count_subscribers("/take_pause") < 1:  # the child's subscription on the graph
            time.sleep(0.05)
        time.sleep(1.0)  # and matched by the helper's publisher
    time.sleep(0.5)
    pauses, quiet = [], []
    for _ in range(messages):
        before = time.time_ns()
        time.sleep(0.2)
        quiet.append(ticker.longest_pause_ms(before, time.time_ns()))
        count = len(arrived)
        publisher.stdin.write("\n")
        publisher.stdin.flush()
        sent = int(publisher.stdout.readline())
        deadline = time.monotonic() + 5
        while len(arrived) == count and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
        pauses.append(ticker.longest_pause_ms(sent, arrived[-1] + 20_000_000) if len(arrived) > count else float("nan"))
    stop.set()
    if kind == "rclpy":
        thread.join()
        executor.shutdown()
        node.destroy_subscription(sub)
    else:
        take.close()
    return {"pause": float(np.nanmax(pauses)), "median": float(np.nanmedian(pauses)), "quiet": float(max(quiet))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--messages", type=int, default=5, help="messages per round")
    parser.add_argument("--points", type=int, default=20_000)
    args = parser.parse_args()
    sys.setswitchinterval(0.0005)  # as the node sets it
    rclpy.init()
    node = rclpy.create_node("take_pause")
    refused = reserve_heap(2 * trajectory_bytes(args.points, 12))
    publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(Path(__file__).resolve().parent.parent / "test"),
                                  str(args.points), "0"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    size = int(publisher.stdout.readline())
    ticker = Ticker()
    rows = []
    try:
        for k in range(args.rounds):
            for kind in ("rclpy", "child"):
                rows.append((k + 1, kind, one_round(node, publisher, ticker, kind, args.messages)))
    finally:
        publisher.stdin.close()
        publisher.wait(timeout=10)
        ticker.stop()
    print(f"# take pause — Python {platform.python_version()}, {os.cpu_count()} cores, {args.points}-point "
          f"trajectories ({size / 1e6:.1f} MB), {args.messages} per round"
          f"{'' if refused is None else f', heap reserve refused: {refused}'}")
    print("| round | take | longest pause ms | median pause ms | quiet ms |")
    print("|---|---|---|---|---|")
    for k, kind, r in rows:
        print(f"| {k} | {kind} | {r['pause']:.2f} | {r['median']:.2f} | {r['quiet']:.2f} |")
    for kind in ("rclpy", "child"):
        mine = [r for _, kk, r in rows if kk == kind]
        print(f"{kind}: longest pause per message, median over rounds {np.median([r['median'] for r in mine]):.2f} ms, "
              f"worst {max(r['pause'] for r in mine):.2f} ms; quiet windows worst {max(r['quiet'] for r in mine):.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
