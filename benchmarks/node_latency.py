"""Round-trip latency of lagrange_feedforward_node against a null echo node, over real DDS.

Run: ``python benchmarks/node_latency.py [--samples 10000] [--rate 1000]``. A harness (this
process) publishes 12-joint JointState at ``--rate`` and times each matching reply on
``~/effort_commands``. Target one: ``lagrange_feedforward_node`` (trigger joint_states, state_source measured,
a streaming setpoint: the full M(q) q̈_d + U(q, q̇) every message). Target two: a null echo node with
the same subscription, QoS, executor and reply message, but no dynamics (it echoes the positions):
the rclpy floor on this machine. Prints p50/p99/max, missed replies, the target's CPU use, and the
ratios. Nothing is asserted.

``--load`` keeps every core busy (one busy-loop process per core, normal priority) while measuring;
``--priority N`` runs the harness (as a driver would be), the echo node and the feedforward node
(``thread_priority``) under SCHED_FIFO at N. ``--record`` adds a run with recording on.
``--rounds K`` repeats the whole set K times, interleaved (echo, node, node + recording, echo, …),
so that the ratios compare runs of the same minute; it prints each round's ratios and their median.
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from lagrange_dynamics import default_model_path, load_device  # noqa: E402
from lagrange_dynamics.ros.node import COMMAND_QOS, STATE_QOS  # noqa: E402
from lagrange_dynamics.ros.ros_io import TorqueMessages  # noqa: E402

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
CLOCK_TICK = os.sysconf("SC_CLK_TCK")


def echo_main(priority: int = 0) -> int:
    """The null node: JointState in, its positions out as Float64MultiArray, same QoS and executor."""
    rclpy.init()
    node = rclpy.create_node("feedforward")
    pub = node.create_publisher(Float64MultiArray, "~/effort_commands", COMMAND_QOS)
    messages = TorqueMessages([])  # the node's own command builder: same message, same cost
    node.create_subscription(JointState, "joint_states", lambda m: pub.publish(messages.command(list(m.position))),
                             STATE_QOS)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    executor = EventsExecutor()
    executor.add_node(node)
    realtime(priority)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def realtime(priority: int) -> None:
    """SCHED_FIFO at ``priority`` for every thread of this process (0: leave it), or say why not."""
    if priority:
        from lagrange_dynamics.realtime import apply_realtime
        _, refused = apply_realtime(priority, [], False)
        if refused:
            print("; ".join(refused), file=sys.stderr)


def normal_priority() -> None:
    """preexec_fn of a helper process: normal scheduling (not the harness's FIFO)."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def busy_load() -> list[subprocess.Popen]:
    """One busy loop per core, at normal priority: the CPU load of the --load runs."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=normal_priority)
            for _ in range(os.cpu_count() or 1)]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICK


def key(values) -> tuple:
    return tuple(round(float(v), 7) for v in values[:4])


def measure(target: str, samples: int, rate: float, device, names, record: Path | None = None,
            priority: int = 0, load: bool = False, *, target_priority: int | None = None,
            parameters: tuple[str, ...] = (), companions=None, expected_commands=None) -> dict:
    """Start the target, stream `samples` states at `rate`, return latency figures.

    ``priority``: SCHED_FIFO of this harness (the state driver) and, unless ``target_priority`` says
    otherwise, of the target. ``parameters``: more ``name:=value`` for the node. ``companions``: a
    callable starting processes that run beside the target while it is measured (returns them; they
    are killed at the end). ``expected_commands(q, qd)``: the node's command per state, (N, 12)
    (default: the feedforward of the streaming setpoint). The result has ``answered``: which states
    got a reply (bool, (samples,))."""
    target_priority = priority if target_priority is None else target_priority
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.8, 0.8, (samples, 12)) * np.where(np.arange(12) % 6 == 2, 0.5, 1.0)  # inside the limits
    qd = rng.uniform(-0.5, 0.5, (samples, 12))
    qdd = rng.uniform(-0.5, 0.5, 12)
    if target == "echo":
        cmd = [sys.executable, __file__, "--echo", "--priority", str(target_priority)]
        expected = q
    else:
        cmd = [str(Path(sys.executable).parent / "lagrange_feedforward_node"), "--ros-args", "-p", "state_source:=measured",
               "-p", "setpoint_timeout:=3600.0", "-p", "state_timeout:=3600.0"]
        if record is not None:
            cmd += ["-p", f"record_path:={record}"]
        if target_priority:
            cmd += ["-p", f"thread_priority:={target_priority}"]
        for parameter in parameters:
            cmd += ["-p", parameter]
        limit = device.effort_limit
        expected = (expected_commands(q, qd) if expected_commands is not None else
                    np.clip(device.inverse_dynamics(q, qd, np.broadcast_to(qdd, q.shape)), -limit, limit))
    index = {key(row): k for k, row in enumerate(expected)}
    process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("latency_harness", context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    realtime(priority)
    hogs = busy_load() if load else []
    sent = np.zeros(samples, dtype=np.int64)
    received = np.zeros(samples, dtype=np.int64)
    unmatched = [0]

    def on_reply(msg: Float64MultiArray) -> None:
        now = time.perf_counter_ns()
        k = index.get(key(msg.data))
        if k is None:
            unmatched[0] += 1
        elif received[k] == 0:
            received[k] = now

    node.create_subscription(Float64MultiArray, "/feedforward/effort_commands", on_reply, RELIABLE)
    state_pub = node.create_publisher(JointState, "/joint_states", RELIABLE)
    from ros_harness import make_trajectory  # the tests' message builders
    traj_pub = node.create_publisher(type(make_trajectory(names, [0.0], [q[0]])),
                                     "/feedforward/joint_trajectory", RELIABLE)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (state_pub.get_subscription_count() == 0
                                           or (target != "echo" and traj_pub.get_subscription_count() == 0)
                                           or node.count_publishers("/feedforward/effort_commands") == 0):
        executor.spin_once(timeout_sec=0.05)
    traj_pub.publish(make_trajectory(names, [0.0], [np.zeros(12)], [np.zeros(12)], [qdd]))
    beside = companions() if companions is not None else []
    end = time.monotonic() + (3.0 if beside else 1.0)  # companions: their discovery done too
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    msg = JointState()
    msg.name = list(names)
    counter = [0]

    def tick() -> None:
        k = counter[0]
        if k >= samples:
            return
        msg.position = q[k].tolist()
        msg.velocity = qd[k].tolist()
        sent[k] = time.perf_counter_ns()
        state_pub.publish(msg)
        counter[0] += 1

    node.create_timer(1.0 / rate, tick)
    cpu0, wall0 = cpu_seconds(process.pid), time.monotonic()
    while counter[0] < samples:
        executor.spin_once(timeout_sec=0.01)
    cpu1, wall1 = cpu_seconds(process.pid), time.monotonic()
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    for hog in hogs + beside:
        hog.terminate()  # a companion may say something as it stops (SIGTERM)
        try:
            hog.wait(timeout=5)
        except subprocess.TimeoutExpired:
            hog.kill()
            hog.wait()
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=10)
    ok = received > 0
    if not ok.any():
        raise SystemExit(f"{target}: no reply to any of {samples} states ({unmatched[0]} unmatched); its stderr:\n{err[-2000:]}")
    latency = (received[ok] - sent[ok]) / 1e3
    missed_at = np.nonzero(~ok)[0]
    return {"target": target, "samples": samples, "replies": int(ok.sum()), "missed": int((~ok).sum()),
            "missed_at": missed_at[:10].tolist(), "slowest_at": int(np.argmax(np.where(ok, received - sent, 0))),
            "unmatched": unmatched[0], "p50": float(np.percentile(latency, 50)),
            "p99": float(np.percentile(latency, 99)), "max": float(latency.max()),
            "cpu": 100.0 * (cpu1 - cpu0) / (wall1 - wall0), "rate": samples / (wall1 - wall0),
            "answered": ok, "answered_per_s": float(ok.sum()) / (wall1 - wall0), "q": q, "stderr": err}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--rate", type=float, default=1000.0, help="JointState rate [Hz]")
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--record", action="store_true", help="also run the node recording an MCAP (record_path)")
    parser.add_argument("--load", action="store_true", help="keep every core busy while measuring")
    parser.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority of harness, echo and node")
    parser.add_argument("--rounds", type=int, default=1, help="repeat the set, interleaved; medians of the ratios")
    args = parser.parse_args()
    if args.echo:
        return echo_main(args.priority)
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
    device = load_device(default_model_path())
    names = list(device.joint_names)
    options = {"priority": args.priority, "load": args.load}
    folder = None
    if args.record:
        import tempfile
        folder = Path(tempfile.mkdtemp(prefix="lagrange_latency_"))
    rounds = []
    for k in range(args.rounds):
        results = [measure(t, args.samples, args.rate, device, names, **options) for t in ("echo", "feedforward")]
        if args.record:
            recorded = measure("feedforward", args.samples, args.rate, device, names, record=folder / f"run_{k}.mcap",
                               **options)
            recorded["target"] = "feedforward + recording"
            results.append(recorded)
        rounds.append(results)
    print(f"# node latency — Python {platform.python_version()}, rclpy over Fast DDS (localhost), "
          f"{os.cpu_count()} cores, {args.samples} JointState at {args.rate:g} Hz, EventsExecutor on both ends"
          f"{', all cores busy' if args.load else ''}{f', SCHED_FIFO {args.priority}' if args.priority else ''}"
          f"{f', {args.rounds} rounds' if args.rounds > 1 else ''}")
    print("| round | target | replies | missed | p50 µs | p99 µs | max µs | target CPU % of one core | achieved Hz |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, results in enumerate(rounds, 1):
        for r in results:
            print(f"| {k} | {r['target']} | {r['replies']} | {r['missed']} | {r['p50']:.0f} | {r['p99']:.0f} "
                  f"| {r['max']:.0f} | {r['cpu']:.0f} | {r['rate']:.0f} |")
    for k, results in enumerate(rounds, 1):
        for r in results:
            if r["missed"]:
                print(f"round {k}, {r['target']}: missed samples (first 10) {r['missed_at']}")
    ratios = []
    for results in rounds:
        echo, ff = results[:2]
        row = {"ff_p50": ff["p50"] / echo["p50"], "ff_p99": ff["p99"] / echo["p99"]}
        if len(results) > 2:
            rec = results[2]
            row |= {"rec_p50": rec["p50"] / ff["p50"], "rec_p99": rec["p99"] / ff["p99"],
                    "rec_floor_p99": rec["p99"] / echo["p99"]}
        ratios.append(row)
    median = {name: float(np.median([row[name] for row in ratios])) for name in ratios[0]}
    each = lambda name: ", ".join(f"{row[name]:.2f}" for row in ratios)  # noqa: E731
    if args.record:
        print(f"recording on/off: p50 {median['rec_p50']:.2f}×, p99 {median['rec_p99']:.2f}× (target ≤ 1.1; "
              f"rounds: p99 {each('rec_p99')}); with recording p99 {median['rec_floor_p99']:.2f}× the floor")
    ff = rounds[-1][1]
    print(f"\nratio feedforward/echo: p50 {median['ff_p50']:.2f} (target ≤ 1.25), "
          f"p99 {median['ff_p99']:.2f} (target ≤ 1.5; rounds: {each('ff_p99')}); missed {ff['missed']} (target 0); "
          f"node CPU {ff['cpu']:.0f} % (target < 60 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
