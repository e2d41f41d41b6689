"""Replay does what the node did with setpoints outside the limits (issue 27 point 2).

The node records a run in which a trajectory is refused for its lead segment and, after
``limit_margin`` is narrowed at run time, a streaming setpoint's samples fall outside the limits
(gravity for that arm, ERROR): replay of the recording refuses the same trajectory with the same
reason, falls back at the same cycles, and gives every command the node sent for a state to 1e-9.
Both call the same functions (feedforward/messages.take_fields → prepare/activate_trajectory, and
CyclePolicy.setpoint_violation / setpoint_violations)."""

import numpy as np
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from ros_harness import InProcess, joint_state, make_trajectory
from std_msgs.msg import Float64MultiArray

PRISMATIC = np.arange(12) % 6 == 2
Q = np.where(PRISMATIC, 0.1, 0.3)


def sent_commands(recording) -> dict[int, list[float]]:
    """log time [ns] → ~/effort_commands the node sent, from its own recording."""
    from mcap.reader import make_reader
    sent = {}
    with recording.open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            if channel.topic == "/feedforward/effort_commands":
                sent[message.log_time] = list(deserialize_message(message.data, Float64MultiArray).data)
    return sent


def state_times(recording) -> set[int]:
    from mcap.reader import make_reader
    with recording.open("rb") as stream:
        return {m.log_time for _, c, m in make_reader(stream).iter_messages() if c.topic == "/joint_states"}


def test_a_refused_trajectory_and_a_fall_back_at_sample_time_replay_as_the_node_did(tmp_path):
    from lagrange_dynamics.codecs.bag import BagSource
    from lagrange_dynamics.replay.engine import ReplayCounts, ReplaySettings, replay_chunks

    recording = tmp_path / "limits.mcap"
    ros = InProcess(record_path=str(recording), state_source="measured", setpoint_timeout=30.0, state_timeout=1.0)
    peer = ros.peer
    names = ros.names
    rng = np.random.default_rng(27)

    def states(count):
        for _ in range(count):
            before = len(peer.torques)
            peer.state_pub.publish(joint_state(names, Q + rng.uniform(-0.01, 0.01, 12), rng.uniform(-0.2, 0.2, 12)))
            assert peer.spin_until(lambda: len(peer.torques) > before, timeout=5)

    try:
        states(2)
        qd = np.where(PRISMATIC, 0.0, 0.5)
        qd[1] = 10.4  # legal with limit_margin 0.05 (bound 10.5), not with 0 (bound 10)
        peer.trajectory_pub.publish(make_trajectory(names, [0.0], [Q], [qd], [np.full(12, 0.5)]))
        assert peer.spin_until(lambda: ros.ff.controller.setpoints.active_trajectories(), timeout=10)
        states(5)
        target = Q + np.where(PRISMATIC, 0.0, 0.5)  # the example: refused for its lead segment
        peer.trajectory_pub.publish(make_trajectory(names, [0.02], [target], [np.zeros(12)]))
        assert peer.spin_until(lambda: ros.ff.rejected["joint_trajectory"] == 1, timeout=10)
        states(5)
        ros.ff.set_parameters_atomically([Parameter("limit_margin", value=0.0)])
        states(5)  # the left arm's samples are outside now: gravity, ERROR
        ros.ff.set_parameters_atomically([Parameter("limit_margin", value=0.05)])
        states(5)
        fallbacks = ros.ff.controller.counters.implausible_setpoints
    finally:
        ros.close()
    assert fallbacks == 5, fallbacks
    counts = ReplayCounts()
    with BagSource(recording) as source:
        chunks = list(replay_chunks(source, ros.device, ReplaySettings(setpoint_timeout=30.0, state_timeout=1.0),
                                   counts))
    assert counts.rejected.get("/feedforward/joint_trajectory") == 1, counts.rejected
    assert any("segments[lead] (the start state → points[0]): velocity" in r for r in counts.reasons), counts.reasons
    replayed = {int(t): c for chunk in chunks for t, c in zip(chunk.stamp_ns, chunk.command)}
    times = state_times(recording)
    live = {t: c for t, c in sent_commands(recording).items() if t in times}
    assert len(live) >= 20 and set(live) <= set(replayed)
    for t, command in live.items():
        np.testing.assert_allclose(replayed[t], command, rtol=0, atol=1e-9)
