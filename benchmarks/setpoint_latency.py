"""Setpoint latency: publish → active in the cycle → first command using it (issue 17 point 1).

Run: ``python benchmarks/setpoint_latency.py [--runs 3] [--seconds 3] [--state-hz 500] [--setpoint-hz 100]``.
Each run starts ``lagrange_feedforward_node`` (``state_source: measured``, recording), and a helper
streams states and setpoints (test/setpoint_stream.py). From the node's own recording: per
trajectory, publish (its DDS source timestamp) → active (its log time, under the cycle's lock), and
publish → the first command computed with it, in cycles of the state period; setpoints never used
by a command (superseded before the next cycle). Beside it, in this process, a plain rclpy
subscription on the same topic gives the floor: publish → delivered to Python, the DDS and
executor part that no intake can beat. Target (idle machine): first command median ≤ 1 cycle,
max ≤ 3 cycles; none unused. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from ros_harness import RELIABLE, Peer  # noqa: E402
from setpoint_stream import setpoint_latency, stream  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from lagrange_dynamics import default_model_path, load_device  # noqa: E402


def one_run(folder: Path, k: int, names: list[str], args) -> dict:
    record = folder / f"run_{k}.mcap"
    node = subprocess.Popen([str(Path(sys.executable).parent / "lagrange_feedforward_node"), "--ros-args",
                             "-p", "state_source:=measured", "-p", "setpoint_timeout:=0.5", "-p", "state_timeout:=0.5",
                             "-p", f"record_path:={record}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = Context()
    rclpy.init(context=context)
    peer = Peer(context)
    floor_ms: list[float] = []

    def delivered(raw, info) -> None:
        floor_ms.append((info["received_timestamp"] - info["source_timestamp"]) * 1e-6)

    peer.node.create_subscription(JointTrajectory, "/feedforward/joint_trajectory", delivered, RELIABLE, raw=True)
    stop = threading.Event()
    try:
        peer.wait_connected(timeout=30)
        peer.first_answer(names, np.zeros(len(names)))
        spinner = threading.Thread(target=lambda: [peer.executor.spin_once(0.05) for _ in iter(stop.is_set, True)])
        spinner.start()
        sent = stream(names, args.state_hz, args.setpoint_hz, args.seconds)
        stop.set()
        spinner.join()
    finally:
        node.terminate()
        node.wait(timeout=30)
        peer.destroy()
        rclpy.try_shutdown(context=context)
    result = setpoint_latency(record, 1.0 / args.state_hz)
    result["sent"] = sent["setpoints"]
    result["floor_ms"] = {"median": float(np.median(floor_ms)), "max": float(np.max(floor_ms))}
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--state-hz", type=float, default=500.0)
    parser.add_argument("--setpoint-hz", type=float, default=100.0)
    args = parser.parse_args()
    names = list(load_device(default_model_path()).joint_names)
    folder = Path(tempfile.mkdtemp(prefix="lagrange_setpoint_latency_"))
    cycle_ms = 1e3 / args.state_hz
    print(f"# setpoint latency — Python {platform.python_version()}, {os.cpu_count()} cores, states {args.state_hz:g} Hz "
          f"(cycle {cycle_ms:g} ms), setpoints {args.setpoint_hz:g} Hz, {args.seconds:g} s, {args.runs} runs")
    print("| run | setpoints sent / recorded | unused | publish → active ms (median, max) | floor: publish → "
          "Python ms (median, max) | publish → first command, cycles (median, max) |")
    print("|---|---|---|---|---|---|")
    medians, worst = [], []
    for k in range(args.runs):
        r = one_run(folder, k, names, args)
        a, f, c = r["active_ms"], r["floor_ms"], r["first_command_cycles"]
        medians.append(c["median"])
        worst.append(c["max"])
        print(f"| {k + 1} | {r['sent']} / {r['trajectories']} | {r['unused']} | {a['median']:.2f}, {a['max']:.2f} | "
              f"{f['median']:.2f}, {f['max']:.2f} | {c['median']:.2f}, {c['max']:.2f} |", flush=True)
    print(f"\nfirst command: median of medians {np.median(medians):.2f} cycles, worst {max(worst):.2f} cycles "
          "(target: median ≤ 1, max ≤ 3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
