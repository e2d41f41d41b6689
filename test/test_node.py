"""The feedforward node over real rclpy and DDS: values against the library, modes, triggers,
trajectories, watchdogs, clamping and every bad-message case (design.md §2, README "Node")."""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import InProcess, interpolation_reference, joint_state, make_trajectory, status_values

from lagrange_dynamics import default_model_path, load_device

TOL = 1e-9


@pytest.fixture
def ros(request):
    params = getattr(request, "param", {})
    harness = InProcess(**params)
    yield harness
    harness.close()


PRISMATIC = np.arange(12) % 6 == 2  # joint 3 of each arm: metres, inside the model's ±0.5 m


def moderate_state(seed: int, n: int = 12):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.8, 0.8, n) * np.where(PRISMATIC[:n], 0.5, 1.0)
    return q, rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n)


def streaming(names, q, qd, qdd):
    return make_trajectory(names, [0.0], [q], [qd], [qdd])


def send_trajectory(ros, msg):
    """Publish until the node has taken it (a message sent right after discovery can be lost)."""
    controller = ros.ff.controller
    before = controller.setpoint_age(ros.peer.now_ns())
    taken = lambda: (controller.setpoint_age(ros.peer.now_ns()) is not None  # noqa: E731
                     and (before is None or controller.setpoint_age(ros.peer.now_ns()) < before))
    for _ in range(50):
        ros.peer.trajectory_pub.publish(msg)
        if ros.peer.spin_until(taken, timeout=0.2):
            return
    raise AssertionError("the node never took the trajectory")


def rejected_after(ros, topic, publish):
    count = ros.ff.rejected[topic]
    publish()
    assert ros.peer.spin_until(lambda: ros.ff.rejected[topic] == count + 1), f"{topic} message not rejected"
    return ros.ff._last_rejection


# --- values against the library --------------------------------------------------------------------
@pytest.mark.parametrize("ros", [{"state_source": "setpoint"}, {"state_source": "setpoint", "trigger": "timer",
                                                                 "rate_hz": 200.0}], indirect=True)
def test_setpoint_mode_publishes_library_torques_of_the_setpoint(ros):
    q, qd, qdd = moderate_state(1)
    q_m, qd_m, _ = moderate_state(2)
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    command, torques = ros.peer.exchange(ros.names, q_m, qd_m)
    expected = ros.device.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(command, expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(torques.effort, expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(torques.position, q, rtol=0, atol=0)
    np.testing.assert_allclose(torques.velocity, qd, rtol=0, atol=0)
    assert list(torques.name) == ros.names


@pytest.mark.parametrize("ros", [{"state_source": "measured"}, {"state_source": "measured", "trigger": "timer",
                                                                 "rate_hz": 200.0}], indirect=True)
def test_measured_mode_uses_measured_state_and_setpoint_acceleration(ros):
    q, qd, qdd = moderate_state(3)
    q_m, qd_m, _ = moderate_state(4)
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    # the timer may answer from the previous state first: wait for a reply at our state
    ros.peer.state_pub.publish(joint_state(ros.names, q_m, qd_m))
    assert ros.peer.spin_until(lambda: ros.peer.torques and np.allclose(ros.peer.torques[-1].position, q_m, 0, 0))
    torques, command = ros.peer.torques[-1], ros.peer.commands[-1]
    expected = ros.device.inverse_dynamics(q_m, qd_m, qdd)
    np.testing.assert_allclose(torques.effort, expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(command, expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(torques.velocity, qd_m, rtol=0, atol=0)


@pytest.mark.parametrize("ros", [{"state_source": "measured"}], indirect=True)
def test_measured_mode_without_velocity_uses_setpoint_velocity_and_warns(ros):
    q, qd, qdd = moderate_state(5)
    q_m, _, _ = moderate_state(6)
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    _, torques = ros.peer.exchange(ros.names, q_m)  # no velocity array
    np.testing.assert_allclose(torques.effort, ros.device.inverse_dynamics(q_m, qd, qdd), rtol=0, atol=TOL)
    assert ros.peer.spin_until(lambda: any("velocity not measured" in d.status[0].message for d in ros.peer.diagnostics))


def test_joint_state_is_mapped_by_name_with_shuffled_order_and_extra_joints(ros):
    q, qd, qdd = moderate_state(7)
    # a setpoint for the left arm only: the right arm gets gravity compensation at the measured state
    send_trajectory(ros, make_trajectory(ros.names[:6], [0.0], [q[:6]], [qd[:6]], [qdd[:6]]))
    q_m, qd_m, _ = moderate_state(8)
    order = np.random.default_rng(0).permutation(12)
    names = [ros.names[k] for k in order] + ["gripper_joint"]
    command, torques = ros.peer.exchange(names, list(q_m[order]) + [9.0], list(qd_m[order]) + [1.0])
    left = ros.device.arms["left"].inverse_dynamics(q[:6], qd[:6], qdd[:6])
    np.testing.assert_allclose(command[:6], left, rtol=0, atol=TOL)
    np.testing.assert_allclose(command[6:], ros.device.gravity_forces(q_m)[6:], rtol=0, atol=TOL)
    np.testing.assert_allclose(torques.position, np.r_[q[:6], q_m[6:]], rtol=0, atol=0)
    # ~/torques reports the velocity the model used: gravity compensation is U(q, 0)
    np.testing.assert_allclose(torques.velocity, np.r_[qd[:6], np.zeros(6)], rtol=0, atol=0)
    np.testing.assert_allclose(torques.effort, ros.device.inverse_dynamics(torques.position, torques.velocity,
                                                                           np.r_[qdd[:6], np.zeros(6)]), rtol=0, atol=TOL)


@pytest.mark.parametrize("order", [5, 3, 1])
def test_multi_point_trajectory_is_sampled_mid_segment(ros, order):
    rng = np.random.default_rng(order)
    p = rng.uniform(-0.6, 0.6, (3, 12)) * np.where(PRISMATIC, 0.5, 1.0)
    v = rng.uniform(-0.3, 0.3, (3, 12))
    a = rng.uniform(-0.3, 0.3, (3, 12))
    start_ns = ros.peer.now_ns() - 1_500_000_000  # started 1.5 s ago: now inside segment 1 (1 s … 5 s)
    msg = make_trajectory(ros.names, [0.0, 1.0, 5.0], p, v if order >= 3 else None, a if order == 5 else None,
                          start_ns=start_ns)
    send_trajectory(ros, msg)
    command, torques = ros.peer.exchange(ros.names, *moderate_state(9)[:2])
    t = (torques.header.stamp.sec * 1_000_000_000 + torques.header.stamp.nanosec - start_ns) * 1e-9
    assert 1.0 < t < 5.0
    zeros = np.zeros(12)
    q_d, qd_d, qdd_d = interpolation_reference(t - 1.0, 4.0, (p[1], v[1] if order >= 3 else zeros, a[1] if order == 5 else zeros),
                                               (p[2], v[2] if order >= 3 else zeros, a[2] if order == 5 else zeros), order)
    np.testing.assert_allclose(torques.position, q_d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(torques.velocity, qd_d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(command, ros.device.inverse_dynamics(q_d, qd_d, qdd_d), rtol=0, atol=TOL)


def test_trajectory_whose_first_point_is_later_starts_from_the_measured_state(ros):
    q_m, _, _ = moderate_state(10)
    ros.peer.exchange(ros.names, q_m, np.zeros(12))  # the node now knows the measured state
    target = moderate_state(11)[0]
    start_ns = ros.peer.now_ns()
    send_trajectory(ros, make_trajectory(ros.names, [20.0], [target], start_ns=start_ns))
    _, torques = ros.peer.exchange(ros.names, q_m, np.zeros(12))
    t = (torques.header.stamp.sec * 1_000_000_000 + torques.header.stamp.nanosec - start_ns) * 1e-9
    np.testing.assert_allclose(torques.position, q_m + (target - q_m) * t / 20.0, rtol=0, atol=1e-12)


def test_trajectory_end_holds_last_point_at_rest(ros):
    p = moderate_state(12)[0]
    start_ns = ros.peer.now_ns() - 500_000_000  # ends 0.5 s from now
    send_trajectory(ros, make_trajectory(ros.names, [0.5, 1.0], [p * 0.5, p], [p, p], start_ns=start_ns))
    ros.peer.spin_for(0.7)
    command, torques = ros.peer.exchange(ros.names, *moderate_state(13)[:2])
    np.testing.assert_allclose(torques.position, p, rtol=0, atol=0)
    np.testing.assert_allclose(torques.velocity, np.zeros(12), rtol=0, atol=0)
    np.testing.assert_allclose(command, ros.device.gravity_forces(p), rtol=0, atol=TOL)


@pytest.mark.parametrize("ros", [{"command_joints": ["right_joint_2", "left_joint_1", "left_joint_6"],
                                  "per_arm_commands": True, "torque_scale": 0.5}], indirect=True)
def test_command_order_per_arm_topics_and_scale(ros):
    ros.peer.listen_arm("left")
    ros.peer.listen_arm("right")
    ros.peer.spin_for(0.5)
    q, qd, qdd = moderate_state(14)
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    command, torques = ros.peer.exchange(ros.names, q, qd)
    expected = 0.5 * ros.device.inverse_dynamics(q, qd, qdd)
    idx = [ros.names.index(j) for j in ["right_joint_2", "left_joint_1", "left_joint_6"]]
    np.testing.assert_allclose(command, expected[idx], rtol=0, atol=TOL)
    np.testing.assert_allclose(torques.effort, expected / 0.5, rtol=0, atol=TOL)  # ~/torques carries P itself
    assert ros.peer.spin_until(lambda: ros.peer.arm_commands["left"] and ros.peer.arm_commands["right"])
    np.testing.assert_allclose(ros.peer.arm_commands["left"][-1], expected[:6], rtol=0, atol=TOL)
    np.testing.assert_allclose(ros.peer.arm_commands["right"][-1], expected[6:], rtol=0, atol=TOL)


# --- watchdogs and limits --------------------------------------------------------------------------------
def test_without_setpoint_the_node_compensates_gravity_and_warns(ros):
    q_m, qd_m, _ = moderate_state(15)
    command, torques = ros.peer.exchange(ros.names, q_m, qd_m)
    np.testing.assert_allclose(command, ros.device.gravity_forces(q_m), rtol=0, atol=TOL)
    np.testing.assert_allclose(torques.position, q_m, rtol=0, atol=0)
    assert ros.peer.spin_until(lambda: any(d.status[0].level >= b"\x01" and "no fresh setpoint" in d.status[0].message
                                           for d in ros.peer.diagnostics))


@pytest.mark.parametrize("ros", [{"setpoint_timeout": 1.0}], indirect=True)
def test_stale_streaming_setpoint_falls_back_to_gravity(ros):
    q, qd, qdd = moderate_state(16)
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    q_m, qd_m, _ = moderate_state(17)
    command, _ = ros.peer.exchange(ros.names, q_m, qd_m)
    np.testing.assert_allclose(command, ros.device.inverse_dynamics(q, qd, qdd), rtol=0, atol=TOL)
    ros.peer.spin_for(1.3)
    command, _ = ros.peer.exchange(ros.names, q_m, qd_m)
    np.testing.assert_allclose(command, ros.device.gravity_forces(q_m), rtol=0, atol=TOL)


@pytest.mark.parametrize("ros", [{"trigger": "timer", "rate_hz": 200.0, "state_timeout": 0.1,
                                  "diagnostics_period": 0.2}], indirect=True)
def test_stale_state_sends_zero_torques_once_then_nothing(ros):
    # Let the harness's warm-up state go stale and its one zero command arrive, then start clean.
    ros.peer.spin_for(0.3)
    ros.peer.commands.clear()
    zeros_before = ros.ff.controller.counters.zero_commands
    q_m, qd_m, _ = moderate_state(18)
    ros.peer.state_pub.publish(joint_state(ros.names, q_m, qd_m))
    assert ros.peer.spin_until(lambda: len(ros.peer.commands) > 3)
    np.testing.assert_allclose(ros.peer.commands[0], ros.device.gravity_forces(q_m), rtol=0, atol=TOL)
    ros.peer.spin_for(0.6)  # the state is now stale
    zero_rows = [c for c in ros.peer.commands if not any(c)]
    assert len(zero_rows) == 1 and not any(ros.peer.commands[-1])
    count = len(ros.peer.commands)
    ros.peer.spin_for(0.3)
    assert len(ros.peer.commands) == count  # silence until a fresh state
    assert ros.peer.latest_status().level == b"\x02"
    assert ros.ff.controller.counters.zero_commands - zeros_before == 1
    ros.peer.state_pub.publish(joint_state(ros.names, q_m, qd_m))
    assert ros.peer.spin_until(lambda: len(ros.peer.commands) > count + 2)
    np.testing.assert_allclose(ros.peer.commands[-1], ros.device.gravity_forces(q_m), rtol=0, atol=TOL)


def test_commands_are_clamped_to_effort_limits_and_counted(ros):
    q, qd, _ = moderate_state(19)
    qdd = np.where(PRISMATIC, 45.0, 190.0)  # inside the acceleration limits, beyond the effort limits
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    command, torques = ros.peer.exchange(ros.names, q, qd)
    raw = ros.device.inverse_dynamics(q, qd, qdd)
    limit = ros.device.effort_limit
    np.testing.assert_allclose(command, np.clip(raw, -limit, limit), rtol=0, atol=TOL)
    assert (np.abs(raw) > limit).any()
    np.testing.assert_allclose(torques.effort, raw, rtol=0, atol=TOL)
    assert ros.ff.controller.counters.saturations == int((np.abs(raw) > limit).sum())
    assert ros.peer.spin_until(lambda: any("clamped to effort_limit" in d.status[0].message
                                           and d.status[0].level >= b"\x01" for d in ros.peer.diagnostics))


def test_diagnostics_report_cycle_times_counts_and_ages(ros):
    q_m, qd_m, _ = moderate_state(20)
    for _ in range(5):
        ros.peer.exchange(ros.names, q_m, qd_m)
    assert ros.peer.spin_until(lambda: ros.peer.diagnostics and status_values(ros.peer.latest_status())["cycles_run"] != "0",
                               timeout=5)
    values = status_values(ros.peer.latest_status())
    for key in ("compute_p50_us", "compute_p99_us", "compute_max_us", "answer_p99_us", "answer_max_us", "cycles_skipped", "missed_timer_ticks",
                "state_age_s", "setpoint_age_s", "saturations", "rejected_joint_states", "rejected_trajectories"):
        assert key in values
    assert int(values["cycles_run"]) >= 5
    assert float(values["compute_p50_us"]) > 0
    assert float(values["answer_max_us"]) >= float(values["compute_max_us"]) * 0.99  # CPU time within wall time


# --- bad messages: rejected, counted, and the node still answers right ------------------------------------
def _bad_joint_states(names):
    q = [0.1] * 12
    yield "position: 11 values for 12 names", joint_state(names, q[:11])
    yield "velocity: 3 values for 12 names", joint_state(names, q, [0.0] * 3)
    bad = joint_state(names, q)
    bad.effort = [0.0] * 5
    yield "effort: 5 values for 12 names", bad
    yield "position: non-finite value for left_joint_3", joint_state(names, q[:2] + [float("nan")] + q[3:])
    yield "velocity: non-finite value for right_joint_1", joint_state(names, q, [0.0] * 6 + [float("inf")] + [0.0] * 5)
    yield "missing required joints ['right_joint_6'] (the message names", joint_state(names[6:11], q[6:11])
    yield "appears twice", joint_state(names[:11] + [names[0]], q)


def test_bad_joint_states_are_rejected_and_named(ros):
    q_m, qd_m, _ = moderate_state(21)
    for expected, msg in _bad_joint_states(ros.names):
        reason = rejected_after(ros, "joint_states", lambda: ros.peer.state_pub.publish(msg))
        assert expected in reason, reason
        command, _ = ros.peer.exchange(ros.names, q_m, qd_m)  # still answers, correctly
        np.testing.assert_allclose(command, ros.device.gravity_forces(q_m), rtol=0, atol=TOL)
    assert ros.ff.rejected["joint_states"] == 7


def _bad_trajectories(names):
    p = [[0.1] * 12, [0.2] * 12]
    yield "unknown joints ['elbow']", make_trajectory(names[:11] + ["elbow"], [0.0], p[:1])
    yield "missing joints ['left_joint_6']", make_trajectory(names[:5], [0.0], [[0.1] * 5])
    yield "duplicate joint names", make_trajectory(names[:11] + [names[0]], [0.0], p[:1])
    yield "points[1].time_from_start", make_trajectory(names, [1.0, 1.0], p)
    yield "points[1].time_from_start", make_trajectory(names, [2.0, 1.0], p)
    yield "points[1].positions: 11 values", make_trajectory(names, [0.0, 1.0], [p[0], p[1][:11]])
    bad = make_trajectory(names, [0.0, 1.0], p, [[0.0] * 12, [0.0] * 12])
    bad.points[1].velocities = [0.0] * 4
    yield "points[1].velocities: 4 values, expected 12", bad
    yield "non-finite", make_trajectory(names, [0.0], [[float("nan")] + [0.0] * 11])
    yield "accelerations without velocities", make_trajectory(names, [0.0], p[:1], None, [[0.0] * 12])


@pytest.mark.parametrize("ros", [{"setpoint_timeout": 30.0}], indirect=True)  # the good setpoint lasts the test
def test_bad_trajectories_are_rejected_and_named(ros):
    q, qd, qdd = moderate_state(22)
    send_trajectory(ros, streaming(ros.names, q, qd, qdd))
    for expected, msg in _bad_trajectories(ros.names):
        reason = rejected_after(ros, "joint_trajectory", lambda: ros.peer.trajectory_pub.publish(msg))
        assert expected in reason, reason
        command, _ = ros.peer.exchange(ros.names, q, qd)  # the good setpoint is still in force
        np.testing.assert_allclose(command, ros.device.inverse_dynamics(q, qd, qdd), rtol=0, atol=TOL)
    assert ros.ff.rejected["joint_trajectory"] == 9
    assert ros.peer.spin_until(lambda: ros.peer.diagnostics and
                               status_values(ros.peer.latest_status())["rejected_trajectories"] == "9")


def test_runtime_parameter_changes_are_vetted(ros):
    results = ros.ff.set_parameters([Parameter("torque_scale", value=5.0)])
    assert not results[0].successful and "torque_scale" in results[0].reason
    results = ros.ff.set_parameters([Parameter("state_source", value="guess")])
    assert not results[0].successful and "state_source" in results[0].reason
    results = ros.ff.set_parameters([Parameter("model_file", value="/tmp/x.yaml")])
    assert not results[0].successful and "read-only" in results[0].reason
    assert ros.ff.set_parameters([Parameter("state_source", value="measured")])[0].successful
    assert ros.ff.controller.state_source == "measured"


def _seed_urdf_params():
    from lagrange_dynamics.model_files import read_device_file
    from lagrange_dynamics.urdf import spec_to_urdf
    return {"robot_description": spec_to_urdf(read_device_file(default_model_path())),
            "arm_names": ["left", "right"], "arm_base_links": ["world", "world"],
            "arm_tip_links": ["left_link_6", "right_link_6"]}


def test_node_takes_its_model_from_robot_description():
    ros = InProcess(**_seed_urdf_params())
    try:
        q, qd, qdd = moderate_state(30)
        send_trajectory(ros, streaming(ros.names, q, qd, qdd))
        command, _ = ros.peer.exchange(ros.names, q, qd)
        yaml_device = load_device(default_model_path())
        np.testing.assert_allclose(command, yaml_device.inverse_dynamics(q, qd, qdd), rtol=0, atol=TOL)
        assert ros.names == list(yaml_device.joint_names)
    finally:
        ros.close()


def test_bad_robot_description_is_a_configuration_error():
    from lagrange_dynamics.ros.node import ConfigurationError
    params = _seed_urdf_params()
    params["arm_tip_links"] = ["left_link_6", "nowhere"]
    with pytest.raises(ConfigurationError, match="robot_description: .*tip_link 'nowhere': no such link"):
        InProcess(**params)
    params["arm_tip_links"] = ["left_link_6"]
    with pytest.raises(ConfigurationError, match="one of each per arm"):
        InProcess(**params)
