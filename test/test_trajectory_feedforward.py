"""lagrange_trajectory_feedforward: model effort in each trajectory point, for joint_trajectory_controller.

The effort at each point is checked against Pinocchio's RNEA on the device's URDF at the state the
JTC spline has there, computed here independently (finite differences of the sampler that mirrors
JTC's interpolation, feedforward/trajectory.py); the node is checked as its own process over DDS.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from ros_harness import make_trajectory, status_values
from reference import assert_close

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.effort_trajectory import point_efforts, point_states
from lagrange_dynamics.feedforward.messages import trajectory_fields
from lagrange_dynamics.feedforward.policy import CyclePolicy
from lagrange_dynamics.feedforward.trajectory import Trajectory
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.urdf import spec_to_urdf

EXECUTABLE = Path(sys.executable).parent / "lagrange_trajectory_feedforward"
DEVICE = load_device(default_model_path())
LEFT = list(DEVICE.arms["left"].joint_names)


def pinocchio_effort(q_left, qd_left, qdd_left) -> np.ndarray:
    """Pinocchio's RNEA for the left arm (K, 6), on the whole device's URDF (right arm at rest)."""
    model = pin.buildModelFromXML(spec_to_urdf(read_device_file(default_model_path())))
    data = model.createData()
    names = [model.names[i] for i in range(1, model.njoints)]
    idx = [names.index(j) for j in LEFT]
    out = []
    for q, qd, qdd in zip(q_left, qd_left, qdd_left):
        full = [np.zeros(model.nq) for _ in range(3)]
        for arr, values in zip(full, (q, qd, qdd)):
            arr[idx] = values
        out.append(pin.rnea(model, data, *full)[idx])
    return np.array(out)


def spline_state_after(times, positions, velocities, accelerations, k: int, h: float = 1e-7):
    """q, q̇, q̈ just after point k along the JTC-like sampler (q̈ from a central difference of q̇)."""
    trajectory = Trajectory(0, times, positions, velocities, accelerations)
    t = int(round((times[k] + 2 * h) * 1e9))
    sample = trajectory.sample(t)
    ahead, behind = trajectory.sample(t + int(h * 1e9)), trajectory.sample(t - int(h * 1e9))
    qdd = (np.array(ahead.qd) - np.array(behind.qd)) / (2 * h)
    return np.array(sample.q), np.array(sample.qd), qdd


@pytest.fixture
def motion():
    rng = np.random.default_rng(7)
    times = np.array([0.0, 0.3, 0.7, 1.2, 1.5])
    positions = rng.uniform(-0.4, 0.4, (5, 6))
    positions[:, 2] *= 0.3  # the prismatic joint, within ±0.5 m
    velocities = rng.uniform(-0.5, 0.5, (5, 6))
    velocities[-1] = 0.0
    accelerations = rng.uniform(-2, 2, (5, 6))
    return times, positions, velocities, accelerations


@pytest.mark.parametrize("carried", ["positions", "velocities", "accelerations"])
def test_point_states_are_those_of_the_jtc_spline(motion, carried):
    times, positions, velocities, accelerations = motion
    vel = velocities if carried != "positions" else None
    acc = accelerations if carried == "accelerations" else None
    q, qd, qdd = point_states(times, positions, vel, acc)
    for k in range(len(times) - 1):  # at each point, the segment JTC starts there
        q_ref, qd_ref, qdd_ref = spline_state_after(times, positions, vel, acc, k)
        np.testing.assert_allclose(q[k], positions[k])
        np.testing.assert_allclose(qd[k], qd_ref, atol=1e-4)
        np.testing.assert_allclose(qdd[k], qdd_ref, atol=1e-3)
    np.testing.assert_allclose(qdd[-1], accelerations[-1] if acc is not None else 0.0)


@pytest.mark.parametrize("carried", ["positions", "velocities", "accelerations"])
def test_point_efforts_match_pinocchio(motion, carried):
    times, positions, velocities, accelerations = motion
    vel = velocities if carried != "positions" else None
    acc = accelerations if carried == "accelerations" else None
    msg = make_trajectory(LEFT, times, positions, vel, acc)
    result = point_efforts(trajectory_fields(msg), DEVICE, CyclePolicy(DEVICE, limit_margin=0.05))
    q, qd, qdd = point_states(times, positions, vel, acc)
    assert result.arms == ("left",)
    assert_close(result.model_effort, pinocchio_effort(q, qd, qdd), rel=1e-10)
    limit = DEVICE.effort_limit[DEVICE.slices["left"]]
    np.testing.assert_allclose(result.effort, np.clip(result.model_effort, -limit, limit))


def test_point_efforts_refuse_what_the_node_refuses(motion):
    times, positions, velocities, _ = motion
    policy = CyclePolicy(DEVICE)
    with pytest.raises(StateError, match=r"missing joints \['left_joint_6'\]"):
        point_efforts(trajectory_fields(make_trajectory(LEFT[:5], times, positions[:, :5])), DEVICE, policy)
    far = positions.copy()
    far[2, 2] = 0.9  # the prismatic joint beyond 0.5 m (+5 %)
    with pytest.raises(StateError, match=r"points\[2\].*left_joint_3"):
        point_efforts(trajectory_fields(make_trajectory(LEFT, times, far, velocities)), DEVICE, policy)
    backwards = times.copy()
    backwards[3] = backwards[2]
    with pytest.raises(StateError, match=r"points\[3\].time_from_start"):
        point_efforts(trajectory_fields(make_trajectory(LEFT, backwards, positions)), DEVICE, policy)


def test_torque_scale_and_clamp_apply_to_the_points():
    """A hard motion inside the limits widened by limit_margin 1 at the points and on every segment
    between them: q = A sin(19 t + φ) sampled every 20 ms (revolute A = 1 rad: 19 rad/s, 361 rad/s²
    against 20 and 400; the prismatic joint A = 0.2 m: 3.8 m/s, 72 m/s² against 4 and 100)."""
    times = np.arange(0.0, 1.5001, 0.02)[:, None]
    amplitude, phase = np.where(np.arange(6) == 2, 0.2, 1.0), np.linspace(0.0, 2.0, 6)
    positions, velocities = amplitude * np.sin(19 * times + phase), 19 * amplitude * np.cos(19 * times + phase)
    hard = -19 ** 2 * amplitude * np.sin(19 * times + phase)
    msg = make_trajectory(LEFT, times[:, 0], positions, velocities, hard)
    result = point_efforts(trajectory_fields(msg), DEVICE, CyclePolicy(DEVICE, torque_scale=1.5, limit_margin=1.0))
    limit = DEVICE.effort_limit[DEVICE.slices["left"]]
    np.testing.assert_allclose(result.effort, np.clip(1.5 * result.model_effort, -limit, limit))
    assert result.saturated.any()


# --- the node, as its own process over DDS ------------------------------------------------------------
class TrajectoryPeer:
    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import JointTrajectory
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("jtc_stand_in", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(JointTrajectory, "/planner/joint_trajectory", qos)
        self.received, self.diagnostics = [], []
        self.node.create_subscription(JointTrajectory, "/arm_controller/joint_trajectory", self.received.append, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, qos)

    def spin_until(self, condition, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not condition():
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def close(self):
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def start_between_planner_and_jtc(*parameters: str):
    """The node as a process between /planner and /arm_controller, and a peer that both have matched."""
    process = subprocess.Popen([str(EXECUTABLE), "--ros-args", "-p", "diagnostics_period:=0.2", *parameters,
                                "-r", "~/joint_trajectory:=/planner/joint_trajectory",
                                "-r", "~/effort_trajectory:=/arm_controller/joint_trajectory"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    peer = TrajectoryPeer()
    if not peer.spin_until(lambda: peer.pub.get_subscription_count() > 0 and
                           peer.node.count_publishers("/arm_controller/joint_trajectory") > 0, 20):
        peer.close()
        process.kill()
        raise AssertionError(f"the node never matched: {process.communicate()[1][-2000:]}")
    return process, peer


def test_node_adds_effort_to_trajectories_and_rejects_bad_ones(motion):
    times, positions, velocities, _ = motion
    process, peer = start_between_planner_and_jtc()
    try:
        msg = make_trajectory(LEFT, times, positions, velocities, start_ns=0)
        msg.header.frame_id = "kept"
        peer.pub.publish(msg)
        assert peer.spin_until(lambda: peer.received)
        out = peer.received[-1]
        assert out.header.frame_id == "kept" and list(out.joint_names) == LEFT
        assert [p.time_from_start.sec * 1e9 + p.time_from_start.nanosec for p in out.points] == \
            [p.time_from_start.sec * 1e9 + p.time_from_start.nanosec for p in msg.points]
        np.testing.assert_array_equal([list(p.positions) for p in out.points], positions)
        np.testing.assert_array_equal([list(p.velocities) for p in out.points], velocities)
        assert all(len(p.accelerations) == 0 for p in out.points)
        q, qd, qdd = point_states(times, positions, velocities, None)
        limit = DEVICE.effort_limit[DEVICE.slices["left"]]
        expected = np.clip(pinocchio_effort(q, qd, qdd), -limit, limit)
        assert_close([list(p.effort) for p in out.points], expected, rel=1e-10)
        # a partial arm is not forwarded; diagnostics say why; an empty trajectory (stop) is forwarded
        peer.pub.publish(make_trajectory(LEFT[:5], times, positions[:, :5]))
        assert peer.spin_until(lambda: any("missing joints" in status_values(d.status[0])["last_rejection"]
                                           for d in peer.diagnostics))
        status = next(d.status[0] for d in peer.diagnostics
                      if "missing joints" in status_values(d.status[0])["last_rejection"])
        assert status.level == b"\x01" and status_values(status)["rejected"] == "1"
        assert len(peer.received) == 1
        empty = make_trajectory(LEFT, [], np.zeros((0, 6)))
        peer.pub.publish(empty)
        assert peer.spin_until(lambda: len(peer.received) == 2)
        assert len(peer.received[-1].points) == 0
    finally:
        peer.close()
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=10)
    assert process.returncode == 0, err
    assert "from " in err and "rejected joint_trajectory message" in err, err


def test_node_exits_2_naming_a_bad_model():
    done = subprocess.run([str(EXECUTABLE), "--ros-args", "-p", "model_file:=/nonexistent.yaml"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "model_file" in done.stderr and "nonexistent" in done.stderr, done.stderr


def _huge_trajectory_bytes(joints, count: int) -> bytes:
    """A serialised JointTrajectory claiming ``count`` points (built from the bytes of a 1- and a
    2-point message, without building ``count`` point objects: the node must refuse it by its count)."""
    from rclpy.serialization import serialize_message
    one = serialize_message(make_trajectory(joints, [0.1], np.zeros((1, len(joints)))))
    two = serialize_message(make_trajectory(joints, [0.1, 0.2], np.zeros((2, len(joints)))))
    block = two[len(one):]
    at = len(one) - len(block) - 4  # the points' sequence length, just before points[0]
    assert int.from_bytes(two[at:at + 4], "little") == 2
    return one[:at] + count.to_bytes(4, "little") + one[at + 4:] + block * (count - 1)


def test_a_huge_trajectory_is_refused_by_its_count_and_a_stop_after_it_is_forwarded():
    """Issue 17 point 12: a 200,000-point trajectory (18 MB) over max_trajectory_points is refused from
    its bytes, before a message is built; an empty stop without joint names sent right after it
    reaches JTC (a regression guard: the refusal took 20 s when the message was built first)."""
    from trajectory_msgs.msg import JointTrajectory
    process, peer = start_between_planner_and_jtc("-p", "max_trajectory_points:=1000")
    try:
        peer.pub.publish(_huge_trajectory_bytes(LEFT, 200_000))
        sent = time.monotonic()
        peer.pub.publish(JointTrajectory())  # JTC's stop: no joint names, no points
        assert peer.spin_until(lambda: peer.received, timeout=30)
        forwarded_after = time.monotonic() - sent
        assert len(peer.received) == 1 and not peer.received[0].joint_names and not peer.received[0].points
        assert peer.spin_until(lambda: any("max_trajectory_points" in status_values(d.status[0])["last_rejection"]
                                           for d in peer.diagnostics))
        assert forwarded_after < 5.0, forwarded_after  # regression guard (the rule is the count check above)
    finally:
        peer.close()
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=10)
    assert process.returncode == 0, err
    assert "200000 points, more than max_trajectory_points (1000)" in err, err
