"""feedforward_node as its own process: params file, answers over DDS, clean signals, bad config."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_harness import joint_state, make_trajectory

from lagrange_dynamics import default_model_path, load_device

EXECUTABLE = Path(sys.executable).parent / "feedforward_node"
ROOT = Path(__file__).resolve().parent.parent


def start(tmp_path, params: str, *extra: str) -> subprocess.Popen:
    config = tmp_path / "params.yaml"
    config.write_text("feedforward:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in params.splitlines()))
    return subprocess.Popen([str(EXECUTABLE), *extra, "--ros-args", "--params-file", str(config)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))


def _stop(process: subprocess.Popen, sig: int) -> tuple[int, str]:
    process.send_signal(sig)
    try:
        _, err = process.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        raise
    return process.returncode, err


@pytest.mark.parametrize("sig, executor", [(signal.SIGTERM, "events"), (signal.SIGINT, "single")])
def test_process_answers_like_the_library_and_stops_cleanly(tmp_path, peer, sig, executor):
    process = start(tmp_path, f"model_file: {default_model_path()}\nstate_source: measured\ntrigger: joint_states",
                    "--executor", executor)
    try:
        peer.wait_connected(timeout=20)
        device = load_device(default_model_path())
        names = list(device.joint_names)
        rng = np.random.default_rng(0)
        q, qd, qdd = rng.uniform(-0.5, 0.5, (3, 12))
        setpoint = make_trajectory(names, [0.0], [q], [qd], [qdd])
        q_m, qd_m = rng.uniform(-0.5, 0.5, (2, 12))
        expected = device.inverse_dynamics(q_m, qd_m, qdd)
        for _ in range(100):  # streamed, as a setpoint source would: the first may beat discovery
            peer.trajectory_pub.publish(setpoint)
            peer.state_pub.publish(joint_state(names, q_m, qd_m))
            if peer.spin_until(lambda: peer.torques and np.allclose(peer.torques[-1].effort, expected, 0, 1e-9),
                               timeout=0.1):
                break
        np.testing.assert_allclose(peer.torques[-1].effort, expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(peer.torques[-1].position, q_m, rtol=0, atol=0)
        assert peer.spin_until(lambda: np.allclose(peer.commands[-1], expected, rtol=0, atol=1e-9))
    finally:
        code, err = _stop(process, sig)
    assert code == 0, err
    assert "Traceback" not in err


@pytest.mark.parametrize("params, message", [
    ("trigger: sometimes", "trigger: 'sometimes' is not one of joint_states, timer"),
    ("rate_hz: 500", "expecting type 'DOUBLE'"),
    ("rate_hz: 50000.0", "out of range"),
    ("state_source: guessed", "state_source: 'guessed' is not one of setpoint, measured"),
    ("model_file: /nonexistent/device.yaml", "model_file: /nonexistent/device.yaml: cannot read model file"),
    ("command_joints: [left_joint_1, elbow]", "command_joints: unknown or repeated joints ['elbow']"),
])
def test_invalid_configuration_exits_non_zero_with_the_reason(tmp_path, params, message):
    process = start(tmp_path, params)
    out, err = process.communicate(timeout=30)
    assert process.returncode == 2, (out, err)
    assert message in err
    assert "Traceback" not in err


def test_bad_model_file_is_named_at_start_up(tmp_path):
    bad = tmp_path / "bad_device.yaml"
    bad.write_text(default_model_path().read_text().replace("mass: 5.4", "mass: -5.4"))
    process = start(tmp_path, f"model_file: {bad}")
    _, err = process.communicate(timeout=30)
    assert process.returncode == 2
    assert f"{bad}: arm 'left': link #3 (left_joint_3): field 'mass': must be > 0" in err


def test_launch_file_is_valid_python_naming_the_node_and_params():
    source = (ROOT / "launch" / "feedforward.launch.py").read_text()
    compile(source, "feedforward.launch.py", "exec")
    assert "executable='feedforward_node'" in source and "feedforward.yaml" in source
