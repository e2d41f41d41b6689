"""Setpoints streamed beside the states: the measurement behind issue 17 point 1 (doc/safety.md).

Used by test_replay_streaming.py (replay equals live, command by command) and
benchmarks/setpoint_latency.py (figures). A helper process publishes joint states at ``state_hz``
(random postures and velocities, as a moving device gives) and, from the same loop, setpoints at
``setpoint_hz``, each at a random phase within its state period: single-point streaming JointTrajectory messages, with every tenth a three-point
trajectory whose first point is later than 0 (it starts from the current setpoint, and stays near
it: a lead segment that leaves the limits is refused) and every seventh for one arm only. What the node did comes from its own MCAP recording: when each
trajectory became active (its log time) against when it was published (its publish time, the DDS
source timestamp), and which cycles came after.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

STREAM = """
import json, sys, time
import numpy as np
import rclpy
sys.path.insert(0, sys.argv[1])
from ros_harness import RELIABLE, joint_state, make_trajectory
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
names = sys.argv[2].split(",")
state_hz, setpoint_hz, seconds = float(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
rclpy.init()
node = rclpy.create_node("setpoint_stream")
states = node.create_publisher(JointState, "/joint_states", RELIABLE)
setpoints = node.create_publisher(JointTrajectory, "/feedforward/joint_trajectory", RELIABLE)
while states.get_subscription_count() == 0 or setpoints.get_subscription_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.05)
time.sleep(1.0)  # the node's subscriptions matched ours both ways
print("streaming", flush=True)
rng = np.random.default_rng(5)
n = len(names)
scale = np.where(np.arange(n) % 6 == 2, 0.05, 0.4)  # the prismatic joints move little
period, every = 1.0 / state_hz, max(1, int(round(state_hz / setpoint_hz)))
sent = 0
last_q, last_qd = np.zeros(n), np.zeros(n)  # the setpoint the node holds (a trajectory's lead starts there)
due = time.monotonic()
end = due + seconds
k = 0
while due < end:
    due = max(due + period, time.monotonic())
    time.sleep(max(0.0, due - time.monotonic()))
    msg = joint_state(names, rng.uniform(-1, 1, n) * scale, rng.uniform(-1, 1, n) * scale)
    msg.header.stamp = node.get_clock().now().to_msg()
    states.publish(msg)
    if k % every == every // 2:
        time.sleep(rng.uniform(0.0, 0.9) * period)  # a planner's phase is its own: anywhere in the cycle
        q, qd, qdd = rng.uniform(-1, 1, (3, n)) * scale
        if sent % 10 == 9:  # from the current setpoint to near where it is, over a lead the limits allow
            # from wherever the node's setpoint is (a 0.8 rad step at most: 2.4 rad/s, 19 rad/s² on a 0.5 s lead)
            near = last_q + rng.uniform(-1, 1, n) * scale * 0.005
            trajectory = make_trajectory(names, [0.5, 0.515, 0.53], [near, near, near], [qd * 0.0] * 3,
                                         [qdd * 0.0] * 3)
            last_q, last_qd = near, qd * 0.0
        elif sent % 7 == 6:
            trajectory = make_trajectory(names[:n // 2], [0.0], [q[:n // 2]], [qd[:n // 2]], [qdd[:n // 2]])
            last_q[:n // 2], last_qd[:n // 2] = q[:n // 2], qd[:n // 2]
        else:
            trajectory = make_trajectory(names, [0.0], [q], [qd], [qdd])
            last_q, last_qd = q.copy(), qd.copy()
        setpoints.publish(trajectory)
        sent += 1
    k += 1
print(json.dumps({"states": k, "setpoints": sent}), flush=True)
time.sleep(0.3)
node.destroy_node()
rclpy.shutdown()
"""


def stream(names: list[str], state_hz: float = 500.0, setpoint_hz: float = 50.0, seconds: float = 2.0) -> dict:
    """Run the helper until it has streamed ``seconds``; returns what it sent (counts)."""
    helper = subprocess.Popen([sys.executable, "-c", STREAM, str(HERE), ",".join(names), str(state_hz),
                               str(setpoint_hz), str(seconds)], env=dict(os.environ), stdout=subprocess.PIPE, text=True)
    try:
        assert helper.stdout.readline().strip() == "streaming", "the helper never matched the node"
        sent = json.loads(helper.stdout.readline())
        assert helper.wait(timeout=20) == 0
    finally:
        if helper.poll() is None:
            helper.kill()
    return sent


def setpoint_latency(record: Path, state_period_s: float) -> dict:
    """From the node's recording: per trajectory, publish → active [ms] and publish → the first
    command a state's cycle computed with it [cycles of ``state_period_s``]; and how many no cycle
    used (the next trajectory became active first, or no state came after it)."""
    from mcap.reader import make_reader
    topics = ("/joint_states", "/feedforward/joint_trajectory", "/feedforward/effort_commands")
    log: dict[str, list[tuple[int, int]]] = {t: [] for t in topics}
    with Path(record).open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            log[channel.topic].append((message.log_time, message.publish_time))
    states = {t for t, _ in log["/joint_states"]}
    commands = np.sort(np.asarray([t for t, _ in log["/feedforward/effort_commands"] if t in states],
                                  dtype=np.int64))  # a cycle's commands: not the watchdog's zero after the stream
    trajectories = sorted(log["/feedforward/joint_trajectory"])
    active_ms, first_cycles, unused = [], [], 0
    for k, (active, published) in enumerate(trajectories):
        active_ms.append((active - published) * 1e-6)
        after = commands[np.searchsorted(commands, active, side="right"):]
        following = trajectories[k + 1][0] if k + 1 < len(trajectories) else None
        if not after.size or (following is not None and after[0] > following):
            unused += 1  # no cycle before the next trajectory (it replaced this one first)
            continue
        first_cycles.append((after[0] - published) * 1e-9 / state_period_s)
    active_ms, first_cycles = np.asarray(active_ms), np.asarray(first_cycles)
    return {"trajectories": len(trajectories), "unused": unused,
            "active_ms": {"median": float(np.median(active_ms)), "max": float(active_ms.max())},
            "first_command_cycles": {"median": float(np.median(first_cycles)), "max": float(first_cycles.max())}}
