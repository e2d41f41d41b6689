"""The hand controller's compensation mode and force feedback: the terms on injected time, the
filtered differentiator, the wrench rules, and the node over DDS (wrenches in, tool poses out)."""

import math

import numpy as np
import pytest
from ros_harness import status_values

from lagrange_dynamics import Device, default_model_path, load_device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward import FeedforwardController, Level
from lagrange_dynamics.feedforward.compensation import CompensationGains, VelocityDifferentiator, smooth_friction
from lagrange_dynamics.model import device_from_dict
from reference import random_arm

DEVICE = load_device(default_model_path())
MS = 1_000_000
T0 = 1_000_000_000_000
LEFT, RIGHT = DEVICE.slices["left"], DEVICE.slices["right"]


def compensating(gains=CompensationGains(), device=DEVICE, **kw) -> FeedforwardController:
    return FeedforwardController(device, mode="compensation", gains=gains, state_timeout=0.05, **kw)


def test_default_compensation_is_gravity_and_ok_without_setpoints():
    c = compensating()
    q = np.linspace(-0.3, 0.3, 12)
    c.set_measured(q.tolist(), [0.2] * 12, T0)
    out = c.cycle(T0)
    np.testing.assert_allclose(out.effort, DEVICE.gravity_forces(q), rtol=0, atol=1e-12)
    assert out.level == Level.OK and out.message == "ok" and c.counters.gravity_only == 0


def motion(t: float):
    """q(t) = a + b t + c t² per joint: q̈ = 2c exactly."""
    a, b, cc = np.linspace(-0.3, 0.3, 12), np.linspace(0.4, -0.4, 12), np.linspace(-1.0, 1.5, 12)
    return a + b * t + cc * t * t, b + 2 * cc * t, 2 * cc + 0 * t


@pytest.mark.parametrize("with_velocity", [True, False])
def test_full_compensation_equals_the_inverse_dynamics_of_the_measured_motion(with_velocity):
    """All gains 1 on a frictionless model: τ → P(q, q̇, q̈) once the differentiator has settled
    (a constant acceleration is what a first-order filtered difference reproduces exactly)."""
    c = compensating(CompensationGains(1.0, 1.0, 1.0, 1.0, cutoff_hz=40.0))
    for k in range(400):  # 1 kHz for 0.4 s
        t = k * 1e-3
        q, qd, _ = motion(t)
        c.set_measured(q.tolist(), qd.tolist() if with_velocity else None, T0 + k * MS)
        out = c.cycle(T0 + k * MS)
    q, qd, qdd = motion(0.399)
    tolerance = 1e-6 if with_velocity else 2e-2 * np.abs(DEVICE.inverse_dynamics(q, qd, qdd)).max()
    np.testing.assert_allclose(out.effort, DEVICE.inverse_dynamics(q, qd, qdd), rtol=0, atol=tolerance)
    assert out.level == Level.OK


def test_each_gain_scales_its_own_term():
    q, qd, qdd = motion(0.0)
    g = DEVICE.gravity_forces(q)
    coriolis = DEVICE.inverse_dynamics(q, qd, np.zeros(12)) - g
    for gains, expected in ((CompensationGains(0.5), 0.5 * g), (CompensationGains(0.0, coriolis=1.0), coriolis),
                            (CompensationGains(1.0, coriolis=0.25), g + 0.25 * coriolis)):
        c = compensating(gains)
        c.set_measured(q.tolist(), qd.tolist(), T0)
        np.testing.assert_allclose(c.cycle(T0).effort, expected, rtol=0, atol=1e-12)


def test_coulomb_friction_is_a_ramp_inside_the_band_and_the_model_outside():
    arm = random_arm(np.random.default_rng(4), 3, friction=False)
    for link in arm["links"]:
        link["friction"] = {"viscous": 0.2, "coulomb": 0.5}
    device = Device(device_from_dict({"name": "f", "arms": [arm]}))
    c = compensating(CompensationGains(0.0, friction=1.0, friction_band=0.01), device=device)
    for qd, expected in ((0.005, 0.2 * 0.005 + 0.25), (-0.02, -0.2 * 0.02 - 0.5), (0.0, 0.0)):
        c.set_measured([0.1] * 3, [qd] * 3, T0)
        np.testing.assert_allclose(c.cycle(T0).effort, [expected] * 3, rtol=0, atol=1e-12)
    assert smooth_friction([0.3], [0.0], [1.0], 0.01) == [1.0]


def test_differentiator_is_causal_first_order_with_its_cutoff():
    """A velocity step: the estimate jumps to (1 − a)/Δt · step and decays with τ = 1/(2π f_c)."""
    d = VelocityDifferentiator(1, cutoff_hz=10.0)
    out = [d.update([0.0 if k < 10 else 1.0], T0 + k * MS)[0] for k in range(200)]
    a = math.exp(-2 * math.pi * 10.0 * 1e-3)
    assert out[:10] == [0.0] * 10  # nothing before the step (causal)
    np.testing.assert_allclose(out[10], (1 - a) / 1e-3)
    np.testing.assert_allclose(out[10 + 16] / out[10], a ** 16)  # decays e-fold in 1/(2π f_c) = 15.9 ms
    d.update([5.0], T0 + 10_000 * MS)  # after a gap longer than 0.2 s: restart, no spike
    assert d.derivative == [0.0]


def test_the_estimator_uses_stamps_holds_its_estimate_and_restarts_on_a_new_cutoff():
    """One home for the q̇, q̈̂ estimate (the controller and replay step DerivativeEstimator through
    derivative_estimator): the stamp times it, else the receipt; a new cut-off restarts the filters
    at the next state, and the controller's cycle uses the estimate held until then."""
    from lagrange_dynamics.feedforward.compensation import DerivativeEstimator, derivative_estimator
    ramp = [(0.001 * k, T0 + k * MS) for k in range(20)]  # q = t: q̇ → 1 rad/s, q̈̂ → 0
    by_stamp, by_receipt = DerivativeEstimator(1, 20.0), DerivativeEstimator(1, 20.0)
    for q, t in ramp:
        stamped = by_stamp.update([q], None, t, t + 7 * MS * (t % 3 == 0))  # receipt jitter ignored
        received = by_receipt.update([q], None, 0, t)
    assert stamped == received and 0.9 < stamped[0][0] < 1.0
    c = compensating(CompensationGains(coriolis=1.0))
    q = np.full(12, 0.1)
    for k in range(10):
        c.set_measured((q + 0.002 * k).tolist(), None, T0 + k * MS)
    held = list(c.derivatives["left"].qd)
    assert held[0] > 1.0 and derivative_estimator(c.derivatives, "left", 6, 20.0) is c.derivatives["left"]
    c.set_parameters({"acceleration_cutoff_hz": 5.0})
    before = c.cycle(T0 + 10 * MS)
    assert c.derivatives["left"].qd == held  # held: no state since the change
    c.set_measured((q + 0.02).tolist(), None, T0 + 11 * MS)
    assert c.derivatives["left"].cutoff_hz == 5.0 and c.derivatives["left"].qd == [0.0] * 6  # restarted
    assert not np.allclose(c.cycle(T0 + 11 * MS).command, before.command)


def test_watchdog_and_limits_apply_in_compensation_mode():
    c = compensating()
    c.set_measured([0.1] * 12, [0.0] * 12, T0)
    assert any(c.cycle(T0).command)
    zero = c.watchdog(T0 + 51 * MS)
    assert zero.zero and not any(zero.command)
    with pytest.raises(StateError, match="left_joint_3"):
        c.set_measured([0.1, 0.1, 0.9] + [0.1] * 9, None, T0 + 60 * MS)


def virtual_work_torque(chain, q, force, h=1e-6):
    """τ_i = F · ∂p/∂q_i (finite differences of the tool position): independent of the Jacobian."""
    out = np.zeros(chain.n)
    for i in range(chain.n):
        dq = np.zeros(chain.n)
        dq[i] = h
        dp = (chain.tool_pose(q + dq)[:3, 3] - chain.tool_pose(q - dq)[:3, 3]) / (2 * h)
        out[i] = force @ dp
    return out


@pytest.mark.parametrize("mode", ["feedforward", "compensation"])
def test_force_feedback_adds_the_wrench_through_the_jacobian_in_both_modes(mode):
    c = FeedforwardController(DEVICE, mode=mode, force_feedback_scale=0.5, wrench_timeout=0.1)
    q = np.linspace(-0.3, 0.3, 12)
    force = np.array([3.0, -2.0, 5.0])
    c.set_measured(q.tolist(), [0.0] * 12, T0)
    c.set_wrench("left", force, [0.0, 0.0, 0.0], "left_base", T0)
    out = c.cycle(T0)
    left = DEVICE.arms["left"]
    base = left.spec.base_frame_matrix
    expected = DEVICE.gravity_forces(q)[LEFT] + 0.5 * virtual_work_torque(left, q[LEFT], base @ force)
    np.testing.assert_allclose(out.effort[LEFT], expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.effort[RIGHT], DEVICE.gravity_forces(q)[RIGHT], rtol=0, atol=1e-12)
    # in the tool frame, a pure torque about the tool axes
    c.set_wrench("right", [0.0, 0.0, 0.0], [0.0, 0.0, 0.3], "right_tool", T0 + MS)
    c.set_measured(q.tolist(), [0.0] * 12, T0 + MS)
    jac = DEVICE.arms["right"].jacobian(q[RIGHT], "tool")
    np.testing.assert_allclose(c.cycle(T0 + MS).effort[RIGHT] - DEVICE.gravity_forces(q)[RIGHT],
                               0.5 * jac[3:].T @ [0.0, 0.0, 0.3], rtol=0, atol=1e-12)


def test_a_stale_wrench_is_dropped_with_a_warning_and_bad_ones_are_refused():
    c = FeedforwardController(DEVICE, mode="compensation", wrench_timeout=0.05, state_timeout=1.0)
    q = [0.1] * 12
    c.set_wrench("left", [1.0, 0.0, 0.0], [0.0] * 3, "left_base", T0)
    c.set_measured(q, [0.0] * 12, T0 + 60 * MS)
    out = c.cycle(T0 + 60 * MS)
    np.testing.assert_allclose(out.effort, DEVICE.gravity_forces(np.asarray(q)), rtol=0, atol=1e-12)
    assert out.level == Level.WARN and "left: wrench 0.060 s old" in out.message and c.counters.stale_wrenches == 1
    assert c.cycle(T0 + 61 * MS).level == Level.OK  # said once
    for args, message in ((("left", [60.0, 0, 0], [0] * 3, "left_base"), "above max_wrench_force 50 N"),
                          (("left", [0] * 3, [0, 6.0, 0], "left_tool"), "above max_wrench_torque 5 N m"),
                          (("left", [math.nan, 0, 0], [0] * 3, "left_base"), "non-finite"),
                          (("left", [0] * 3, [0] * 3, "elbow"), "frame 'elbow'"),
                          (("middle", [0] * 3, [0] * 3, "left_base"), "arm: 'middle'")):
        with pytest.raises(StateError, match=message):
            c.set_wrench(*args, T0)


# --- the node over DDS -------------------------------------------------------------------------------
def test_node_in_compensation_mode_takes_wrenches_and_publishes_tool_poses(tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from ros_harness import RELIABLE, InProcess

    ros = InProcess(mode="compensation", tool_pose_rate_hz=50.0, diagnostics_period=0.2, wrench_timeout=5.0,
                    state_timeout=30.0, record_path=str(tmp_path / "hand.mcap"))
    try:
        poses = []
        ros.peer.node.create_subscription(PoseStamped, "/feedforward/left/tool_pose", poses.append, RELIABLE)
        wrench_pub = ros.peer.node.create_publisher(WrenchStamped, "/feedforward/left/wrench", RELIABLE)
        assert ros.peer.spin_until(lambda: wrench_pub.get_subscription_count() > 0)
        q = np.linspace(-0.3, 0.3, 12)
        ros.peer.diagnostics.clear()
        _, torques = ros.peer.exchange(ros.names, q, np.zeros(12))
        np.testing.assert_allclose(torques.effort, DEVICE.gravity_forces(q), rtol=0, atol=1e-9)
        # the period with that cycle (the periods around it, with no state, say ERROR "no cycle ran")
        with_cycle = lambda: [d.status[0] for d in ros.peer.diagnostics  # noqa: E731
                              if status_values(d.status[0]).get("cycles_in_period", "0") != "0"]
        assert ros.peer.spin_until(with_cycle)
        assert with_cycle()[0].level == b"\x00", with_cycle()[0].message  # no setpoint in compensation: normal
        msg = WrenchStamped()
        msg.header.frame_id = "left_tool"
        msg.wrench.force.x, msg.wrench.force.z = 2.0, -4.0
        wrench_pub.publish(msg)
        assert ros.peer.spin_until(lambda: ros.ff.hand.received["left"] == 1)  # taken by the next cycle
        assert ros.ff.controller.counters.wrench_cycles == 0 and "left" not in ros.ff.controller._wrench
        _, torques = ros.peer.exchange(ros.names, q, np.zeros(12))
        left = DEVICE.arms["left"]
        expected = DEVICE.gravity_forces(q)[LEFT] + left.jacobian(q[LEFT], "tool")[:3].T @ [2.0, 0.0, -4.0]
        np.testing.assert_allclose(np.asarray(torques.effort)[LEFT], expected, rtol=0, atol=1e-9)
        msg.header.frame_id = "map"
        rejected = ros.ff.rejected["wrench"]
        wrench_pub.publish(msg)
        assert ros.peer.spin_until(lambda: ros.ff.hand.received["left"] == 2)
        ros.peer.exchange(ros.names, q, np.zeros(12))  # the cycle takes it, and refuses it
        assert ros.peer.spin_until(lambda: ros.ff.rejected["wrench"] == rejected + 1)
        assert "neither the arm's base frame nor its tool frame ('left_base', 'left_tool')" in ros.ff._last_rejection
        assert ros.peer.spin_until(lambda: len(poses) >= 3)
        pose = poses[-1]
        expected_pose = left.tool_pose(q[LEFT], "base")
        assert pose.header.frame_id == "left_base"
        np.testing.assert_allclose([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z],
                                   expected_pose[:3, 3], rtol=0, atol=1e-12)
        o = pose.pose.orientation
        w, x, y, z = o.w, o.x, o.y, o.z
        rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                             [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                             [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(rotation, expected_pose[:3, :3], rtol=0, atol=1e-12)
        assert ros.peer.spin_until(lambda: status_values(ros.peer.latest_status())["rejected_wrenches"] == "1")
        assert status_values(ros.peer.latest_status())["mode"] == "compensation"
        # mode can change at run time
        ros.ff.set_parameters([rclpy.parameter.Parameter("compensation_gravity", value=0.5)])
        assert ros.ff.controller.gains.gravity == 0.5 and ros.ff.controller.gains.cutoff_hz == 20.0
        bad = ros.ff.set_parameters([rclpy.parameter.Parameter("force_feedback_scale", value=3.0)])[0]
        assert not bad.successful and "force_feedback_scale" in bad.reason
        ros.ff.set_parameters([rclpy.parameter.Parameter("mode", value="feedforward")])
        assert ros.ff.controller.mode == "feedforward"
    finally:
        ros.close()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([tmp_path / "hand.mcap"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        frames = [reader.deserialize(raw, c.msgtype).header.frame_id for c, _, raw in reader.messages()
                  if c.topic == "/feedforward/left/wrench"]
    assert frames == ["left_tool", "map"]  # both wrenches recorded, the refused one too


def test_batched_compensation_equals_the_cycle_form():
    from lagrange_dynamics.feedforward.compensation import compensation_torque, compensation_torques
    arm = random_arm(np.random.default_rng(9), 5, friction=False)
    for link in arm["links"]:
        link["friction"] = {"viscous": 0.1, "coulomb": 0.3}
    device = Device(device_from_dict({"name": "b", "arms": [arm]}))
    chain = device.arms[arm["name"]]
    gains = CompensationGains(0.9, 0.7, 0.5, 0.3, friction_band=0.05)
    rng = np.random.default_rng(10)
    q, qd, qdd = rng.uniform(-1, 1, (3, 40, 5))
    qd[::4] *= 0.01  # inside the friction band too
    batched = compensation_torques(chain, q, qd, qdd, gains)
    for k in range(40):
        single = compensation_torque(chain.generated, chain.params, q[k].tolist(), qd[k].tolist(), qdd[k].tolist(),
                                     gains)
        np.testing.assert_allclose(batched[k], single, rtol=0, atol=1e-12)


def test_implausible_estimates_never_become_torque():
    """Issue 17 point 7: without measured velocity, a position step gives an estimated q̇ above the
    velocity limit; alternating legal ±velocity_limit velocities give q̈̂ far above the acceleration limit.
    Neither is turned into torque: that arm gets its compensation at rest (k_g G(q)), WARN, named."""
    gains = CompensationGains(0.9, 1.0, 1.0, 1.0, cutoff_hz=40.0)
    c = compensating(gains)
    q = np.linspace(-0.3, 0.3, 12)
    c.set_measured(q.tolist(), None, T0)
    c.cycle(T0)
    jumped = q.copy()
    jumped[:6] += 0.2  # the left arm's positions step by 0.2 rad in 1 ms: q̇ estimate ≈ 45 rad/s
    c.set_measured(jumped.tolist(), None, T0 + MS)
    out = c.cycle(T0 + MS)
    np.testing.assert_allclose(out.effort[LEFT], 0.9 * DEVICE.gravity_forces(jumped)[LEFT], rtol=0, atol=1e-12)
    assert out.qd[LEFT] == [0.0] * 6 and out.level == Level.WARN
    assert "left: estimated velocity: left_joint_1" in out.message and "velocity_limit 10" in out.message
    assert c.counters.implausible_estimates == 1
    c2 = compensating(gains)
    for k in range(20):  # each velocity is legal, the derivative between them is not
        sign = 1.0 if k % 2 else -1.0
        qd = (sign * DEVICE.velocity_limit[LEFT]).tolist() + [0.0] * 6
        c2.set_measured(q.tolist(), qd, T0 + k * MS)
        out = c2.cycle(T0 + k * MS)
        if k:
            assert "left: estimated acceleration" in out.message, out.message
            np.testing.assert_allclose(out.effort[LEFT], 0.9 * DEVICE.gravity_forces(q)[LEFT], rtol=0, atol=1e-12)
    assert c2.counters.implausible_estimates == 19
    assert np.max(np.abs(out.command)) < 50.0


def test_batched_estimate_check_equals_the_cycle_form():
    from lagrange_dynamics.feedforward.policy import CyclePolicy
    policy = CyclePolicy(DEVICE)
    rng = np.random.default_rng(3)
    qd, qdd = rng.uniform(-12, 12, (50, 6)), rng.uniform(-250, 250, (50, 6))
    qdd[::3] = 0.0
    qd[1] = np.nan
    mask = policy.estimate_violations(LEFT, qd, qdd)
    single = [policy.estimate_violation(range(6), qd[k].tolist(), qdd[k].tolist()) is not None for k in range(50)]
    assert mask.tolist() == single and any(single) and not all(single)


@pytest.mark.parametrize("frame", ["base", "tool"])
def test_force_feedback_one_home_single_and_batched_forms_agree(frame):
    """Issue 17 point 9: the node's cycle (one state) and replay (a batch) call the same
    force_feedback and wrench_is_fresh; on random inputs the forms agree, and equal s · J(q)ᵀ w."""
    from lagrange_dynamics.feedforward.compensation import force_feedback, wrench_is_fresh
    rng = np.random.default_rng(8)
    chain = DEVICE.arms["left"]
    q = rng.uniform(-0.5, 0.5, (40, 6)) * np.where(np.arange(6) == 2, 0.1, 1.0)
    w = rng.uniform(-3, 3, 6)
    batch = force_feedback(chain, q, w, frame, 0.7)
    for k in range(len(q)):
        np.testing.assert_allclose(force_feedback(chain, q[k], w, frame, 0.7), batch[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch[k], 0.7 * chain.jacobian(q[k], frame).T @ w, rtol=0, atol=1e-12)
    received = rng.integers(0, 10**9, 50)
    now = received + rng.integers(-10, 2 * 10**8, 50)
    fresh = wrench_is_fresh(received, now, 10**8)
    assert fresh.tolist() == [bool(wrench_is_fresh(int(r), int(t), 10**8)) for r, t in zip(received, now)]
    assert wrench_is_fresh(0, 10**8, 10**8) and not wrench_is_fresh(0, 10**8 + 1, 10**8)
