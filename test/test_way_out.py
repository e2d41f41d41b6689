"""On every way out the motors are left at zero, and deadlines keep to a steady clock (issue 27, points 3 and 4).

A ForwardCommandController holds the last command it got forever: the node, stopped by SIGINT (what
``ros2 launch`` sends) or SIGTERM while states flow, publishes one zero command on its way out, and
a cycle that fails publishes one too (ERROR). Each is recorded with its reason on ``~/stop_events``,
and replay sends the same zero there. ``use_sim_time`` is fixed at start: set at run time it used
to be accepted, the clock read 0 and the watchdog's zero never came.
"""

import signal
import subprocess
import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from ros_harness import InProcess, joint_state
from test_safety_process import NAMES, Q, answered, recorded, start

from lagrange_dynamics.replay.cli import main as replay_main


def _replayed_commands(recording, out) -> dict[int, list[float]]:
    assert replay_main([str(recording), "--mcap", str(out), "--no-progress"]) == 0
    return {t: list(m.data) for t, m in recorded(out, "/feedforward/effort_commands")}


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_node_stopped_while_states_flow_leaves_the_motors_at_zero_and_replay_sends_the_same(tmp_path, peer, signum):
    record = tmp_path / "way_out.mcap"
    process = start(tmp_path, f"trigger: joint_states\nstate_timeout: 0.5\nrecord_path: {record}")
    try:
        peer.wait_connected(timeout=20)
        answered(peer)
        q = Q + 0.05
        for _ in range(50):
            peer.state_pub.publish(joint_state(NAMES, q, np.zeros(12)))
            peer.spin_for(0.004)
        assert any(peer.commands[-1]), "the node answered with gravity torques"
        process.send_signal(signum)
        # states go on flowing while the node stops: none may be answered after its zero
        deadline = time.monotonic() + 10.0
        while process.poll() is None and time.monotonic() < deadline:
            peer.state_pub.publish(joint_state(NAMES, q, np.zeros(12)))
            peer.spin_for(0.004)
        _, err = process.communicate(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    peer.spin_for(0.3)
    assert process.returncode == 0, err
    assert "Traceback" not in err
    assert not any(peer.commands[-1]), f"last command on the wire: {peer.commands[-1]}"
    assert sum(not any(c) for c in peer.commands) == 1, "one zero command, the last"
    assert f"{signum.name}: zero torques sent" in err
    events = recorded(record, "/feedforward/stop_events")
    assert [m.data for _, m in events] == [signum.name]
    sent = {t: list(m.data) for t, m in recorded(record, "/feedforward/effort_commands")}
    last = max(sent)
    assert last == events[0][0] and not any(sent[last])  # the zero, at the stop event's time
    replayed = _replayed_commands(record, tmp_path / "replayed.mcap")
    assert sorted(replayed) == sorted(sent)
    for t, command in sent.items():
        np.testing.assert_allclose(replayed[t], command, rtol=0, atol=1e-9)


def test_a_failed_cycle_sends_a_zero_command_with_error(tmp_path):
    """The fault injected: the cycle's own computation raises (a defect, not bad input)."""
    record = tmp_path / "failed.mcap"
    ros = InProcess(record_path=str(record), state_timeout=0.5, diagnostics_period=0.1)
    peer = ros.peer
    try:
        for _ in range(5):
            peer.exchange(ros.names, Q, np.zeros(12))
        assert any(peer.commands[-1])
        controller = ros.ff.controller
        real_cycle = controller.cycle

        def failing(now_ns):
            raise RuntimeError("injected fault")

        controller.cycle = failing
        count = len(peer.commands)
        peer.state_pub.publish(joint_state(ros.names, Q, np.zeros(12)))
        assert peer.spin_until(lambda: len(peer.commands) > count, timeout=5)
        assert not any(peer.commands[-1]), "the failed cycle's command is zero"
        assert peer.spin_until(lambda: any(d.status[0].level == b"\x02" and "cycle failed" in d.status[0].message
                                           and "zero torques sent" in d.status[0].message for d in peer.diagnostics))
        controller.cycle = real_cycle  # the next state is answered again
        command, _ = peer.exchange(ros.names, Q, np.zeros(12))
        assert any(command)
        stop_count = len(peer.commands)
    finally:
        ros.close()
    events = [m.data for _, m in recorded(record, "/feedforward/stop_events")]
    assert events[0] == "cycle failed: RuntimeError: injected fault" and events[-1] == "node closing"
    sent = {t: list(m.data) for t, m in recorded(record, "/feedforward/effort_commands")}
    assert len(sent) >= stop_count and not any(sent[max(sent)])  # closing: the last one is zero too
    failed_at = recorded(record, "/feedforward/stop_events")[0][0]
    assert not any(sent[failed_at]), "at the failed cycle's time: its zero, not a cycle's command"
    replayed = _replayed_commands(record, tmp_path / "replayed.mcap")
    assert sorted(replayed) == sorted(sent)  # the failed cycle's row is its zero in replay too
    for t, command in sent.items():
        np.testing.assert_allclose(replayed[t], command, rtol=0, atol=1e-9, err_msg=f"at {t - failed_at} ns from the failure; sent {[(k - failed_at, any(v)) for k, v in sorted(sent.items())]}")


def _bool(value: bool) -> ParameterValue:
    return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)


def test_use_sim_time_is_fixed_at_start_and_the_watchdog_keeps_its_deadline(tmp_path, peer):
    process = start(tmp_path, "trigger: joint_states\nstate_timeout: 0.05\ndiagnostics_period: 0.2")
    try:
        peer.wait_connected(timeout=20)
        answered(peer)
        client = peer.node.create_client(SetParameters, "/feedforward/set_parameters")
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(SetParameters.Request(parameters=[ParameterMsg(name="use_sim_time", value=_bool(True))]))
        assert peer.spin_until(future.done, timeout=10)
        result = future.result().results[0]
        assert not result.successful and "use_sim_time" in result.reason and "fixed at start" in result.reason
        for _ in range(20):
            peer.state_pub.publish(joint_state(NAMES, Q, np.zeros(12)))
            peer.spin_for(0.004)
        peer.spin_for(0.6)
        assert not any(peer.commands[-1]), "the watchdog's zero came: the clock still runs"
    finally:
        process.terminate()
        try:
            _, err = process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            _, err = process.communicate()
    # the log says what the node waits for, and the watchdog's zero at the level /diagnostics gave it (issue 28 point 8)
    assert "waiting for joint states on /joint_states" in err
    assert any("[ERROR]" in line and "zero torques sent" in line for line in err.splitlines()), err


def _clock_step_shim(tmp_path):
    """The shim (test/clock_step_shim.c) built here, and its step file (no step yet)."""
    import shutil
    import struct
    from pathlib import Path
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        pytest.skip("needs a C compiler to build test/clock_step_shim.c (a system clock the test can step)")
    library = tmp_path / "clock_step_shim.so"
    subprocess.run([compiler, "-shared", "-fPIC", "-O2", "-o", str(library),
                    str(Path(__file__).with_name("clock_step_shim.c")), "-ldl"], check=True, capture_output=True)
    step = tmp_path / "clock_step"
    step.write_bytes(struct.pack("<q", 0))
    return library, step


def test_a_step_of_the_system_clock_moves_no_deadline(tmp_path, peer):
    """The system clock of the node's process steps back an hour (an NTP step, ``date -s``) right after
    the states stop: the zero command still comes at state_timeout, and the diagnostics go on. With
    deadlines on the system clock the zero came an hour late."""
    import os
    import struct
    library, step = _clock_step_shim(tmp_path)
    env = {**os.environ, "LD_PRELOAD": str(library), "CLOCK_STEP_FILE": str(step)}
    process = start(tmp_path, "trigger: joint_states\nstate_timeout: 0.3\ndiagnostics_period: 0.2", env=env)
    try:
        peer.wait_connected(timeout=20)
        answered(peer)
        for _ in range(50):
            peer.state_pub.publish(joint_state(NAMES, Q, np.zeros(12)))
            peer.spin_for(0.004)
        last = time.monotonic()
        with step.open("r+b") as f:
            f.write(struct.pack("<q", -3600 * 10**9))
        peer.diagnostics.clear()
        count = len(peer.commands)
        assert peer.spin_until(lambda: len(peer.commands) > count and not any(peer.commands[-1]), timeout=3.0), \
            "no zero command after the states stopped and the clock stepped"
        delay = time.monotonic() - last
        assert peer.spin_until(lambda: len(peer.diagnostics) >= 3, timeout=3.0), "diagnostics stopped"
    finally:
        process.terminate()
        try:
            _, err = process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            _, err = process.communicate()
            raise AssertionError("the node did not stop within 10 s of SIGTERM after the clock step") from None
    assert process.returncode == 0, err[-2000:]  # and its way out did not hang on the stepped clock
    print(f"\nstates stop, the clock steps back 1 h -> zero command after {delay * 1e3:.0f} ms (state_timeout 300 ms)")
    assert 0.25 <= delay < 1.5  # (the last state left a few ms before `last`); a moved deadline: 0 or an hour


def test_a_signal_while_the_node_waits_for_its_children_stops_it_at_once(tmp_path):
    """The node waits for its input children before it subscribes to the states (child_node.wait_until_running);
    a child that dies meanwhile is said and restarted (its timer does not run yet: the wait polls it),
    and SIGINT then (ros2 launch's, which escalates to SIGKILL after 5 s) ends the node within a
    second, with no subscription made. Before: the node waited the full 15 s, the signal unheeded."""
    from pathlib import Path
    process = start(tmp_path, "state_timeout: 1.0")
    try:
        killed, deadline = None, time.monotonic() + 10
        while killed is None and time.monotonic() < deadline:  # the wrench child, before it beats
            try:
                pids = Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split()
            except OSError:
                pids = []
            for pid in pids:
                try:
                    if b"wrench_intake" in Path(f"/proc/{pid}/cmdline").read_bytes():
                        subprocess.run(["kill", "-9", pid], check=False)
                        killed = time.monotonic()
                except OSError:
                    pass
            time.sleep(0.01)
        assert killed is not None, "no wrench child seen"
        time.sleep(1.5)  # the dead child is said and restarted (at most once a second)
        process.send_signal(signal.SIGINT)
        signalled = time.monotonic()
        _, err = process.communicate(timeout=10)
        took = time.monotonic() - signalled
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    assert "Traceback" not in err
    assert took < 1.5, f"the node took {took:.1f} s to stop: {err[-1500:]}"
    assert "wrench_intake" in err and "killed by SIGKILL" in err, err[-1500:]
    assert "waiting for joint states" not in err, err[-1500:]  # stopped before it subscribed
