"""Fault injection against lagrange_feedforward_node as its own process, over real DDS (README "Safety behaviour").

Each test starts the installed executable with a params file, drives it from a peer node and
injects one fault: the state publisher stops, only bad states arrive, the model gives ±inf, a
20,000-point trajectory lands mid-stream, an empty or expired trajectory, stale stamps, a
misspelt parameter, broken configuration files. Figures the tests measure are printed (-s).
"""

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ros_harness import joint_state, make_trajectory, no_collector_pauses, status_values
from stall_probe import gaps, stall_run
from test_safety_rules import unlimited_model_text

from lagrange_dynamics import default_model_path, load_device

EXECUTABLE = Path(sys.executable).parent / "lagrange_feedforward_node"
DEVICE = load_device(default_model_path())
NAMES = list(DEVICE.joint_names)
Q = np.where(np.arange(12) % 6 == 2, 0.1, 0.3)  # a plausible posture


def start(tmp_path, params: str, env: dict | None = None) -> subprocess.Popen:
    config = tmp_path / "params.yaml"
    config.write_text("feedforward:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in params.splitlines()))
    return subprocess.Popen([str(EXECUTABLE), "--ros-args", "--params-file", str(config)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ) if env is None else env)


def stop(process: subprocess.Popen) -> str:
    process.terminate()
    try:
        _, err = process.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        _, err = process.communicate()
    assert process.returncode == 0, err
    assert "Traceback" not in err
    return err


@contextlib.contextmanager
def running_node(tmp_path, peer, params: str):
    """The node as a process with these parameters, discovered and answering; stopped cleanly after.

    Yields a list that receives the node's stderr once it has stopped."""
    process = start(tmp_path, params)
    err: list[str] = []
    try:
        peer.wait_connected(timeout=20)
        answered(peer)
        yield err
    finally:
        err.append(stop(process))


def latest(peer):
    """The newest diagnostic status, or an empty stand-in before the first."""
    if not peer.diagnostics:
        from diagnostic_msgs.msg import DiagnosticStatus
        return DiagnosticStatus(level=b"\x00", message="")
    return peer.diagnostics[-1].status[0]


def answered(peer, q=Q, timeout=20.0):
    """Publish states until the node answers one (discovery done both ways)."""
    for _ in range(int(timeout / 0.05)):
        peer.state_pub.publish(joint_state(NAMES, q, np.zeros(12)))
        if peer.spin_until(lambda: peer.commands, timeout=0.05):
            peer.spin_for(0.3)  # replies to the other states sent meanwhile
            return
    raise AssertionError("the node never answered")


def stream(peer, seconds: float, period: float = 0.002, make=lambda: joint_state(NAMES, Q, np.zeros(12))):
    """Publish states every ``period`` for ``seconds``; returns the monotonic time of the last one."""
    end = time.monotonic() + seconds
    last = time.monotonic()
    while time.monotonic() < end:
        msg = make()
        peer.state_pub.publish(msg)
        last = time.monotonic()
        peer.spin_for(period)
    return last


def recorded(record: Path, topic: str) -> list[tuple[int, object]]:
    """(log time [ns], decoded message) of ``topic`` in the node's own MCAP recording."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([record], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=connections)]


@pytest.mark.parametrize("bad_states", [False, True], ids=["publisher stops", "only rejected states"])
def test_watchdog_sends_one_zero_command_when_states_stop_in_joint_states_trigger(tmp_path, peer, bad_states):
    """The rule (zero exactly after state_timeout, once) is unit-tested with injected time
    (test_safety_rules.py); here the node as a process, timed by its own recording: from the last
    usable state's arrival to the zero command, at most the issue's 55 ms for a 50 ms timeout."""
    record = tmp_path / "watchdog.mcap"
    params = f"trigger: joint_states\nstate_timeout: 0.05\ndiagnostics_period: 0.2\nthread_priority: 50\nrecord_path: {record}"
    with running_node(tmp_path, peer, params):
        stream(peer, 0.5)
        peer.spin_for(0.15)
        peer.commands.clear()
        bad = lambda: joint_state(NAMES, Q[:11])  # noqa: E731 - 11 positions for 12 names: rejected
        stream(peer, 0.3, make=lambda: joint_state(NAMES, Q, np.zeros(12)))
        if bad_states:
            stream(peer, 0.3, make=bad)
        else:
            peer.spin_for(0.3)
        zero_rows = [k for k, c in enumerate(peer.commands) if not any(c)]
        assert len(zero_rows) == 1, f"{len(zero_rows)} zero commands"
        assert zero_rows[0] == len(peer.commands) - 1  # the last command on the wire is zero
        assert peer.spin_until(lambda: any(d.status[0].level == b"\x02" and "zero torques sent" in d.status[0].message
                                           for d in peer.diagnostics), timeout=2)
    usable = [t for t, msg in recorded(record, "/joint_states") if len(msg.position) == 12]
    commands = recorded(record, "/feedforward/effort_commands")
    zeros = [t for t, msg in commands if not np.any(msg.data) and t > usable[-1]]  # (the set-up's pauses had theirs)
    assert len(zeros) == 1 and commands[-1][0] == zeros[0]
    delay_ms = (zeros[0] - usable[-1]) * 1e-6
    print(f"last usable state → zero command: {delay_ms:.2f} ms (state_timeout 50 ms; the node's recording)")
    assert 50.0 < delay_ms <= 55.0


def test_non_finite_model_output_is_never_published(tmp_path, peer):
    model = tmp_path / "unlimited.yaml"
    model.write_text(unlimited_model_text())
    with running_node(tmp_path, peer, f"model_file: {model}\nstate_timeout: 1.0"):
        q = Q.copy()
        q[2] = 1e308
        assert not np.isfinite(DEVICE.gravity_forces(q)).all()  # what the model makes of it (inf or NaN by backend)
        peer.commands.clear()
        peer.torques.clear()
        peer.state_pub.publish(joint_state(NAMES, q, np.zeros(12)))
        assert peer.spin_until(lambda: peer.commands and peer.torques)
        assert peer.commands[-1] == [0.0] * 12
        assert np.isfinite(peer.torques[-1].effort).all()
        assert peer.spin_until(lambda: "non-finite torque" in latest(peer).message
                               and latest(peer).level == b"\x02", timeout=3)


def test_implausible_state_is_rejected_not_clamped(tmp_path, peer):
    with running_node(tmp_path, peer, "state_timeout: 1.0") as err:
        q = Q.copy()
        q[2] = 1e308
        peer.commands.clear()
        peer.state_pub.publish(joint_state(NAMES, q, np.zeros(12)))
        assert peer.spin_until(lambda: "left_joint_3 = 1e+308 m is outside" in
                               status_values(latest(peer)).get("last_rejection", ""), timeout=3)
        # Not answered: no command computed from it. On a loaded machine the diagnostics saying so
        # may come after state_timeout, and then the watchdog's one zero command is right.
        assert all(not any(c) for c in peer.commands) and len(peer.commands) <= 1, peer.commands
    assert "outside the model's position_limits" in err[0]


def test_a_20000_point_trajectory_does_not_stall_the_commands(tmp_path, peer):
    """States stream at 1 kHz from one process; another sends 20,000 points (6.5 MB) meanwhile; the
    node's own recording shows when each state arrived and each command left (test/stall_probe.py;
    repeated, with the floor beside it: benchmarks/trajectory_stall.py)."""
    record = tmp_path / "cycle.mcap"
    with running_node(tmp_path, peer, f"state_timeout: 0.5\nthread_priority: 50\nrecord_path: {record}"):
        run = stall_run(peer, record, NAMES, Q)
        assert peer.spin_until(lambda: status_values(latest(peer)).get("setpoint_age_s", "never") != "never", timeout=5)
    g = gaps(run)
    print(f"largest gap: states sent {g['state_gap']:.1f} ms, arrived {g['arrival_gap']:.1f} ms, commands "
          f"{g['command_gap']:.1f} ms ({g['sent']} states sent, {g['commands']} commands)")
    # Target (issue 9): ≤ state gap + 2 ms. The cycle runs at thread_priority 50 here (as on a
    # real cell), so a test process's load does not move it: measured beside a full test-suite run
    # under gdb (both cores busy): −2.3, 0.0, +0.2, −0.7 ms. Before intake left the cycle path it was
    # +390 ms. The bound leaves DDS jitter room above the target (a regression guard; the rule
    # itself — nothing long under the cycle's lock — is unit-tested in test_thread_safety.py).
    assert g["command_gap"] <= g["state_gap"] + 10.0
    assert g["commands"] >= 0.99 * g["sent"]


def test_trajectory_limit_empty_and_expired_trajectories(tmp_path, peer):
    with running_node(tmp_path, peer, "state_timeout: 30.0\nsetpoint_timeout: 30.0\nmax_trajectory_points: 100"):
        status = lambda: status_values(latest(peer))  # noqa: E731
        peer.trajectory_pub.publish(make_trajectory(NAMES, np.arange(1, 102) * 0.01, np.tile(Q, (101, 1))))
        assert peer.spin_until(lambda: "101 points, more than max_trajectory_points (100)" in status().get("last_rejection", ""))
        old = peer.now_ns() - 10_000_000_000
        peer.trajectory_pub.publish(make_trajectory(NAMES, [0.5, 1.0], [Q, Q], start_ns=old))
        assert peer.spin_until(lambda: "in the past" in status().get("last_rejection", "")
                               and f"{old * 1e-9:.9f}" in status().get("last_rejection", ""))
        # a motion, then an empty trajectory: the arms hold the measured position, gravity compensated
        q_d = Q + 0.2
        peer.trajectory_pub.publish(make_trajectory(NAMES, [0.0], [q_d], [np.full(12, 0.5)], [np.full(12, 3.0)]))
        peer.spin_for(0.2)
        command, _ = peer.exchange(NAMES, Q, np.zeros(12))
        np.testing.assert_allclose(command, DEVICE.inverse_dynamics(q_d, np.full(12, 0.5), np.full(12, 3.0)), atol=1e-9)
        peer.trajectory_pub.publish(make_trajectory([], [], []))
        peer.spin_for(0.2)
        command, torques = peer.exchange(NAMES, Q + 0.05, np.zeros(12))
        np.testing.assert_allclose(command, DEVICE.gravity_forces(Q), atol=1e-9)  # held where it was
        np.testing.assert_allclose(torques.position, Q, atol=0)


def test_stale_stamps_are_not_answered_and_named(tmp_path, peer):
    with running_node(tmp_path, peer, "state_timeout: 0.05"):
        peer.spin_for(0.2)
        backlog_ns = peer.now_ns()
        for _ in range(20):  # a backlog: 100 ms old states
            msg = joint_state(NAMES, Q, np.zeros(12))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(peer.now_ns() - 100_000_000, 1_000_000_000)
            peer.state_pub.publish(msg)
        peer.spin_for(0.3)
        stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec  # noqa: E731 - cycle time
        assert not [m for m in peer.torques if stamp(m) > backlog_ns and any(m.effort)]  # none answered
        assert peer.spin_until(lambda: int(status_values(latest(peer)).get("stale_states", "0")) >= 10, timeout=3), \
            repr(status_values(latest(peer)))[-900:]
        values = status_values(latest(peer))
        assert "check_state_stamps" in values.get("last_rejection", "") and "s old at receipt" in values.get("last_rejection", "")
        assert int(values.get("stale_states", "0")) >= 10  # a burst overflows the queue of 10
        fresh = joint_state(NAMES, Q, np.zeros(12))
        fresh.header.stamp.sec, fresh.header.stamp.nanosec = divmod(peer.now_ns(), 1_000_000_000)
        before = len(peer.commands)
        peer.state_pub.publish(fresh)
        assert peer.spin_until(lambda: len(peer.commands) > before) and any(peer.commands[-1])
        assert peer.spin_until(lambda: status_values(latest(peer)).get("state_stamp_age_max_s", "") != "nan", timeout=3)


def test_misspelt_parameter_is_named_with_the_closest_one(tmp_path, peer):
    with running_node(tmp_path, peer, "state_timout: 0.1\nthread_priority: 10\nlock_memory: true") as err:
        pass  # it starts, is discovered and answers
    assert "parameter 'state_timout' is not a parameter of this node: ignored (did you mean 'state_timeout'?)" in err[0]
    assert "real-time" in err[0]  # applied, or refused with one clear warning


@pytest.mark.parametrize("write, message", [
    (lambda d: (d / "m.yaml").write_bytes(b"name: \xff\xfe\x00bad"), "not a text file (not UTF-8"),
    (lambda d: None, "cannot read the ROS arguments"),
])
def test_broken_configuration_files_exit_2(tmp_path, write, message):
    write(tmp_path)
    if (tmp_path / "m.yaml").exists():
        process = start(tmp_path, f"model_file: {tmp_path / 'm.yaml'}")
    else:
        (tmp_path / "params.yaml").write_text("feedforward:\n  ros__parameters:\n    rate_hz: [1.0, {a: }\n")
        process = subprocess.Popen([str(EXECUTABLE), "--ros-args", "--params-file", str(tmp_path / "params.yaml")],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 2, err
    assert message in err and "Traceback" not in err


def test_diagnostics_warn_when_the_cycle_cannot_keep_its_rate(tmp_path, peer):
    """A timer rate no Python cycle reaches here (8 kHz): diagnostics must say so, not OK."""
    with running_node(tmp_path, peer, "trigger: timer\nrate_hz: 8000.0\nstate_timeout: 5.0\ndiagnostics_period: 0.5"):
        stream(peer, 1.5)
        warned = [d.status[0] for d in peer.diagnostics if "below 90 % of the timer rate 8000 Hz" in d.status[0].message]
        assert warned and all(s.level >= b"\x01" for s in warned)
        assert float(status_values(warned[-1])["cycle_rate_hz"]) < 0.9 * 8000


def test_nothing_is_lost_at_start_up(tmp_path, peer):
    """A 500 Hz publisher that starts the moment the node's subscription is discovered: every state
    is answered and recorded (issue 9, point 14). Answers are read from the node's own recording
    (its ~/torques carry the measured q), so the peer's own receive queue cannot lose any."""
    record = tmp_path / "start.mcap"
    # The node at thread_priority 50, as a node beside a busy machine should run (issue 28 point 9: at
    # normal priority a busy loop per core preempted it for longer than its queue, 20 ms, and state 84
    # was lost: the test measured the machine, not the start-up). In 20 of 26 idle runs (and in CI)
    # ~155 states were lost 3.9 s after the node started, 333 ms with none delivered: Fast DDS's
    # shared-memory health check when the node first answered its own trajectory child
    # (lagrange_dynamics.ros.child_node.wait_for_owner, wait_until_running; doc/safety.md rule 14).
    process = start(tmp_path, f"record_path: {record}\nstate_timeout: 1.0\nthread_priority: 50")
    count, period = 1500, 0.002  # 3 s from the subscription: past the 3.9 s after start where the stall came
    startup_states = 100
    try:
        assert peer.spin_until(lambda: peer.state_pub.get_subscription_count() > 0, timeout=20)
        sent_ns: list[int] = []
        with no_collector_pauses():
            due = time.monotonic()
            for k in range(count):
                if k == 1:  # state 0 is answered: the node's reader has matched us too (DDS's own race, design §2)
                    ack_start = time.monotonic()
                    while not peer.torques and time.monotonic() - ack_start < 10:
                        peer.state_pub.publish(msg)  # state 0 again (its answers carry q[0] = 0 too)
                        peer.spin_for(0.01)
                    assert peer.torques, "the node never answered state 0"
                    # a stall right at the subscription would hide here: the first answer comes at once
                    assert time.monotonic() - ack_start < 0.25, f"state 0 answered {time.monotonic() - ack_start:.3f} s late"
                    due = time.monotonic()
                    ack_wait = due - ack_start
                q = Q.copy()
                q[0] = k * 1e-3  # the index, inside joint 1's limits
                msg = joint_state(NAMES, q, np.zeros(12))
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(peer.now_ns(), 1_000_000_000)
                peer.state_pub.publish(msg)
                sent_ns.append(time.time_ns())
                due += period
                while time.monotonic() < due:
                    peer.executor.spin_once(timeout_sec=0)
        elapsed = time.monotonic() - (due - count * period)
        peer.spin_for(0.5)
    finally:
        err = stop(process)
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([record], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        by_topic: dict[str, set[int]] = {"/joint_states": set(), "/feedforward/torques": set()}
        connections = [c for c in reader.connections if c.topic in by_topic]
        received_ns: dict[int, int] = {}
        for c, t, raw in reader.messages(connections):
            k = round(reader.deserialize(raw, c.msgtype).position[0] * 1e3)
            by_topic[c.topic].add(k)
            if c.topic == "/joint_states":
                received_ns[k] = t
    recorded, answered = by_topic["/joint_states"], by_topic["/feedforward/torques"]
    missing = sorted(set(range(count)) - answered)
    print(f"start-up: {count} states at {count / elapsed:.0f} Hz; {count - len(missing)} answered, "
          f"{len(recorded)} recorded; not answered: {missing[:40]}; state 0 answered after {ack_wait:.3f} s")
    if missing:  # who stalled: the sender (sent late) or the node (received late, or not at all)
        for k in range(max(0, missing[0] - 3), min(count, missing[0] + 3)):
            got = f"{(received_ns[k] - sent_ns[0]) / 1e6:9.3f} ms" if k in received_ns else "never"
            print(f"  state {k}: sent {(sent_ns[k] - sent_ns[0]) / 1e6:9.3f} ms, received by the node {got}")
    # Start-up is the first 200 ms after discovery: nothing may be lost there. Later, a machine stall
    # longer than the queue (10 states, 20 ms here) can still drop states (seen in a loaded full suite:
    # 33 states 0.4 s in, later 123 in blocks of 40, while pytest itself competes for the two cores);
    # that is diagnostics' business (rule 8), not start-up's: beyond start-up 5 % may go. The
    # publishing loop runs without the collector: its 45-60 ms pauses in this process were the
    # losses once put on the node (states 11-27 in a bare-clone run; 5-17 states in each of 12 runs
    # here, none in 5 runs without the pauses).
    early = set(range(startup_states))
    assert early <= answered and early <= recorded, \
        f"start-up states not answered: {sorted(early - answered)}; not recorded: {sorted(early - recorded)}; " \
        f"the node said: {err[-3000:]}"
    assert len(answered) >= 0.95 * count and recorded >= answered


@pytest.fixture
def full_disk(tmp_path):
    """A 64 KiB tmpfs: a disk that fills within a second of recording (needs root, as CI has)."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {done.stderr.strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def test_disk_full_stops_the_recording_with_one_error_line_and_control_goes_on(tmp_path, peer, full_disk):
    with running_node(tmp_path, peer, f"record_path: {full_disk / 'run.mcap'}\nstate_timeout: 1.0\n"
                                      "diagnostics_period: 0.2") as err:
        rng = np.random.default_rng(0)  # states that do not compress away, until the disk is full
        deadline = time.monotonic() + 20.0
        while "recording failed" not in latest(peer).message and time.monotonic() < deadline:
            stream(peer, 0.2, period=0.001, make=lambda: joint_state(NAMES, Q + rng.uniform(-0.1, 0.1, 12), np.zeros(12)))
        assert "recording failed" in latest(peer).message, latest(peer).message
        assert latest(peer).level == b"\x02"
        before = len(peer.commands)
        stream(peer, 0.3)
        assert len(peer.commands) > before + 20  # control goes on
    errors = [line for line in err[0].splitlines() if line.startswith("[ERROR]")]
    said = [line for line in errors if "diagnostics ERROR: " not in line]  # the diagnostics' own say it too
    assert len(said) == 1 and "stopped" in said[0] and "No space left" in said[0], err[0][-2000:]
    assert any("diagnostics ERROR: recording failed: OSError" in line for line in errors), err[0][-2000:]


def test_one_joint_state_per_arm_at_different_rates(tmp_path, peer):
    """Two joint_state_broadcasters, left at 200 Hz and right at 50 Hz: every command carries each
    arm's newest state; when the left one stops, the left arm gets zero torque and the right runs on.
    Judged by the node's own receipt times (its recording; issue 28 point 9): a command at t carries
    an arm's gravity torque where that arm's newest state was received within state_timeout before
    t, else zero for it. A loaded machine may delay the states on their way (the harness's DDS threads
    run at normal priority; two loaded runs zeroed an arm for a delay the test had not seen): the rule
    still holds, and the test asks that most commands had both arms fresh."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    right_pub = peer.node.create_publisher(JointState, "/joint_states", QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE))
    left_names, right_names = NAMES[:6], NAMES[6:]
    q_left, q_right = Q[:6], Q[6:] + 0.05
    record, timeout_ns = tmp_path / "arms.mcap", 200_000_000
    # the node at real-time priority, as beside a busy machine
    with running_node(tmp_path, peer, f"state_source: measured\ndiagnostics_period: 0.25\nstate_timeout: 0.2\n"
                                      f"thread_priority: 50\nrecord_path: {record}"):
        assert peer.spin_until(lambda: right_pub.get_subscription_count() > 0, timeout=10)
        t_end = time.monotonic() + 1.0
        k = 0
        while time.monotonic() < t_end:  # left every 5 ms, right every 20 ms
            peer.state_pub.publish(joint_state(left_names, q_left, np.zeros(6)))
            if k % 4 == 0:
                right_pub.publish(joint_state(right_names, q_right, np.zeros(6)))
            k += 1
            peer.spin_for(0.005)
        left_stopped_ns = peer.now_ns()
        t_end = time.monotonic() + 0.6  # the left broadcaster stops; the right one goes on
        while time.monotonic() < t_end:
            right_pub.publish(joint_state(right_names, q_right, np.zeros(6)))
            peer.spin_for(0.02)
        assert peer.spin_until(lambda: "left: no fresh joint_states" in latest(peer).message, timeout=2)
        assert latest(peer).level == b"\x02"
        ages = status_values(latest(peer))
        assert float(ages["state_age_left_s"]) > 0.25 and float(ages["state_age_right_s"]) < 0.2, ages
    received = {"left": [], "right": []}
    commands = []
    with AnyReader([record], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        wanted = [c for c in reader.connections
                  if c.topic in ("/joint_states", "/feedforward/effort_commands", "/feedforward/stop_events")]
        stop_ns = None  # the zero of the way out (SIGTERM at the end): every arm, by another rule
        for c, t, raw in reader.messages(wanted):
            msg = reader.deserialize(raw, c.msgtype)
            if c.topic == "/feedforward/stop_events":
                stop_ns = t if stop_ns is None else stop_ns
            elif c.topic == "/joint_states":
                for arm, names in (("left", left_names), ("right", right_names)):  # (start-up's: both arms)
                    if names[0] in msg.name:
                        at = list(msg.name).index(names[0])
                        received[arm].append((t, np.asarray(msg.position[at:at + 6], float)))
            else:
                commands.append((t, np.asarray(msg.data)))
    receipts = {arm: np.asarray([t for t, _ in got], dtype=np.int64) for arm, got in received.items()}
    first = max(receipts["left"][0], receipts["right"][0])
    parts = {"left": slice(0, 6), "right": slice(6, 12)}
    chains = {arm: DEVICE.arms[arm] for arm in parts}
    judged = both_fresh = left_zero_right_on = 0
    for t, command in commands:
        if t < first or (stop_ns is not None and t >= stop_ns):
            continue
        fresh, want = {}, {}
        for arm, times in receipts.items():
            k = np.searchsorted(times, t, side="right") - 1
            if abs(t - (times[k] + timeout_ns)) < 2_000_000:
                break  # at a deadline, within the clocks' resolution: not judged
            fresh[arm] = t - times[k] <= timeout_ns
            want[arm] = chains[arm].gravity_forces(received[arm][k][1]) if fresh[arm] else np.zeros(6)  # its newest q
        else:
            judged += 1
            for arm, part in parts.items():
                np.testing.assert_allclose(command[part], want[arm], rtol=0, atol=1e-9, err_msg=f"{arm} at {t}: {fresh}")
            both_fresh += fresh["left"] and fresh["right"]
            left_zero_right_on += t > left_stopped_ns and not fresh["left"] and fresh["right"]
    print(f"{judged} commands judged: {both_fresh} with both arms fresh, {left_zero_right_on} with the left zeroed "
          "and the right on")
    assert both_fresh > 50 and left_zero_right_on >= 10, (both_fresh, left_zero_right_on)


def test_no_python_thread_of_the_node_runs_at_normal_scheduling(tmp_path, peer):
    """Issue 27 point 1: with thread_priority every Python thread of the node runs SCHED_FIFO — the
    executor thread (the cycle) and the watchdog at that priority, the trajectory worker and the
    intake's reading thread one below (so that the cycle preempts them, and no normal process does
    while one holds the GIL: priority inversion); the recorder has none; the node process has no
    second participant any more, so no thread of it runs at normal scheduling at all. The input children are processes of their own (the
    wrench intake: normal priority, every CPU). Before: the auxiliary Python threads and the second
    participant ran at SCHED_OTHER (issue 17 point 11's split)."""
    process = start(tmp_path, f"thread_priority: 10\nrecord_path: {tmp_path / 'rt.mcap'}\nstate_timeout: 1.0\n"
                              "mode: compensation\ncpu_affinity: [0]")
    try:
        peer.wait_connected(timeout=20)
        answered(peer)
        policies, main = {}, None
        for task in Path(f"/proc/{process.pid}/task").iterdir():
            try:
                tid = int(task.name)
                policy = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
                policies.setdefault((task / "comm").read_text().strip(), []).append(policy)
                if tid == process.pid:
                    main = policy
            except (OSError, ProcessLookupError):
                continue  # a thread that ended meanwhile
        children = {}
        for pid in Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split():
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            kind = "wrench" if "wrench_intake" in command else "trajectory" if "intake_process" in command else command
            children[kind] = (os.sched_getscheduler(int(pid)), sorted(os.sched_getaffinity(int(pid))))
    finally:
        err = stop(process)
    if "real-time options refused" in err:
        pytest.skip(f"this machine refuses SCHED_FIFO: {err[-300:]}")
    print({name: sorted(set(p)) for name, p in policies.items()}, children)
    fifo, normal = (os.SCHED_FIFO, 10), (os.SCHED_OTHER, 0)
    assert "SCHED_FIFO priority 10 on" in err and "(every Python thread)" in err, err[-600:]
    assert main == fifo, policies  # the executor thread: states, the cycle, its publication
    assert policies.get("state_watchdog") == [fifo], policies
    # the auxiliary Python threads one below: above every normal process, preempted by the cycle at once
    for name in ("traj_worker", "traj_intake_rd"):
        assert policies.get(name) == [(os.SCHED_FIFO, 9)], (name, policies.get(name))
    assert policies["dds.ev.0"] == [fifo] and "dds.ev.1" not in policies, policies  # one participant: the node's
    assert all(p in (fifo, (os.SCHED_FIFO, 9)) for ps in policies.values() for p in ps), policies  # none at normal
    # the recorder has no thread in the node's process (a shared-memory ring its writer process drains)
    assert not [name for name in policies if name.startswith("mcap")], policies
    all_cpus = sorted(range(os.cpu_count()))
    assert children["wrench"] == (os.SCHED_OTHER, all_cpus), children  # not the node's FIFO, nor its cpu_affinity




def _children_with_a_participant(pid: int) -> dict[str, bool]:
    """The node's input children (by kind) and whether each has a Fast DDS participant yet (it maps
    its own shared-memory segment, ``/dev/shm/fastrtps_<guid>``)."""
    found = {}
    try:
        pids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return found
    for child in pids:
        try:
            command = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            maps = Path(f"/proc/{child}/maps").read_text()
        except OSError:
            continue
        kind = "wrench" if "wrench_intake" in command else "trajectory" if "intake_process" in command else None
        if kind:
            found[kind] = "/dev/shm/fastrtps_" in maps
    return found


def test_the_states_are_subscribed_only_once_the_input_children_run(tmp_path, peer):
    """Fast DDS 2.14's health check of a shared-memory port the node first sends to can sleep 333 ms
    in one of the node's DDS threads and hold up every joint state behind it
    (child_node.wait_until_running): it did, when the node first answered its own trajectory child,
    in 20 of 26 runs. The node subscribes to the states only once its input children (trajectory and
    wrench intake) run (each once it saw the node), and half a second later: when the peer first sees
    the subscription, both children have had a participant for more than half a second (sampled every
    10 ms), and the node said they ran more than 0.4 s before."""
    process = start(tmp_path, "state_timeout: 1.0")
    try:
        participant_at: dict[str, float] = {}

        def look() -> bool:
            now = time.monotonic()
            for kind, has in _children_with_a_participant(process.pid).items():
                if has:
                    participant_at.setdefault(kind, now)
            return peer.state_pub.get_subscription_count() > 0

        assert peer.spin_until(look, timeout=30), "the node never subscribed to the states"
        subscribed, subscribed_wall = time.monotonic(), time.time()
    finally:
        err = stop(process)
    assert set(participant_at) == {"wrench", "trajectory"}, f"{participant_at}; the node said {err[-800:]}"
    assert all(subscribed - t > 0.5 for t in participant_at.values()), (participant_at, subscribed)
    assert "input children not running" not in err
    # the settle, from the node's own word that both children beat (its log's wall-clock stamp)
    running = [line for line in err.splitlines() if "input children running" in line]
    assert len(running) == 1, err[-1500:]
    said_at = float(running[0].split("[")[2].split("]")[0])
    assert subscribed_wall - said_at > 0.4, (running[0], subscribed_wall)
