"""Wrenches never take the cycle's time, and old ones are not applied as fresh (issue 17, point 6).

A WrenchStamped flood (as fast as a Python publisher in another process can send: several kHz)
on ``~/left/wrench`` while states come at 1 kHz: the node answers the states, its diagnostics stay
on time and count the wrenches it did not need. A wrench whose stamp is older than
``wrench_timeout`` is refused like a stale state, in the node and in replay.
"""

import subprocess
import sys
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import joint_state, no_collector_pauses, status_values
from test_safety_process import NAMES, Q, running_node

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward import FeedforwardController

DEVICE = load_device(default_model_path())
MS = 1_000_000
T0 = 1_000_000_000_000

FLOODER = """
import sys, time
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node("wrench_flood")
pub = node.create_publisher(WrenchStamped, "/feedforward/left/wrench", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
while pub.get_subscription_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.05)
msg = WrenchStamped()
msg.header.frame_id = "left_tool"
msg.wrench.force.x = 1.0
sys.stdout.write("ready\\n"); sys.stdout.flush()
sent, end = 0, time.monotonic() + float(sys.argv[1])
start = time.monotonic()
while time.monotonic() < end:
    msg.header.stamp = node.get_clock().now().to_msg()
    pub.publish(msg)
    sent += 1
print(sent / (time.monotonic() - start))
node.destroy_node()
rclpy.shutdown()
"""


def test_a_stale_wrench_stamp_is_refused_with_injected_time():
    c = FeedforwardController(DEVICE, mode="compensation", wrench_timeout=0.1)
    with pytest.raises(StateError, match="header.stamp: 1.0000 s old, more than wrench_timeout 0.1 s"):
        c.set_wrench("left", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), "left_tool", T0, stamp_ns=T0 - 1000 * MS)
    assert c.counters.stale_wrenches == 1 and "left" not in c._wrench
    c.set_wrench("left", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), "left_tool", T0, stamp_ns=T0 - 50 * MS)  # fresh
    c.set_wrench("left", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), "left_tool", T0, stamp_ns=0)  # unstamped: by receipt
    c.check_stamps = False  # a sender whose clock is not the node's
    c.set_wrench("left", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), "left_tool", T0, stamp_ns=T0 - 1000 * MS)


def test_a_wrench_flood_does_not_starve_the_states(tmp_path, peer):
    seconds = 4.0
    with running_node(tmp_path, peer, "mode: compensation\nstate_timeout: 0.5\ndiagnostics_period: 0.25"):
        flooder = subprocess.Popen([sys.executable, "-c", FLOODER, str(seconds)], stdout=subprocess.PIPE, text=True)
        try:
            assert flooder.stdout.readline().strip() == "ready"
            peer.spin_for(0.3)
            replies_before = len(peer.torques)
            sent, start = 0, time.monotonic()
            arrivals: list[float] = []
            # when the node published each (its header stamp): the node's timer, not this busy test's receipt
            peer.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: arrivals.append(
                m.header.stamp.sec + m.header.stamp.nanosec * 1e-9), 10)
            with no_collector_pauses():
                while time.monotonic() - start < seconds - 0.5:
                    peer.state_pub.publish(joint_state(NAMES, Q, np.zeros(12)))
                    sent += 1
                    peer.spin_for(0.001)
            peer.spin_for(0.3)
            answered = len(peer.torques) - replies_before
            rate = float(flooder.communicate(timeout=30)[0].strip())
        finally:
            if flooder.poll() is None:
                flooder.kill()
        gaps = np.diff(arrivals)
        values = status_values(peer.diagnostics[-1].status[0])
        print(f"\nwrench flood {rate:.0f} Hz: {answered} of {sent} states answered; diagnostics gap max "
              f"{gaps.max() * 1e3:.0f} ms (period 250 ms); wrenches superseded {values['wrenches_superseded']}")
        # Regression guards, with room for this 2-core machine's load (the flooder takes a core): 51 %
        # answered and diagnostics starved before the fix; since, 85-92 % answered and gaps up to 526 ms
        # (2026-12-17, clean-clone suites), which the first bounds (90 %, 500 ms) failed now and then.
        assert answered >= 0.8 * sent, (answered, sent)
        assert len(arrivals) >= 8 and gaps.max() < 1.0, gaps  # diagnostics stay on time: at most 4 periods
        assert int(values["wrenches_superseded"]) > 0 and int(values["wrench_cycles"]) > 0
