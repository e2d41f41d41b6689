"""Issue 27 point 2 against lagrange_feedforward_node as its own process, over real DDS.

The issue's example: one point 0.5 rad from the measured pose at time_from_start 20 ms, at rest
(inside every position and velocity limit) makes the lead segment from the current state 37.5 rad/s
and 7500 rad/s². Before, 12 commands had three or more joints at their effort limits and the
diagnostics said nothing; now the node refuses it at take, names segment, joint, value and limit
with ERROR, and the arms keep their previous setpoint. The rules themselves, with injected time:
test_segment_limits.py.
"""

import time

import numpy as np
from ros_harness import joint_state, make_trajectory, status_values
from test_safety_process import DEVICE, NAMES, Q, latest, running_node, stream

PRISMATIC = np.arange(12) % 6 == 2


def burst(peer, start_ns: int, end_ns: int, period_s: float = 0.001) -> int:
    """States at the pose every ``period_s`` from ``start_ns`` to ``end_ns`` (the peer's clock), published
    without spinning in between (a loaded test process spins too slowly to keep 1 kHz); returns how many."""
    while peer.now_ns() < start_ns:
        time.sleep(0.0005)
    sent, due = 0, time.monotonic()
    while peer.now_ns() < end_ns:
        peer.state_pub.publish(joint_state(NAMES, Q, np.zeros(12)))
        sent += 1
        due += period_s
        while time.monotonic() < due:
            pass
    return sent


def test_the_issues_lead_segment_is_refused_with_error_and_no_command_reaches_the_effort_limits(tmp_path, peer):
    """The issue's trajectory as it is (stamp 0: it starts when taken), then the same one stamped
    300 ms ahead, so that states can be sent across its 20 ms lead (where, before, the commands went
    to the effort limits: the test fails there on the code before this change)."""
    params = "state_source: measured\nstate_timeout: 1.0\nsetpoint_timeout: 30.0\ndiagnostics_period: 0.2"
    with running_node(tmp_path, peer, params) as err:
        values = lambda: status_values(latest(peer))  # noqa: E731
        # The previous setpoint source: a streaming setpoint at the measured pose, accelerating gently.
        peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0], [Q], [np.zeros(12)], [np.full(12, 0.5)]))
        assert peer.spin_until(lambda: values().get("setpoint_age_s", "never") != "never", timeout=10)
        stream(peer, 0.1)
        before = list(peer.commands[-1])
        peer.commands.clear()
        target = Q + np.where(PRISMATIC, 0.0, 0.5)
        peer.trajectory_pub.publish(make_trajectory(NAMES, [0.02], [target], [np.zeros(12)]))
        stream(peer, 0.2)
        start = peer.now_ns() + 300_000_000
        peer.trajectory_pub.publish(make_trajectory(NAMES, [0.02], [target], [np.zeros(12)], start_ns=start))
        peer.spin_for(0.1)
        sent = burst(peer, start - 5_000_000, start + 45_000_000)
        peer.spin_for(0.3)
        commands = np.asarray(peer.commands)
        at_limit = np.abs(commands) >= DEVICE.effort_limit - 1e-9
        assert not at_limit.any(), f"{int(at_limit.any(axis=1).sum())} commands with joints at their effort limits"
        assert len(commands) > 10 and sent > 30, (len(commands), sent)  # (a loaded machine answers fewer)
        np.testing.assert_allclose(commands, np.tile(before, (len(commands), 1)), rtol=0, atol=1e-9)  # kept its setpoint
        assert peer.spin_until(lambda: values().get("rejected_trajectories") == "2", timeout=5), values()
        rejection = values()["last_rejection"]
        assert rejection.startswith("joint_trajectory: segments[lead] (the start state → points[0]): velocity"), rejection
        assert "left_joint_1 = 37.5 rad/s is outside the model's velocity_limit 10 rad/s (+ limit_margin 0.05)" \
            in rejection
        refused = [d.status[0] for d in peer.diagnostics if "segments[lead]" in d.status[0].message]
        assert refused and all(s.level == b"\x02" for s in refused), [(s.level, s.message) for s in refused]
    assert "[ERROR]" in err[0] and "rejected joint_trajectory message: segments[lead]" in err[0], err[0][-1500:]
