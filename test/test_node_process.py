"""lagrange_feedforward_node as its own process: params file, answers over DDS, clean signals, bad config."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_harness import joint_state, make_trajectory

from lagrange_dynamics import default_model_path, load_device

EXECUTABLE = Path(sys.executable).parent / "lagrange_feedforward_node"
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
    assert "executable='lagrange_feedforward_node'" in source and "feedforward.yaml" in source


BLOCK_RECORDING_LIBRARIES = """
import sys
class Absent:  # as on a ROS install where nobody ran pip install mcap rosbags
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('mcap', 'rosbags'):
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
sys.meta_path.insert(0, Absent())
from lagrange_dynamics.ros.node import main
sys.argv[0] = 'lagrange_feedforward_node'
sys.exit(main())
"""


def test_node_runs_without_mcap_and_rosbags_until_recording_is_asked_for(tmp_path, peer):
    """Recording off: neither library is imported; recording on: exit 2 saying what to install."""
    env = dict(os.environ)
    command = [sys.executable, "-c", BLOCK_RECORDING_LIBRARIES, "--ros-args", "-p", "state_source:=measured"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        peer.wait_connected(timeout=20)
        device = load_device(default_model_path())
        names = list(device.joint_names)
        q = np.full(12, 0.1)
        answer = peer.first_answer(names, q, np.zeros(12))
        np.testing.assert_allclose(answer.effort, device.inverse_dynamics(q, np.zeros(12), np.zeros(12)),
                                   rtol=0, atol=1e-9)
    finally:
        code, err = _stop(process, signal.SIGINT)
    assert code == 0, err
    refused = subprocess.run(command + ["-p", f"record_path:={tmp_path / 'r.mcap'}"], capture_output=True, text=True,
                             timeout=60, env=env)
    assert refused.returncode == 2, refused.stderr
    assert "record_path" in refused.stderr and "pip install mcap rosbags" in refused.stderr, refused.stderr


def test_model_from_the_robot_description_topic_as_robot_state_publisher_latches_it(tmp_path, peer):
    """The URDF is published (transient local) before the node starts; the node waits for it, builds
    the device from it and says so; without a publisher it exits 2 naming the topic."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from lagrange_dynamics.model_files import read_device_file
    from lagrange_dynamics.urdf import spec_to_urdf

    spec = read_device_file(default_model_path())
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    description = peer.node.create_publisher(String, "/robot_description", latched)
    description.publish(String(data=spec_to_urdf(spec)))
    arms = "arm_names: [left, right]\narm_base_links: [world, world]\narm_tip_links: [left_link_6, right_link_6]"
    process = start(tmp_path, f"robot_description_topic: /robot_description\n{arms}\nstate_source: measured")
    try:
        peer.wait_connected(timeout=20)
        device = load_device(default_model_path())
        names = list(device.joint_names)
        q = np.full(12, 0.2)
        answer = peer.first_answer(names, q, np.zeros(12))
        np.testing.assert_allclose(answer.effort, device.gravity_forces(q), rtol=0, atol=1e-9)
    finally:
        code, err = _stop(process, signal.SIGINT)
    assert code == 0, err
    assert "waiting up to 10 s for the URDF on /robot_description" in err, err
    assert "from the URDF on /robot_description" in err and "master_arm.yaml" not in err, err
    missing = start(tmp_path, "robot_description_topic: /nobody/robot_description\nrobot_description_timeout: 0.5")
    _, err = missing.communicate(timeout=30)
    assert missing.returncode == 2, err
    assert "robot_description_topic: no URDF on /nobody/robot_description within 0.5 s" in err, err


def test_renamed_node_and_remapped_trajectory_topic_keep_their_qos_override(tmp_path):
    """The trajectory subscription lives in the intake child (ros/intake_process.py); a node
    rename, a remap of ~/joint_trajectory and a QoS override of that topic still reach it."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import ReliabilityPolicy
    from ros_harness import RELIABLE, Peer
    from trajectory_msgs.msg import JointTrajectory
    process = subprocess.Popen([str(EXECUTABLE), "--ros-args", "-r", "__node:=arm_ff",
                                "-r", "~/joint_trajectory:=/planner/trajectory",
                                "-p", "qos_overrides./planner/trajectory.subscription.reliability:=best_effort",
                                "-p", "state_timeout:=30.0", "-p", "setpoint_timeout:=30.0"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    context = Context()
    rclpy.init(context=context)
    peer = Peer(context, node_name="arm_ff")
    try:
        planner = peer.node.create_publisher(JointTrajectory, "/planner/trajectory", RELIABLE)
        assert peer.spin_until(lambda: planner.get_subscription_count() > 0
                               and peer.node.count_publishers("/arm_ff/torques") > 0, timeout=20)
        subscribers = lambda: peer.node.get_subscriptions_info_by_topic("/planner/trajectory")  # noqa: E731
        assert peer.spin_until(lambda: [(i.node_name, i.node_namespace) for i in subscribers()]
                               == [("arm_ff_trajectory_intake_take", "/")], timeout=10), subscribers()  # the intake child
        (info,) = subscribers()
        assert info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        device = load_device(default_model_path())
        names = list(device.joint_names)
        q = np.where(np.arange(12) % 6 == 2, 0.1, 0.3)
        peer.first_answer(names, q)
        setpoint = make_trajectory(names, [0.0], [q + 0.1], [np.full(12, 0.2)], [np.full(12, 1.0)])
        expected = device.inverse_dynamics(q + 0.1, np.full(12, 0.2), np.full(12, 1.0))
        for _ in range(50):
            planner.publish(setpoint)
            peer.state_pub.publish(joint_state(names, q, np.zeros(12)))
            if peer.spin_until(lambda: np.allclose(peer.torques[-1].effort, expected, 0, 1e-9), timeout=0.1):
                break
        np.testing.assert_allclose(peer.torques[-1].effort, expected, rtol=0, atol=1e-9)
    finally:
        code, err = _stop(process, signal.SIGTERM)
        peer.destroy()
        rclpy.try_shutdown(context=context)
    assert code == 0, err


def test_the_side_participant_takes_the_process_enclave_and_nothing_else():
    from lagrange_dynamics.ros.child_node import enclave_arguments as _enclave_arguments
    assert _enclave_arguments(["node"]) == []
    assert _enclave_arguments(["node", "--ros-args", "-r", "__node:=x", "-p", "a:=1"]) == []
    assert _enclave_arguments(["node", "--ros-args", "-r", "__node:=x", "--enclave", "/cell/ff"]) == \
        ["--ros-args", "--enclave", "/cell/ff"]
    assert _enclave_arguments(["node", "--ros-args", "-e", "/cell/ff"]) == ["--ros-args", "--enclave", "/cell/ff"]
