"""Offline replay: the node's own recording gives back its torques; foreign bags; outputs; bad input."""

import re
import signal
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from conftest import need_shared_bags
from ros_harness import InProcess, joint_state, make_trajectory

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.replay.cli import main as replay_main
from lagrange_dynamics.replay.plot import TorquePlot
from lagrange_dynamics.replay.report import TorqueStatistics

STORE = get_typestore(Stores.ROS2_JAZZY)
DEVICE = load_device(default_model_path())
MODEL = ("--model", str(default_model_path()))  # for the foreign bags written here: they carry no model
NAMES = list(DEVICE.joint_names)


def read(path, topic):
    with AnyReader([path], default_typestore=STORE) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=connections)]


def _record_session(path, state_source):
    """Drive the node through every setpoint situation while it records."""
    ros = InProcess(record_path=str(path), state_source=state_source, setpoint_timeout=0.15)
    rng = np.random.default_rng(7)
    peer = ros.peer

    def states(count):
        for _ in range(count):
            q, qd = rng.uniform(-0.6, 0.6, (2, 12)) * np.where(np.arange(12) % 6 == 2, 0.5, 1.0)
            peer.exchange(NAMES, q, qd if rng.random() < 0.8 else None)

    states(3)  # no setpoint yet: gravity
    q, qd, qdd = rng.uniform(-0.5, 0.5, (3, 12))
    peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0], [q], [qd], [qdd]))  # streaming
    peer.spin_for(0.1)
    states(5)
    peer.spin_for(0.3)  # the streaming setpoint goes stale
    states(2)
    p, v, a = rng.uniform(-0.5, 0.5, (3, 3, 12))
    start = peer.now_ns() - 500_000_000  # quintic, already running (to 5 s: to 30 s it left the limits, refused)
    peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0, 1.0, 5.0], p, v, a, start_ns=start))
    peer.spin_for(0.1)
    states(6)
    peer.trajectory_pub.publish(make_trajectory(NAMES[:6], [20.0], [p[0, :6]]))  # left only, from the current setpoint
    peer.spin_for(0.1)
    states(4)
    peer.state_pub.publish(joint_state(NAMES[:5], [0.0] * 5))  # bad: rejected live and offline
    peer.trajectory_pub.publish(make_trajectory(NAMES, [1.0, 0.5], p[:2]))  # bad
    peer.spin_for(0.1)
    states(3)
    torques = list(peer.torques)
    ros.close()
    return torques


@pytest.mark.parametrize("state_source", ["setpoint", "measured"])
def test_replaying_the_nodes_recording_gives_the_torques_it_published(tmp_path, state_source):
    recording = tmp_path / "run.mcap"
    live = _record_session(recording, state_source)
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--state-source", state_source, "--setpoint-timeout", "0.15",
                        "--mcap", str(out), "--no-progress"]) == 0
    # Every cycle's torques; the state watchdog's zero commands (sent between the states, where the
    # peer paused longer than state_timeout) have a test of their own, below.
    recorded = {(m.header.stamp.sec, m.header.stamp.nanosec): m for _, m in read(recording, "/feedforward/torques")
                if np.any(m.effort)}
    replayed = {(m.header.stamp.sec, m.header.stamp.nanosec): m for _, m in read(out, "/feedforward/torques")
                if np.any(m.effort)}
    assert len(live) >= 23 and set(recorded) == set(replayed)
    for key, node_msg in recorded.items():
        again = replayed[key]
        assert list(again.name) == list(node_msg.name)
        np.testing.assert_allclose(again.effort, node_msg.effort, rtol=0, atol=1e-9)
        np.testing.assert_allclose(again.position, node_msg.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(again.velocity, node_msg.velocity, rtol=0, atol=1e-12)
    with AnyReader([recording], default_typestore=STORE) as a, AnyReader([out], default_typestore=STORE) as b:
        schema = lambda r: next(c.msgdef for c in r.connections if c.topic == "/feedforward/torques")  # noqa: E731
        assert schema(a) == schema(b)  # the same schema as the node's


def test_replay_of_one_joint_state_per_arm_matches_the_node(tmp_path):
    """A cell with a broadcaster per arm: the node keeps each arm's newest state and zeroes an arm
    whose states stopped; replay of its recording gives the same torques, sample by sample."""
    recording = tmp_path / "per_arm.mcap"
    ros = InProcess(record_path=str(recording), state_source="measured", setpoint_timeout=30.0)
    rng = np.random.default_rng(3)
    peer = ros.peer
    q, qd, qdd = rng.uniform(-0.4, 0.4, (3, 12))
    peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0], [q], [qd], [qdd]))
    peer.spin_for(0.1)

    def send(arm_names, count):
        for _ in range(count):
            values = rng.uniform(-0.4, 0.4, (2, 6))
            before = len(peer.torques)
            peer.state_pub.publish(joint_state(arm_names, *values))
            assert peer.spin_until(lambda: len(peer.torques) > before, timeout=5)

    for _ in range(4):  # both arms, alternating messages
        send(NAMES[:6], 1)
        send(NAMES[6:], 1)
    peer.spin_for(0.02)
    for _ in range(8):  # the left broadcaster falls silent: after state_timeout its arm gets zero
        send(NAMES[6:], 1)
        peer.spin_for(0.02)
    send(NAMES[:6], 2)
    torques = [m for m in peer.torques]
    ros.close()
    assert any(not np.any(np.asarray(m.effort)[:6]) and np.any(np.asarray(m.effort)[6:]) for m in torques)
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--state-source", "measured", "--setpoint-timeout", "30",
                        "--mcap", str(out), "--no-progress"]) == 0
    # every cycle a state started, and the watchdog's outputs between states (the silent arm stopped)
    state_times = {t for t, _ in read(recording, "/joint_states")}
    recorded = {(m.header.stamp.sec, m.header.stamp.nanosec): m for t, m in read(recording, "/feedforward/torques")
                if t in state_times}
    replayed = {(m.header.stamp.sec, m.header.stamp.nanosec): m for t, m in read(out, "/feedforward/torques")
                if t in state_times}
    assert len(recorded) >= 18 and set(recorded) == set(replayed)
    assert any(not np.any(np.asarray(m.effort)[:6]) for m in recorded.values())  # the silent left arm, replayed too
    for key, node_msg in recorded.items():
        np.testing.assert_allclose(replayed[key].effort, node_msg.effort, rtol=0, atol=1e-9)
        np.testing.assert_allclose(replayed[key].position, node_msg.position, rtol=0, atol=1e-12)
    # the watchdog's: replay stamps each when the node sent it (its recorded ~/watchdog_sends)
    node_stops = [(t, m) for t, m in read(recording, "/feedforward/torques") if t not in state_times]
    replay_stops = [(t, m) for t, m in read(out, "/feedforward/torques") if t not in state_times]
    assert len(node_stops) == len(replay_stops) >= 1
    assert any(not np.any(np.asarray(m.effort)[:6]) and np.any(np.asarray(m.effort)[6:]) for _, m in node_stops)
    for (node_t, node_msg), (replay_t, replay_msg) in zip(node_stops, replay_stops):
        assert replay_t == node_t and replay_msg.header.stamp == node_msg.header.stamp
        np.testing.assert_allclose(replay_msg.effort, node_msg.effort, rtol=0, atol=1e-9)
        np.testing.assert_allclose(replay_msg.position, node_msg.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(replay_msg.velocity, node_msg.velocity, rtol=0, atol=1e-12)
    sent = [(t, list(m.data)) for t, m in read(recording, "/feedforward/effort_commands")]
    again = [(t, list(m.data)) for t, m in read(out, "/feedforward/effort_commands")]
    assert len(sent) == len(again)
    for (_, node_command), (_, replay_command) in zip(sent, again):
        np.testing.assert_allclose(replay_command, node_command, rtol=0, atol=1e-9)


def test_replay_of_a_hand_controller_recording_matches_the_node(tmp_path):
    """Compensation mode (gravity, Coriolis, half the filtered inertia), states with and without
    velocities, one message per arm, wrenches in both frames: replay gives the node's torques."""
    from geometry_msgs.msg import WrenchStamped
    from ros_harness import RELIABLE

    recording = tmp_path / "hand.mcap"
    ros = InProcess(record_path=str(recording), mode="compensation", compensation_coriolis=1.0,
                    compensation_inertia=0.5, acceleration_cutoff_hz=15.0, wrench_timeout=0.05, state_timeout=1.0)
    peer = ros.peer
    wrench_pubs = {arm: peer.node.create_publisher(WrenchStamped, f"/feedforward/{arm}/wrench", RELIABLE)
                   for arm in ("left", "right")}
    assert peer.spin_until(lambda: all(p.get_subscription_count() for p in wrench_pubs.values()))
    rng = np.random.default_rng(12)
    q = rng.uniform(-0.3, 0.3, 12)
    for k in range(40):
        if k % 10 == 0:
            msg = WrenchStamped()
            arm = "left" if k % 20 == 0 else "right"
            msg.header.frame_id = f"{arm}_{'base' if k % 20 == 0 else 'tool'}"
            msg.wrench.force.x, msg.wrench.force.y, msg.wrench.torque.z = rng.uniform(-3, 3, 3)
            wrench_pubs[arm].publish(msg)
            peer.spin_for(0.01)
        q = q + rng.uniform(-0.01, 0.01, 12)
        qd = rng.uniform(-0.3, 0.3, 12)
        names, values = (NAMES, (q, qd)) if k % 3 else ((NAMES[:6], (q[:6], None)) if k % 2 else (NAMES[6:], (q[6:], qd[6:])))
        before = len(peer.torques)
        peer.state_pub.publish(joint_state(names, *values))
        assert peer.spin_until(lambda: len(peer.torques) > before, timeout=5)
        peer.spin_for(0.005)
    assert ros.ff.controller.counters.wrench_cycles > 5
    ros.close()
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--mode", "compensation", "--gains", "1", "0", "1", "0.5",
                        "--acceleration-cutoff-hz", "15", "--wrench-timeout", "0.05", "--state-timeout", "1.0",
                        "--mcap", str(out), "--no-progress"]) == 0
    state_times = {t for t, _ in read(recording, "/joint_states")}
    recorded = {(m.header.stamp.sec, m.header.stamp.nanosec): m for t, m in read(recording, "/feedforward/torques")
                if t in state_times}
    replayed = {(m.header.stamp.sec, m.header.stamp.nanosec): m for t, m in read(out, "/feedforward/torques")
                if t in state_times}
    assert len(recorded) >= 40 and set(recorded) == set(replayed)  # and the harness's warm-up state
    # a loaded machine can take longer than state_timeout to match the wrench publishers: the
    # watchdog's outputs then, between states, must be there in both, as many
    count_between = lambda path: sum(t not in state_times for t, _ in read(path, "/feedforward/torques"))  # noqa: E731
    assert count_between(recording) == count_between(out)
    for key, node_msg in recorded.items():
        np.testing.assert_allclose(replayed[key].effort, node_msg.effort, rtol=0, atol=1e-9)
        np.testing.assert_allclose(replayed[key].velocity, node_msg.velocity, rtol=0, atol=1e-12)


def test_replay_reproduces_the_node_when_estimates_are_implausible(tmp_path):
    """Issue 17 point 7 through the recording: states without velocity whose positions step (the
    estimated q̇ above the limit) and legal velocities that flip (q̈̂ above it): the node sends its
    compensation at rest for those cycles, and replay reproduces every command."""
    recording = tmp_path / "estimates.mcap"
    ros = InProcess(record_path=str(recording), mode="compensation", compensation_coriolis=1.0,
                    compensation_inertia=1.0, acceleration_cutoff_hz=40.0, state_timeout=1.0)
    peer = ros.peer
    rng = np.random.default_rng(5)
    q = rng.uniform(-0.2, 0.2, 12)
    limit = DEVICE.velocity_limit
    for k in range(60):
        step = 0.15 if k % 7 == 3 else 0.0
        q = q + rng.uniform(-0.002, 0.002, 12) + step
        q = np.clip(q, DEVICE.position_limits[:, 0] + 0.1, DEVICE.position_limits[:, 1] - 0.1)
        qd = None if k % 2 else (limit if k % 4 == 0 else -limit) * 0.99
        before = len(peer.torques)
        peer.state_pub.publish(joint_state(NAMES, q, qd))
        assert peer.spin_until(lambda: len(peer.torques) > before, timeout=5)
        peer.spin_for(0.002)
    implausible = ros.ff.controller.counters.implausible_estimates
    ros.close()
    assert implausible > 10, implausible
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--mode", "compensation", "--gains", "1", "0", "1", "1",
                        "--acceleration-cutoff-hz", "40", "--state-timeout", "1.0", "--mcap", str(out),
                        "--no-progress"]) == 0
    state_times = {t for t, _ in read(recording, "/joint_states")}
    recorded = {(m.header.stamp.sec, m.header.stamp.nanosec): m for t, m in read(recording, "/feedforward/torques")
                if t in state_times}
    replayed = {(m.header.stamp.sec, m.header.stamp.nanosec): m for t, m in read(out, "/feedforward/torques")
                if t in state_times}  # (and the zero of the node's exit, after the last state)
    assert len(recorded) >= 60 and set(recorded) == set(replayed)
    for key, node_msg in recorded.items():
        np.testing.assert_allclose(replayed[key].effort, node_msg.effort, rtol=0, atol=1e-9)
        np.testing.assert_allclose(replayed[key].velocity, node_msg.velocity, rtol=0, atol=1e-12)


def _foreign_bag(tmp_path, storage, rng):
    """A bag as another tool writes it: rosbags' Writer, JointStates and a streaming setpoint."""
    path = tmp_path / f"foreign_{storage.name.lower()}"
    JointState, Header, Time = (STORE.types[t] for t in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header",
                                                         "builtin_interfaces/msg/Time"))
    Trajectory, Point, Duration = (STORE.types[t] for t in ("trajectory_msgs/msg/JointTrajectory",
                                                            "trajectory_msgs/msg/JointTrajectoryPoint",
                                                            "builtin_interfaces/msg/Duration"))
    q_d, qd_d, qdd_d = rng.uniform(-0.5, 0.5, (3, 12))
    states = rng.uniform(-0.7, 0.7, (2, 40, 12)) * np.where(np.arange(12) % 6 == 2, 0.5, 1.0)  # prismatic ≤ 0.35 m
    with Writer(path, version=9, storage_plugin=storage) as writer:
        js = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=STORE)
        tr = writer.add_connection("/feedforward/joint_trajectory", "trajectory_msgs/msg/JointTrajectory",
                                   typestore=STORE)
        t0 = 1_700_000_000_000_000_000
        order = rng.permutation(12)
        for k in range(40):
            t = t0 + k * 5_000_000
            if k == 10:
                point = Point(positions=q_d, velocities=qd_d, accelerations=qdd_d, effort=np.empty(0),
                              time_from_start=Duration(sec=0, nanosec=0))
                msg = Trajectory(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), joint_names=NAMES,
                                 points=[point])
                writer.write(tr, t - 1, STORE.serialize_cdr(msg, "trajectory_msgs/msg/JointTrajectory"))
            msg = JointState(header=Header(stamp=Time(sec=k, nanosec=0), frame_id=""), name=[NAMES[i] for i in order],
                             position=states[0, k, order], velocity=states[1, k, order], effort=np.empty(0))
            writer.write(js, t, STORE.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    return path, states, (q_d, qd_d, qdd_d)


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
@pytest.mark.parametrize("bare", [False, True])
def test_bag_written_by_rosbags_replays_correctly(tmp_path, storage, bare):
    rng = np.random.default_rng(3)
    path, states, (q_d, qd_d, qdd_d) = _foreign_bag(tmp_path, storage, rng)
    target = next(path.glob("*.mcap" if storage == StoragePlugin.MCAP else "*.db3")) if bare else path
    csv = tmp_path / "out.csv"
    assert replay_main([str(target), *MODEL, "--state-source", "measured", "--setpoint-timeout", "1.0",
                        "--csv", str(csv), "--no-progress"]) == 0
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert table.shape == (40, 1 + 48)
    q, qd = states
    expected = np.vstack([DEVICE.gravity_forces(q[:10]),  # before the setpoint
                          DEVICE.inverse_dynamics(q[10:], qd[10:], np.broadcast_to(qdd_d, (30, 12)))])
    np.testing.assert_allclose(table[:, 1:13], expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(table[:, 13:25], q, rtol=0, atol=1e-9)
    limit = DEVICE.effort_limit  # the commands the robot received: the node's policy, in replay too
    np.testing.assert_allclose(table[:, 37:49], np.clip(expected, -limit, limit), rtol=0, atol=1e-9)


def test_chunk_size_does_not_change_the_result(tmp_path):
    rng = np.random.default_rng(4)
    path, _, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, rng)
    outs = []
    for chunk in (3, 100_000):
        csv = tmp_path / f"chunk_{chunk}.csv"
        assert replay_main([str(path), *MODEL, "--chunk", str(chunk), "--csv", str(csv), "--no-progress"]) == 0
        outs.append(np.loadtxt(csv, delimiter=",", skiprows=1))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_plot_is_a_png_with_one_panel_per_joint_and_marked_extremes(tmp_path, capsys):
    rng = np.random.default_rng(5)
    path, _, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, rng)
    png = tmp_path / "torques.png"
    assert replay_main([str(path), *MODEL, "--plot", str(png), "--no-progress"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(png)
    assert image.shape[0] > 300 and image.shape[1] > 300
    stats = TorqueStatistics(NAMES, DEVICE.effort_limit)
    stamps = np.arange(100) * 10**7
    effort = rng.normal(size=(100, 12))
    stats.add(stamps, effort)
    plot = TorquePlot(NAMES, DEVICE.effort_limit, 0, stamps[-1])
    plot.add(stamps, effort)
    fig = plot.figure(stats)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 12
    assert all(any("max" in t.get_text() for t in ax.texts) and any("min" in t.get_text() for t in ax.texts)
               for ax in panels)
    out = capsys.readouterr().out
    assert "left_joint_1" in out and "RMS" in out and "at limit" in out


def test_statistics_over_chunks_equal_whole_arrays():
    rng = np.random.default_rng(6)
    stamps = np.sort(rng.integers(0, 10**10, 1000))
    effort = rng.normal(size=(1000, 3)) * 10
    limits = np.array([5.0, np.inf, 15.0])
    stats = TorqueStatistics(["a", "b", "c"], limits)
    for start in range(0, 1000, 128):
        stats.add(stamps[start:start + 128], effort[start:start + 128])
    np.testing.assert_array_equal(stats.max, effort.max(0))
    np.testing.assert_array_equal(stats.t_min, stamps[effort.argmin(0)])
    np.testing.assert_allclose(stats.rms, np.sqrt((effort ** 2).mean(0)))
    np.testing.assert_allclose(stats.share_at_limit, (np.abs(effort) >= limits).mean(0))


def test_the_table_has_units_and_room_for_long_joint_names():
    names = ["shoulder_pan_joint_of_a_long_arm", "slide"]
    stats = TorqueStatistics(names, np.array([50.0, np.inf]), ["N m", "N"])
    stats.add(np.array([0, 10**9]), np.array([[1.0, -2.0], [3.0, 4.0]]))
    head, rule, first, second = stats.table().splitlines()
    assert head.split()[:3] == ["joint", "unit", "min"] and len(rule) == len(head)
    assert first.startswith("shoulder_pan_joint_of_a_long_arm N m") and second.split()[:2] == ["slide", "N"]
    assert len(first) == len(second)  # the columns stay aligned


# --- bad input -------------------------------------------------------------------------------------------
def test_missing_bag_is_refused(tmp_path, capsys):
    assert replay_main([str(tmp_path / "nothing.mcap")]) == 2
    assert "no such file or directory" in capsys.readouterr().err


def test_bag_without_the_topic_lists_what_it_has(tmp_path, capsys):
    rng = np.random.default_rng(8)
    path, _, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, rng)
    assert replay_main([str(path), *MODEL, "--joint-states-topic", "/robot/joint_states"]) == 2
    err = capsys.readouterr().err
    assert "no topic /robot/joint_states" in err and "/joint_states (sensor_msgs/msg/JointState)" in err


def test_joints_missing_from_the_model_are_named_and_model_suggested(capsys):
    bag = str(need_shared_bags() / "iiwa14_sim_effort_jointspace")
    assert replay_main([bag, "--no-progress", "--model", str(default_model_path())]) == 2
    err = capsys.readouterr().err  # refused before any state: the bag's own URDF has other joints (both named)
    assert "its joints ['left_joint_1'" in err and "are not those of the URDF on /robot_description" in err, err
    assert "'joint_a1'" in err, err


def test_a_bag_with_robot_description_replays_with_its_own_urdf_and_gravity_can_be_overridden(tmp_path, capsys):
    """No --model: the URDF on /robot_description is used (and said); gravity compensation is linear
    in g, so --gravity 0 0 -19.62 doubles every torque."""
    bag = str(need_shared_bags() / "iiwa14_sim_effort_jointspace")
    assert replay_main([bag, "--no-progress", "--csv", str(tmp_path / "own.csv")]) == 0
    out = capsys.readouterr().out
    assert "from the URDF on /robot_description in the bag" in out
    assert replay_main([bag, "--no-progress", "--csv", str(tmp_path / "heavy.csv"), "--gravity", "0", "0",
                        "-19.62"]) == 0
    assert "--gravity" in capsys.readouterr().out
    own, heavy = (np.loadtxt(tmp_path / f"{n}.csv", delimiter=",", skiprows=1) for n in ("own", "heavy"))
    effort = slice(1, 8)
    assert np.abs(own[:, effort]).max() > 1.0
    np.testing.assert_allclose(heavy[:, effort], 2.0 * own[:, effort], rtol=1e-12, atol=1e-12)
    velocity = slice(15, 22)  # the velocity the model used: 0 for gravity compensation
    assert not own[:, velocity].any()


def test_corrupt_file_is_refused(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    assert replay_main([str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err


def test_truncated_recording_reports_what_was_read_and_exits_non_zero(tmp_path, capsys):
    recording = tmp_path / "run.mcap"
    _record_session(recording, "setpoint")
    data = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    code = replay_main([str(cut), "--no-progress", "--csv", str(tmp_path / "cut.csv")])
    err = capsys.readouterr().err
    assert code in (1, 2) and str(cut) in err
    assert "truncated or corrupt" in err or "cannot open" in err
    assert "--recover FIXED.mcap" in err
    fixed = tmp_path / "fixed.mcap"
    assert replay_main([str(cut), "--recover", str(fixed)]) == 0
    assert "cut short" in capsys.readouterr().out
    assert replay_main([str(fixed), "--no-progress"]) == 0


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    rng = np.random.default_rng(9)
    path, _, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, rng)
    csv = tmp_path / "out.csv"
    csv.write_text("keep")
    assert replay_main([str(path), *MODEL, "--csv", str(csv)]) == 2
    assert csv.read_text() == "keep" and "not overwritten" in capsys.readouterr().err
    plot = tmp_path / "torques.png"
    plot.write_text("keep")  # every output, the plot too (it used to be overwritten silently)
    assert replay_main([str(path), *MODEL, "--plot", str(plot)]) == 2 and plot.read_text() == "keep"
    assert replay_main([str(path), *MODEL, "--csv", str(csv), "--plot", str(plot), "--force", "--no-progress"]) == 0
    assert csv.read_text().startswith("time_s,") and matplotlib.image.imread(plot).ndim == 3
    assert replay_main([str(path), *MODEL, "--mcap", str(path), "--force"]) == 2  # the input itself: never
    assert "is an input" in capsys.readouterr().err


def test_replay_commands_follow_torque_scale_and_clamp(tmp_path):
    rng = np.random.default_rng(5)
    path, states, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, rng)
    csv = tmp_path / "scaled.csv"
    assert replay_main([str(path), *MODEL, "--state-source", "measured", "--setpoint-timeout", "1.0", "--torque-scale", "2.0",
                        "--csv", str(csv), "--no-progress"]) == 0
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    limit = DEVICE.effort_limit
    np.testing.assert_allclose(table[:, 37:49], np.clip(2.0 * table[:, 1:13], -limit, limit), rtol=0, atol=1e-9)
    assert replay_main([str(path), *MODEL, "--torque-scale", "5.0", "--no-progress"]) == 2  # as the node: [0, 2]


def test_replay_applies_the_recorded_parameter_changes_at_the_cycle_the_node_did(tmp_path):
    """Issue 17 point 1: the node records its run-time parameters at start and every accepted set
    on /parameter_events; replay with no options applies them where the node did — a scale, a
    state_source, a mode change, a new filter cut-off (the estimator restarts) mid-run — and every command the node sent for a state is
    reproduced to 1e-9 (the replay engine's commands against the recorded ~/effort_commands)."""
    from rclpy.parameter import Parameter
    from lagrange_dynamics.codecs.bag import BagSource
    from lagrange_dynamics.replay.engine import ReplayCounts, ReplaySettings, replay_chunks

    recording = tmp_path / "changes.mcap"
    ros = InProcess(record_path=str(recording), setpoint_timeout=30.0, torque_scale=1.5, limit_margin=0.2)
    peer = ros.peer
    rng = np.random.default_rng(21)
    q, qd, qdd = rng.uniform(-0.4, 0.4, (3, 12))
    peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0], [q], [qd], [qdd]))
    peer.spin_for(0.2)

    def states(count):
        for _ in range(count):
            before = len(peer.torques)
            peer.state_pub.publish(joint_state(NAMES, q + rng.uniform(-0.01, 0.01, 12), rng.uniform(-0.2, 0.2, 12)))
            assert peer.spin_until(lambda: len(peer.torques) > before, timeout=5)

    states(5)
    for change in ([Parameter("torque_scale", value=0.5)], [Parameter("state_source", value="measured")],
                   [Parameter("mode", value="compensation"), Parameter("compensation_gravity", value=0.7)],
                   [Parameter("compensation_inertia", value=0.5), Parameter("acceleration_cutoff_hz", value=5.0)],
                   [Parameter("mode", value="bogus")]):  # refused: not recorded, not applied
        ros.ff.set_parameters_atomically(change)
        states(5)
    ros.close()
    counts = ReplayCounts()
    with BagSource(recording) as source:
        chunks = list(replay_chunks(source, ros.device, ReplaySettings(), counts))
    assert counts.parameter_changes == 5  # the start values and four accepted sets
    replayed = {int(t): c for chunk in chunks for t, c in zip(chunk.stamp_ns, chunk.command)}
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from mcap.reader import make_reader
    sent = {}
    with recording.open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages():
            if channel.topic == "/feedforward/effort_commands":
                sent[message.log_time] = list(deserialize_message(message.data, Float64MultiArray).data)
    state_times = {t for t, _ in read(recording, "/joint_states")}
    live = {t: c for t, c in sent.items() if t in state_times}
    assert len(live) >= 25 and set(live) <= set(replayed)
    for t, command in live.items():
        np.testing.assert_allclose(replayed[t], command, rtol=0, atol=1e-9)
    scales = [np.max(np.abs(c)) for c in live.values()]
    assert len(set(np.round(scales, 6))) > 3  # the changes did change the commands


def test_replay_zeroes_a_non_finite_torque_as_the_node_did(tmp_path):
    """Issue 17 point 9: where the model's P is not finite, the node sends zeros and its ~/torques
    carries zeros; replay's MCAP, CSV and statistics carry the same, never NaN or inf."""
    from test_safety_rules import unlimited_model_text
    model = tmp_path / "unlimited.yaml"
    model.write_text(unlimited_model_text())
    recording = tmp_path / "inf.mcap"
    ros = InProcess(record_path=str(recording), model_file=str(model), state_timeout=1.0)
    peer = ros.peer
    q = np.where(np.arange(12) % 6 == 2, 0.1, 0.3)
    for k in range(6):
        bad = q.copy()
        if k == 3:
            bad[2] = 1e308  # the prismatic joint far out: G(q) overflows
        before = len(peer.torques)
        peer.state_pub.publish(joint_state(NAMES, bad, np.zeros(12)))
        assert peer.spin_until(lambda: len(peer.torques) > before, timeout=5)
    non_finite = ros.ff.controller.counters.non_finite
    ros.close()
    assert non_finite == 1
    out, csv = tmp_path / "replayed.mcap", tmp_path / "replayed.csv"
    assert replay_main([str(recording), "--model", str(model), "--mcap", str(out), "--csv", str(csv),
                        "--no-progress"]) == 0
    recorded = {(m.header.stamp.sec, m.header.stamp.nanosec): m for _, m in read(recording, "/feedforward/torques")}
    replayed = {(m.header.stamp.sec, m.header.stamp.nanosec): m for _, m in read(out, "/feedforward/torques")}
    assert set(replayed) <= set(recorded) and len(replayed) >= 6
    for key, again in replayed.items():
        np.testing.assert_array_equal(again.effort, recorded[key].effort)  # zeros where the node sent zeros
    assert any(not np.any(m.effort) for m in replayed.values())
    text = csv.read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()


def test_replay_reconstructs_the_watchdogs_zero_commands_and_writes_the_commands(tmp_path):
    """Issue 17 point 9: where the states paused longer than state_timeout, the node's watchdog sent
    one zero command between two states; replay puts one there too (stamped when the node sent it:
    issue 27 item 8), counts it, and its MCAP carries ~/effort_commands: every command for a state
    equal to the node's to 1e-9, every watchdog zero a zero, its ~/torques row (the measured q, q̇)
    the node's."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from mcap.reader import make_reader
    recording = tmp_path / "pauses.mcap"
    ros = InProcess(record_path=str(recording), state_timeout=0.05, setpoint_timeout=30.0)
    peer = ros.peer
    rng = np.random.default_rng(4)
    q, qd, qdd = rng.uniform(-0.4, 0.4, (3, 12))
    peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0], [q], [qd], [qdd]))
    peer.spin_for(0.1)
    pauses = 3
    for pause in range(pauses):
        for _ in range(5):  # the last states before the last pause carry no velocity: the zero's row has q̇ 0
            peer.exchange(NAMES, q + rng.uniform(-0.01, 0.01, 12),
                          rng.uniform(-0.1, 0.1, 12) if pause < pauses - 1 else None)
        peer.spin_for(0.25)  # longer than state_timeout: the watchdog's zero
    peer.exchange(NAMES, q, np.zeros(12))
    peer.spin_for(0.02)  # the recording ends before this last state's deadline: no zero after it
    ros.close()
    sent = {}
    with recording.open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(topics=["/feedforward/effort_commands"]):
            sent[message.log_time] = list(deserialize_message(message.data, Float64MultiArray).data)
    state_times = sorted(t for t, _ in read(recording, "/joint_states"))
    exit_zero = {t for t, _ in read(recording, "/feedforward/stop_events")}  # close(): the zero of the way out
    watchdog = sorted(t for t in sent if t not in set(state_times) | exit_zero)
    assert len(watchdog) >= pauses and all(not any(sent[t]) for t in watchdog)  # + the harness's warm-up state
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--mcap", str(out), "--no-progress"]) == 0
    replayed = {t: list(m.data) for t, m in read(out, "/feedforward/effort_commands")}
    zeros = sorted(t for t in replayed if t not in set(state_times) | exit_zero)
    assert all(not any(replayed[t]) for t in exit_zero & set(replayed))
    assert len(zeros) == len(watchdog) and all(not any(replayed[t]) for t in zeros)
    for node_t, replay_t in zip(watchdog, zeros):
        before = max(t for t in state_times if t < node_t)
        assert before + 50_000_000 < replay_t == node_t, (before, replay_t, node_t)  # after the deadline, when sent
        print(f"watchdog zero: sent {(node_t - before) * 1e-6:.2f} ms after the last state, replayed at that time")
    node_rows = {t: m for t, m in read(recording, "/feedforward/torques") if t in set(watchdog)}
    replay_rows = {t: m for t, m in read(out, "/feedforward/torques") if t in set(zeros)}
    assert set(node_rows) == set(replay_rows) == set(watchdog)
    for t, m in node_rows.items():  # the zero's row: the measured q and q̇ (0.5 live and 0 in replay before)
        np.testing.assert_allclose(replay_rows[t].position, m.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(replay_rows[t].velocity, m.velocity, rtol=0, atol=1e-12)
        assert not any(m.effort) and not any(replay_rows[t].effort)
    for t in state_times:
        np.testing.assert_allclose(replayed[t], sent[t], rtol=0, atol=1e-9)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stopped_replay_ends_after_a_whole_chunk_and_every_output_holds_the_same_states(tmp_path, signum):
    """Ctrl-C or SIGTERM in the middle of a long replay: exit 128 + the signal, a line saying how far
    it got, the MCAP complete (summary and all) and the CSV holding the same states, a whole number
    of chunks, and neither the reading nor the writing process left running. Before, Ctrl-C ended it
    with a traceback (the CSV a chunk behind the MCAP, possibly cut mid-row) and SIGTERM silently."""
    import time
    from test_demo import descendants, running

    from lagrange_dynamics.codecs.joint_state_cdr import JointStateEncoder
    from lagrange_dynamics.recording.mcap_file import Ros2McapFile

    total, chunk = 300_000, 5_000
    bag, t0 = tmp_path / "long.mcap", 1_700_000_000_000_000_000
    encoder = JointStateEncoder(NAMES)
    with Ros2McapFile(bag) as writer:
        writer.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for first in range(0, total, 50_000):
            stamps = t0 + np.arange(first, first + 50_000) * 1_000_000
            q = 0.3 * np.sin(1e-3 * (stamps - t0)[:, None] * 1e-6 + np.arange(12))
            for stamp, data in zip(stamps.tolist(), encoder.encode(stamps, q, np.zeros_like(q), np.zeros_like(q))):
                writer.write("/joint_states", data, stamp, stamp)
    out, csv = tmp_path / "torques.mcap", tmp_path / "torques.csv"
    errors = (tmp_path / "stderr").open("w+")
    from pathlib import Path
    replay = subprocess.Popen([str(Path(sys.executable).parent / "lagrange-replay"), str(bag), *MODEL, "--state-source",
                               "measured", "--chunk", str(chunk), "--mcap", str(out), "--csv", str(csv),
                               "--no-progress"], stdout=subprocess.DEVNULL, stderr=errors)
    children: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        while not (csv.exists() and csv.stat().st_size > 100_000):  # a few chunks are in
            assert replay.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        children = descendants(replay.pid)
        replay.send_signal(signum)
        code = replay.wait(timeout=60)
    finally:
        if replay.poll() is None:
            replay.kill()
    errors.seek(0)
    stderr = errors.read()
    assert code == 128 + signum, stderr
    found = re.search(rf"stopped by {signal.Signals(signum).name} after (\d+) joint states", stderr)
    assert found, stderr
    states = int(found.group(1))
    assert 0 < states < total and states % chunk == 0, stderr
    assert sum(1 for _ in csv.open()) == 1 + states
    torques, commands = read(out, "/feedforward/torques"), read(out, "/feedforward/effort_commands")
    assert len(torques) == len(commands) == states
    assert [t for t, _ in torques] == (t0 + np.arange(states) * 1_000_000).tolist()
    deadline = time.monotonic() + 5
    while any(running(pid) for pid in children) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in children if running(pid)]


def test_a_timer_triggered_recording_replays_to_every_output_the_node_sent(tmp_path, capsys):
    """Issue 27 item 8: a ``trigger: timer`` node (a cycle per tick, each taking the newest state)
    records each cycle's time (``~/cycle_ticks``) and replay runs its cycles there through the
    node's own controller (replay/stepped.py): every ~/torques and ~/effort_commands message of
    the node, watchdog zeros and the zero of the way out included, stamp for stamp, to 1e-9.
    (It was refused by name before; the same recording without its ticks still is.)"""
    from mcap.reader import make_reader
    from mcap.writer import Writer as McapWriter
    recording = tmp_path / "timer.mcap"
    ros = InProcess(record_path=str(recording), trigger="timer", rate_hz=200.0, state_timeout=0.05,
                    setpoint_timeout=30.0)
    peer = ros.peer
    rng = np.random.default_rng(11)
    q, qd, qdd = rng.uniform(-0.4, 0.4, (3, 12))
    for k in range(60):
        if k == 20:  # a setpoint: the cycles between states sample it at their own times
            peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0, 0.4], [q, q * 0.5], [qd, qd * 0.5]))
        if k == 40:
            peer.spin_for(0.2)  # longer than state_timeout: the watchdog's zero, then skipped cycles
        peer.state_pub.publish(joint_state(NAMES, q + rng.uniform(-0.01, 0.01, 12),
                                           rng.uniform(-0.1, 0.1, 12) if k % 3 else None))
        peer.spin_for(0.012)
    ros.close()
    start = next(m for _, m in read(recording, "/parameter_events"))
    recorded = {p.name: p.value for p in start.changed_parameters}
    assert recorded["trigger"].string_value == "timer" and recorded["rate_hz"].double_value == 200.0
    ticks = read(recording, "/feedforward/cycle_ticks")
    node_torques = read(recording, "/feedforward/torques")
    node_commands = read(recording, "/feedforward/effort_commands")
    states = read(recording, "/joint_states")
    assert len(ticks) > len(states) >= 60 and len(node_torques) >= 60
    assert not {t for t, _ in node_torques} <= {t for t, _ in states}  # cycles between states: not one per state
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--mcap", str(out), "--no-progress",
                        "--state-timeout", "0.05", "--setpoint-timeout", "30"]) == 0
    for topic, node_rows in (("/feedforward/torques", node_torques), ("/feedforward/effort_commands", node_commands)):
        replayed = read(out, topic)
        assert [t for t, _ in replayed] == [t for t, _ in node_rows], topic
        for (_, a), (_, b) in zip(replayed, node_rows):
            for field in (("effort", "position", "velocity") if topic.endswith("torques") else ("data",)):
                np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=1e-9, err_msg=topic)
    zeros = [m for _, m in node_commands if not any(m.data)]
    assert len(zeros) >= 2  # the watchdog's in the pause, and the way out's
    # without its ticks (a recording made before they were): refused by name, not replayed wrong
    stripped = tmp_path / "no_ticks.mcap"
    with recording.open("rb") as source, stripped.open("wb") as sink:
        reader, writer = make_reader(source), McapWriter(sink)
        writer.start(profile="ros2", library="test")
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic.endswith("/cycle_ticks"):
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id], channel.metadata)
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()
    capsys.readouterr()
    assert replay_main([str(stripped), "--mcap", str(tmp_path / "out2.mcap"), "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "trigger 'timer'" in err and "cycle_ticks" in err, err


def test_a_bag_without_a_model_is_refused_naming_what_is_missing(tmp_path, capsys):
    """Issue 28, item 1: no default device in the place of the model a run used."""
    path, _, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, np.random.default_rng(3))
    assert replay_main([str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "the recording carries no model (no <node>/model, no /robot_description)" in err and "--model" in err, err
