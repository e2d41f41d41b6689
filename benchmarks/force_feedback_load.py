"""A force-feedback master at 1 kHz under load: the node's latency with each auxiliary input, against
the rclpy echo floor measured under the same load in the same run (issue 27's table).

Run: ``python benchmarks/force_feedback_load.py [--samples 5000] [--no-load-too] [--rows ...]``.
The node runs with ``mode:=compensation state_source:=measured thread_priority:=50
lock_memory:=true``; this process is the driver: 12-joint JointState at 1 kHz from a SCHED_FIFO 60
thread (:func:`node_latency.measure`, whose pieces this script reuses). Latency = state sent →
effort command received. Rows, each a fresh node:

* ``nothing``: the node alone;
* ``live``: ``lagrange-live`` beside it (the live view's bridge, no client connected);
* ``recording``: ``record_path`` set (an MCAP of every input and output);
* ``wrenches``: a WrenchStamped per arm at 1 kHz from a SCHED_FIFO 55 sender (zero force, fresh
  stamps: the command stays G(q), so replies match by value; each wrench costs what any does);
* ``all``: live view, recording and wrenches together;
* ``flood``: 10,000 wrenches a second (5,000 per arm) from the same sender.

``--load`` (default on) runs two busy loops at normal priority (one per core) throughout;
``--no-load-too`` repeats the set without them. The echo node (``node_latency.py --echo``, SCHED_FIFO
50, same QoS and executor) is measured first under the same load: the floor. Prints, per row, p50,
p99, p99 / floor, missed, states answered per second and, for the recording rows, whether the
recording holds every state the node answered. Targets (issue 27): the whole workload p99 ≤ 1.2×
the floor, ≤ 0.2 % missed, ≥ 990 answered per second; the flood ≥ 95 % answered. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import node_latency  # noqa: E402 - its environment defaults (domain, localhost) come first
from node_latency import busy_load, key, measure, normal_priority  # noqa: E402

from lagrange_dynamics import default_model_path, load_device  # noqa: E402

DRIVER_PRIORITY, NODE_PRIORITY, SENDER_PRIORITY = 60, 50, 55
NODE_PARAMETERS = ("mode:=compensation", "lock_memory:=true", "diagnostics_period:=0.5")
ROWS = ("nothing", "live", "recording", "wrenches", "all", "flood")
WRENCH_RATE = {"wrenches": 1000.0, "all": 1000.0, "flood": 5000.0}  # per arm [Hz]

SENDER = """
import os, signal, sys, time
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sys.argv[2])))
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node("wrench_sender")
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
pubs = [(arm, node.create_publisher(WrenchStamped, f"/feedforward/{arm}/wrench", qos)) for arm in ("left", "right")]
msg = WrenchStamped()
period = 1.0 / float(sys.argv[1])
clock = node.get_clock()
next_at = start = time.monotonic()
sent = [0]
def report(*_):
    with open(sys.argv[3], "w") as out:
        out.write(str(sent[0] / (time.monotonic() - start)))
    os._exit(0)
signal.signal(signal.SIGTERM, report)
while True:
    now = clock.now().to_msg()
    for arm, pub in pubs:
        msg.header.stamp = now
        msg.header.frame_id = f"{arm}_tool"
        pub.publish(msg)
    sent[0] += 2
    next_at += period
    pause = next_at - time.monotonic()
    if pause > 0:
        time.sleep(pause)
    elif pause < -0.1:
        next_at = time.monotonic()  # fell behind: no burst to catch up
"""


def companions_for(row: str, rate_file: Path):
    """The processes that run beside the node in ``row`` (started once the node is up); the wrench
    sender writes the rate it achieved [wrenches/s, both arms] to ``rate_file`` when it is stopped."""
    def start() -> list[subprocess.Popen]:
        started = []
        if row in ("live", "all"):
            live = Path(sys.executable).parent / "lagrange-live"
            started.append(subprocess.Popen([str(live), "--port", "0", "--report", "0", "--layout",
                                             str(Path(tempfile.mkdtemp()) / "layout.json")],
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                            preexec_fn=normal_priority))
        if row in WRENCH_RATE:
            started.append(subprocess.Popen([sys.executable, "-c", SENDER, str(WRENCH_RATE[row]), str(SENDER_PRIORITY),
                                            str(rate_file)]))
        return started
    return start


def recorded_states(path: Path) -> set[tuple]:
    """The keys (first 4 positions) of every /joint_states message in the recording(s) at ``path``."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    keys = set()
    for file in sorted(path.parent.glob(path.stem + "*.mcap")):
        with open(file, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(topics=["/joint_states"]):
                keys.add(key(deserialize_message(message.data, JointState).position))
    return keys


def run_row(row: str, samples: int, device, names, folder: Path, load: bool) -> dict:
    record = folder / f"{row}_{int(load)}.mcap" if row in ("recording", "all") else None
    limit = device.effort_limit
    gravity = lambda q, qd: np.clip(device.gravity_forces(q), -limit, limit)  # noqa: E731 - compensation, gains (1, 0, 0, 0)
    result = measure("feedforward", samples, 1000.0, device, names, record=record, priority=DRIVER_PRIORITY,
                     load=load, target_priority=NODE_PRIORITY, parameters=NODE_PARAMETERS,
                     companions=companions_for(row, folder / f"{row}_{int(load)}.rate"), expected_commands=gravity)
    result["row"] = row
    rate_file = folder / f"{row}_{int(load)}.rate"
    result["wrench_rate"] = float(rate_file.read_text()) if rate_file.exists() else 0.0
    if record is not None:
        time.sleep(1.0)  # the writer process finishes the file after the node's stop
        have = recorded_states(record)
        answered = [key(q) for q, ok in zip(result["q"], result["answered"]) if ok]
        result["recording_holds"] = sum(k in have for k in answered) == len(answered)
        result["recording_missing"] = sum(k not in have for k in answered)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=5000, help="states per row (at 1 kHz)")
    parser.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS))
    parser.add_argument("--no-load", action="store_true", help="without the busy loops only")
    parser.add_argument("--no-load-too", action="store_true", help="repeat the set without the busy loops")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))  # measure()'s message builders
    device = load_device(default_model_path())
    names = list(device.joint_names)
    folder = Path(tempfile.mkdtemp(prefix="lagrange_ff_load_"))
    loads = [False] if args.no_load else [True, False] if args.no_load_too else [True]
    print(f"# force-feedback load — Python {platform.python_version()}, rclpy over Fast DDS (localhost), "
          f"{os.cpu_count()} cores, {args.samples} JointState at 1 kHz per row from a SCHED_FIFO {DRIVER_PRIORITY} "
          f"driver; node {' '.join(NODE_PARAMETERS[:2])} state_source:=measured thread_priority:={NODE_PRIORITY}; "
          f"wrenches from a SCHED_FIFO {SENDER_PRIORITY} sender")
    for load in loads:
        floor = measure("echo", args.samples, 1000.0, device, names, priority=DRIVER_PRIORITY, load=load,
                        target_priority=NODE_PRIORITY)
        results = [run_row(row, args.samples, device, names, folder, load) for row in args.rows]
        print(f"\n## {'two busy loops at normal priority (one per core)' if load else 'no busy loops'}; "
              f"echo floor p50 {floor['p50']:.0f} µs, p99 {floor['p99']:.0f} µs, missed {floor['missed']}")
        print("| what runs with the node | p50 µs | p99 µs | p99 / floor | missed | missed % | answered per s "
              "| recording holds every answered state | wrenches sent per s |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in results:
            holds = "" if "recording_holds" not in r else (
                "yes" if r["recording_holds"] else f"no: {r['recording_missing']} missing")
            print(f"| {r['row']} | {r['p50']:.0f} | {r['p99']:.0f} | {r['p99'] / floor['p99']:.2f}× | {r['missed']} "
                  f"| {100.0 * r['missed'] / r['samples']:.2f} | {r['answered_per_s']:.0f} | {holds} "
                  f"| {r['wrench_rate']:.0f} |")
        sys.stdout.flush()
    print("\ntargets (issue 27): all p99 ≤ 1.2× the floor, ≤ 0.2 % missed, ≥ 990 answered per s, the recording "
          "holding every answered state; flood ≥ 95 % answered")
    return 0


if __name__ == "__main__":
    assert node_latency.RELIABLE  # imported for its pieces and its environment defaults
    sys.exit(main())
