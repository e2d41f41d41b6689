"""Replay equals live with setpoints streamed beside the states (issue 17 point 1).

The node runs as its own process with ``state_source: measured`` and records; a helper streams
states at 500 Hz and setpoints at 50 Hz (streaming points, multi-point trajectories that start
from the current setpoint, one-arm setpoints: test/setpoint_stream.py). Replay of that recording,
with no options, must give every command the node sent for a state to 1e-9: a trajectory is
recorded when it became active, so replay switches at the cycle the node did.
"""

import numpy as np
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message
from setpoint_stream import setpoint_latency, stream
from std_msgs.msg import Float64MultiArray
from test_safety_process import NAMES, running_node

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.replay.engine import ReplayCounts, ReplaySettings, replay_chunks


def recorded(path, topic):
    out = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[topic]):
            out[message.log_time] = message.data
    return out


def test_replay_reproduces_every_command_with_streamed_setpoints(tmp_path, peer):
    record = tmp_path / "stream.mcap"
    with running_node(tmp_path, peer, f"state_source: measured\nsetpoint_timeout: 0.5\nstate_timeout: 0.5\n"
                                      f"record_path: {record}"):
        sent = stream(NAMES, state_hz=500.0, setpoint_hz=50.0, seconds=2.0)
    counts = ReplayCounts()
    with BagSource(record) as source:
        chunks = list(replay_chunks(source, load_device(default_model_path()), ReplaySettings(), counts))
    replayed = {int(t): c for chunk in chunks for t, c in zip(chunk.stamp_ns, chunk.command)}
    states = set(recorded(record, "/joint_states"))
    live = {t: list(deserialize_message(data, Float64MultiArray).data)
            for t, data in recorded(record, "/feedforward/effort_commands").items() if t in states}
    assert counts.trajectories >= 0.9 * sent["setpoints"], (counts, sent)
    assert len(live) >= 0.8 * sent["states"], (f"{len(states)} states recorded, {len(live)} commands at them", sent)
    assert set(live) <= set(replayed)
    differ = [t for t, command in live.items() if np.abs(np.asarray(replayed[t]) - command).max() > 1e-9]
    latency = setpoint_latency(record, 1 / 500.0)
    print(f"{len(live)} commands, {counts.trajectories} trajectories; {len(differ)} differ; latency {latency}")
    assert not differ, f"{len(differ)} of {len(live)} commands differ from their replay"
    assert counts.rejected == {}, counts.reasons
