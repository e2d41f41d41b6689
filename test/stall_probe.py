"""A long trajectory arriving mid-stream: the measurement behind issue 9 rule 4 (doc/safety.md).

Used by test_safety_process.py (one run, a regression bound) and benchmarks/trajectory_stall.py
(repeated runs, figures). States stream at 1 kHz from a helper process, each stamped with its send
time; another helper sends a pre-serialised 20,000-point trajectory (6.5 MB) meanwhile; when each
state arrived and each command left comes from the node's own MCAP recording.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

STATE_STREAM = """
import json, sys, time
import rclpy
sys.path.insert(0, sys.argv[1])
from ros_harness import joint_state, matched_publisher
from sensor_msgs.msg import JointState
names, q, seconds = sys.argv[2].split(","), [float(v) for v in sys.argv[3].split(",")], float(sys.argv[4])
node, pub = matched_publisher("state_stream", JointState, "/joint_states")
print("streaming", flush=True)
sent, due = [], time.monotonic()
end = due + seconds
while due < end:  # 1 kHz, each state stamped with its send time; a late one does not make a burst
    due = max(due + 0.001, time.monotonic())
    time.sleep(max(0.0, due - time.monotonic()))
    msg = joint_state(names, q, [0.0] * len(q))
    msg.header.stamp = node.get_clock().now().to_msg()
    pub.publish(msg)
    sent.append(time.time_ns())
print(json.dumps(sent), flush=True)
node.destroy_node()
rclpy.shutdown()
"""

BIG_TRAJECTORY = """
import sys, time
import numpy as np
import rclpy
from rclpy.serialization import serialize_message
sys.path.insert(0, sys.argv[1])
from ros_harness import make_trajectory, matched_publisher
from trajectory_msgs.msg import JointTrajectory
names, count = sys.argv[2].split(","), int(sys.argv[3])
q = [float(v) for v in sys.argv[4].split(",")]
msg = make_trajectory(names, np.arange(1, count + 1) * 0.001, np.tile(q, (count, 1)),
                      np.zeros((count, len(names))), np.zeros((count, len(names))))
data = serialize_message(msg)  # built and serialised before: only the sending overlaps the stream
node, pub = matched_publisher("big_trajectory", JointTrajectory, sys.argv[5])
print("ready", flush=True)
sys.stdin.readline()
print(time.time_ns(), flush=True)
pub.publish(data)
time.sleep(1.0)
node.destroy_node()
rclpy.shutdown()
"""



def spawn(script: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", script, str(HERE), *args], env=dict(os.environ),
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def stall_run(peer, record: Path, names: list[str], q, topic: str = "/feedforward/joint_trajectory",
              points: int = 20_000) -> dict:
    """One run against a node that records to ``record`` (stopped by the caller before :func:`gaps`).

    ``topic``: where the trajectory goes (another topic, with a subscriber of the caller's, gives the
    floor: the same load without the node receiving it). Returns the send times."""
    sender = spawn(BIG_TRAJECTORY, ",".join(names), str(points), ",".join(map(str, q)), topic)
    assert sender.stdout.readline().strip() == "ready"
    states = spawn(STATE_STREAM, ",".join(names), ",".join(map(str, q)), "2.0")
    assert states.stdout.readline().strip() == "streaming"
    peer.spin_for(0.8)
    sender.stdin.write("go\n")
    sender.stdin.flush()
    sent_at = int(sender.stdout.readline())
    peer.spin_for(1.4)
    assert sender.wait(timeout=20) == 0
    state_sent = np.array(json.loads(states.stdout.readline()), dtype=np.int64)
    assert states.wait(timeout=10) == 0
    return {"record": record, "sent_at": sent_at, "state_sent": state_sent}


def gaps(run: dict) -> dict:
    """Largest gaps [ms] from just before the trajectory to the last state: between states sent, states
    arrived at the node and commands it sent; and the counts."""
    from mcap.reader import make_reader
    log = {"/joint_states": [], "/feedforward/effort_commands": []}
    with Path(run["record"]).open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(log)):
            log[channel.topic].append(message.log_time)
    window = (run["sent_at"] - 300_000_000, run["state_sent"][-1])
    inside = lambda t: np.asarray(t)[(np.asarray(t) >= window[0]) & (np.asarray(t) <= window[1])]  # noqa: E731
    sent, arrived, commands = inside(run["state_sent"]), inside(log["/joint_states"]), inside(log["/feedforward/effort_commands"])
    state_gap, arrival_gap, command_gap = (float(np.diff(t).max() * 1e-6) for t in (sent, arrived, commands))
    return {"state_gap": state_gap, "arrival_gap": arrival_gap, "command_gap": command_gap,
            "sent": len(sent), "commands": len(commands)}
