"""How much a long trajectory delays the node's commands (issue 9 rule 4), against the machine's floor.

Run: ``python benchmarks/trajectory_stall.py [--runs 5] [--points 20000] [--priority 0]``. Each run
starts ``lagrange_feedforward_node`` (recording, to read arrival and command times from its own
log), streams 1 kHz states from one process and sends a pre-serialised trajectory from another
(test/stall_probe.py). Interleaved with it, a reference run sends the same trajectory to a
bystander subscriber in this process instead of the node: the same load on the machine, without
the node receiving it. Prints, per run, the largest gap between states sent, states arrived and
commands, and the median and worst of (command gap − state gap) for both. Target: ≤ +2 ms.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from ros_harness import Peer  # noqa: E402
from stall_probe import gaps, stall_run  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from lagrange_dynamics import default_model_path, load_device  # noqa: E402


def one_run(folder: Path, k: int, names: list[str], q: np.ndarray, points: int, priority: int, floor: bool) -> dict:
    record = folder / f"{'floor' if floor else 'node'}_{k}.mcap"
    node = subprocess.Popen([str(Path(sys.executable).parent / "lagrange_feedforward_node"), "--ros-args",
                             "-p", "state_timeout:=0.5", "-p", f"record_path:={record}",
                             "-p", f"thread_priority:={priority}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = Context()
    rclpy.init(context=context)
    peer = Peer(context)
    try:
        peer.wait_connected(timeout=30)
        peer.first_answer(names, q)
        topic = "/feedforward/joint_trajectory"
        if floor:
            topic = "/bystander/joint_trajectory"
            peer.node.create_subscription(JointTrajectory, topic, lambda raw: None, 10, raw=True)
        run = stall_run(peer, record, names, q, topic=topic, points=points)
    finally:
        node.terminate()
        node.wait(timeout=30)
        peer.destroy()
        rclpy.try_shutdown(context=context)
    return gaps(run)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--priority", type=int, default=0, help="the node's thread_priority (SCHED_FIFO)")
    args = parser.parse_args()
    device = load_device(default_model_path())
    names = list(device.joint_names)
    q = np.where(np.arange(12) % 6 == 2, 0.1, 0.3)
    folder = Path(tempfile.mkdtemp(prefix="lagrange_stall_"))
    results = {"node": [], "floor": []}
    for k in range(args.runs):
        for kind in ("node", "floor"):
            results[kind].append(one_run(folder, k, names, q, args.points, args.priority, kind == "floor"))
    print(f"# trajectory stall — Python {platform.python_version()}, {os.cpu_count()} cores, {args.points} points, "
          f"1 kHz states, {args.runs} runs each{f', node SCHED_FIFO {args.priority}' if args.priority else ''}")
    print("| run | trajectory to | states sent gap ms | arrived gap ms | command gap ms | excess ms | commands / states |")
    print("|---|---|---|---|---|---|---|")
    for k in range(args.runs):
        for kind in ("node", "floor"):
            g = results[kind][k]
            print(f"| {k + 1} | {kind if kind == 'node' else 'bystander'} | {g['state_gap']:.1f} | {g['arrival_gap']:.1f} "
                  f"| {g['command_gap']:.1f} | {g['command_gap'] - g['state_gap']:+.1f} | {g['commands']} / {g['sent']} |")
    for kind, label in (("node", "to the node"), ("floor", "to a bystander (floor)")):
        excess = [g["command_gap"] - g["state_gap"] for g in results[kind]]
        print(f"trajectory {label}: command gap − state gap median {np.median(excess):+.1f} ms, worst "
              f"{max(excess):+.1f} ms (target ≤ +2 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
