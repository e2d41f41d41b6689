"""The cycle policy and the controller with injected time: every output rule, fast and deterministic
(README "Safety behaviour"). The same rules over real DDS: test_safety_process.py."""

import math
import re

import numpy as np
import pytest
import yaml

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward import FeedforwardController, Level
from lagrange_dynamics.feedforward.messages import TrajectoryFields, take_fields
from lagrange_dynamics.feedforward.rates import InputRate, rate_problems
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.model import device_from_dict

DEVICE = load_device(default_model_path())
NAMES = list(DEVICE.joint_names)
MS = 1_000_000
T0 = 1_000_000_000_000


def unlimited_model_text() -> str:
    """The master device's YAML without its plausibility limits (to reach the model's own non-finite output)."""
    return re.sub(r",\s*position_limits: \[[^]]*\], velocity_limit: [0-9.]+, acceleration_limit: [0-9.]+", "",
                  default_model_path().read_text())


def unlimited_device() -> Device:
    return Device(device_from_dict(yaml.safe_load(unlimited_model_text()), source="unlimited"))


def fields(joints, times, positions, velocities=None, accelerations=None, stamp_ns=0):
    count = len(times)
    positions = np.asarray(positions, float).reshape(count, len(joints))
    empty = np.zeros((count, 0))
    return TrajectoryFields(stamp_ns, list(joints), np.asarray(times, float), positions,
                            empty if velocities is None else np.asarray(velocities, float).reshape(count, -1),
                            empty if accelerations is None else np.asarray(accelerations, float).reshape(count, -1),
                            empty)


def controller(**kw):
    return FeedforwardController(DEVICE, **kw)


def test_each_arm_has_its_own_state_and_freshness():
    """One JointState per arm: the newest state of each arm is used; a silent arm gets zero torque
    while the other runs on; the watchdog stops the silent arm at its own deadline."""
    c = controller(state_timeout=0.05)
    left, right = DEVICE.slices["left"], DEVICE.slices["right"]
    q = np.linspace(-0.3, 0.3, 12)
    c.set_measured(q.tolist(), None, T0, arms=("left",))
    out = c.cycle(T0)  # the right arm was never measured: zero for it
    np.testing.assert_allclose(out.command[left], DEVICE.gravity_forces(q)[left], rtol=0, atol=1e-12)
    assert not any(out.command[right]) and out.level == Level.ERROR and "right: no fresh joint_states" in out.message
    assert c.measured is None  # not every arm measured yet: no start state for trajectories
    for k in range(1, 10):  # the right arm at 100 Hz, the left one silent after T0
        c.set_measured((q + 0.01).tolist(), [0.0] * 12, T0 + 10 * k * MS, arms=("right",))
        out = c.cycle(T0 + 10 * k * MS)
        np.testing.assert_allclose(out.command[right], DEVICE.gravity_forces(q + 0.01)[right], rtol=0, atol=1e-12)
        if 10 * k <= 50:
            np.testing.assert_allclose(out.command[left], DEVICE.gravity_forces(q)[left], rtol=0, atol=1e-12)
        else:
            assert not any(out.command[left]) and "left: no fresh joint_states" in out.message
    assert c.counters.stale_arm_cycles == 1 + 4
    # the watchdog alone: the left arm fresh, the right one stops sending
    c.set_measured(q.tolist(), [0.0] * 12, T0 + 100 * MS, arms=("left",))
    assert not c.cycle(T0 + 100 * MS).zero
    assert c.watchdog_deadline_ns() == T0 + 140 * MS  # the right arm's last state (T0 + 90 ms) + 50 ms
    assert c.watchdog(T0 + 140 * MS) is None
    stop_right = c.watchdog(T0 + 141 * MS)  # a cycle: right zero, left still computed
    assert not stop_right.zero and not any(stop_right.command[right]) and any(stop_right.command[left])
    assert c.watchdog(T0 + 142 * MS) is None and c.watchdog_deadline_ns() == T0 + 150 * MS
    zero = c.watchdog(T0 + 151 * MS)
    assert zero.zero and not any(zero.command) and c.watchdog(T0 + 200 * MS) is None


def test_a_late_watchdog_owes_one_output_per_deadline_passed_decided_at_each_deadline():
    """The watchdog thread woke late (or a state's callback came first): what it sends is what it would
    have sent on time (replay's rule, from receipt times): the arm stop, then the zero, stamped now."""
    left, right = slice(0, 6), slice(6, 12)
    c = controller(state_timeout=0.05)
    q = np.full(12, 0.1)
    c.set_measured(q.tolist(), [0.0] * 12, T0, arms=("right",))
    c.set_measured(q.tolist(), [0.0] * 12, T0 + 10 * MS, arms=("left",))
    on_time = c.cycle(T0 + 10 * MS)
    assert c.watchdog_due(T0 + 50 * MS) == []  # the right arm: stale only after T0 + 50 ms
    owed = c.watchdog_due(T0 + 80 * MS)  # 30 ms late: both deadlines (T0 + 50 ms, T0 + 60 ms) passed
    assert [o.zero for o in owed] == [False, True] and all(o.stamp_ns == T0 + 80 * MS for o in owed)
    assert not any(owed[0].command[right]) and owed[0].command[left] == on_time.command[left]
    assert not any(owed[1].command) and c.watchdog_due(T0 + 90 * MS) == []
    assert c.counters.zero_commands == 1 and c.counters.stale_arm_cycles == 1


def test_watchdog_zero_once_after_state_timeout_then_silence_until_a_fresh_state():
    c = controller(state_timeout=0.05)
    assert c.watchdog(T0) is None and c.cycle(T0) is None  # never a state, nothing commanded: nothing to stop
    c.set_measured([0.1] * 12, [0.0] * 12, T0 + 2 * MS)
    out = c.cycle(T0 + 2 * MS)
    assert not out.zero and any(out.command)
    assert c.watchdog(T0 + 52 * MS) is None  # exactly state_timeout: still fresh
    zero = c.watchdog(T0 + 52 * MS + 1)
    assert zero.zero and zero.level == Level.ERROR and not any(zero.command)
    assert c.watchdog(T0 + 60 * MS) is None and c.cycle(T0 + 61 * MS) is None  # nothing until a fresh state
    c.set_measured([0.1] * 12, [0.0] * 12, T0 + 70 * MS)
    assert any(c.cycle(T0 + 70 * MS).command)
    assert c.counters.zero_commands == 1


@pytest.mark.parametrize("check_stamps", [True, False])
def test_freshness_rule_list_and_array_forms_agree_and_match_the_controller(check_stamps):
    """One rule for when a state goes stale (the node's arm freshness and watchdog, replay's
    per-arm zero and reconstructed watchdog zero): scalar and array forms equal on random inputs,
    and the controller's arm_is_fresh flips exactly there."""
    rng = np.random.default_rng(11)
    c = controller(state_timeout=0.05, check_stamps=check_stamps)
    received = T0 + rng.integers(0, 100 * MS, 400)
    stamp = np.where(rng.random(400) < 0.2, 0, received - rng.integers(-20 * MS, 60 * MS, 400))
    until = c.policy.fresh_until_many(received, stamp, check_stamps)
    assert until.tolist() == [c.policy.fresh_until_ns(int(r), int(s), check_stamps) for r, s in zip(received, stamp)]
    for r, s, u in zip(received[:60].tolist(), stamp[:60].tolist(), until[:60].tolist()):
        if check_stamps and 0 < s and r - s > 50 * MS:
            continue  # refused at receipt (stale by its stamp): never taken
        c.set_measured([0.1] * 12, [0.0] * 12, r, s)
        c.cycle(r)  # commanded: now the watchdog watches it
        assert c.arm_is_fresh("left", u) and not c.arm_is_fresh("left", u + 1)
        assert c.watchdog_deadline_ns() == u


def test_rejected_states_do_not_feed_the_watchdog():
    c = controller(state_timeout=0.05)
    c.set_measured([0.1] * 12, None, T0)
    c.cycle(T0)
    for k in range(1, 10):
        with pytest.raises(StateError, match="left_joint_3 = 0.9 m is outside the model's position_limits"):
            c.set_measured([0.1, 0.1, 0.9] + [0.1] * 9, None, T0 + k * 10 * MS)
    assert c.watchdog(T0 + 51 * MS).zero


def test_non_finite_model_output_is_zeroed_never_clamped():
    c = FeedforwardController(unlimited_device())
    q = [0.0] * 12
    q[2] = 1e308  # the prismatic joint: P = ±inf
    c.set_measured(q, [0.0] * 12, T0)
    assert not np.isfinite(c.device.inverse_dynamics(q, [0.0] * 12, [0.0] * 12)).all()  # P really is not finite
    out = c.cycle(T0)
    assert out.command == [0.0] * 12 and out.effort == [0.0] * 12 and out.non_finite and out.level == Level.ERROR
    assert "non-finite torque from the model (left_joint_" in out.message
    assert c.counters.non_finite == 1 and c.counters.saturations == 0
    command, saturated, finite = c.policy.commands(np.array([[math.inf] * 12, [1e9] * 12]))
    assert (command[0] == 0).all() and not finite[0] and finite[1]
    np.testing.assert_array_equal(command[1], DEVICE.effort_limit)  # finite: clamped


def test_plausibility_limits_with_margin_name_the_joint():
    c = controller(limit_margin=0.1)
    c.set_measured([0.1, 0.1, 0.599] + [0.1] * 9, None, T0)  # 0.5 m + 10 % of the 1 m range
    with pytest.raises(StateError, match=r"position: left_joint_3 = 0.601 m .*\[-0.5, 0.5\] m \(\+ limit_margin 0.1\)"):
        c.set_measured([0.1, 0.1, 0.601] + [0.1] * 9, None, T0)
    with pytest.raises(StateError, match=r"velocity: right_joint_1 = -11.5 rad/s .*velocity_limit 10 rad/s"):
        c.set_measured([0.1] * 12, [0.0] * 6 + [-11.5] + [0.0] * 5, T0)
    accel = np.zeros((1, 12))
    accel[0, 8] = 60.0
    with pytest.raises(StateError, match=r"points\[0\].accelerations: right_joint_3 = 60 m/s² .*acceleration_limit 50"):
        take_fields(fields(NAMES, [0.0], [[0.1] * 12], np.zeros((1, 12)), accel), c, T0)
    array_bad = c.policy.state_violations(np.array([[0.1] * 12, [4.0] + [0.1] * 11]), np.zeros((2, 12)))
    assert array_bad.tolist() == [False, True]


def test_joint_state_checks_list_and_array_forms_agree_on_random_states():
    """One home for the JointState rules (issue 17 point 9): the node's joint_state_to_lists +
    set_measured and replay's chunk decoder refuse the same messages with the same reasons, on
    random layouts (missing, repeated, extra names; short arrays), non-finite and out-of-limit
    values, stale stamps; and accept the others with the same values."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from lagrange_dynamics.feedforward.messages import JointIndex, joint_state_to_lists
    from lagrange_dynamics.replay.engine import ReplayCounts, _decode_states

    rng = np.random.default_rng(7)
    c = controller(state_timeout=0.05)
    index = JointIndex.of_device(DEVICE)
    messages, node_reasons, node_values = [], [], []
    for k in range(400):
        names = list(NAMES)
        fault = rng.integers(0, 9)
        if fault == 1:
            names = names[:6]  # one arm only: accepted
        elif fault == 2:
            names = names[:5] + names[6:]  # an arm incomplete
        elif fault == 3:
            names = names + [names[3]]
        elif fault == 4:
            names = names + ["gripper"]  # an extra joint: ignored
        q = rng.uniform(-0.4, 0.4, len(names))
        qd = rng.uniform(-1.0, 1.0, len(names)) if rng.random() < 0.7 else np.zeros(0)
        if fault == 5:
            q[rng.integers(len(q))] = rng.choice([np.nan, np.inf, 4.0, 1e308])
        elif fault == 6 and qd.size:
            qd[rng.integers(len(qd))] = rng.choice([np.nan, -np.inf, 40.0])
        elif fault == 7:
            q = q[:-1]
        msg = JointState(name=names, position=q.tolist(), velocity=qd.tolist())
        stamp = T0 + k * MS - (int(rng.integers(0, 100)) * MS if rng.random() < 0.3 else 0)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        if fault == 8:
            msg.effort = [0.0]
        messages.append(serialize_message(msg))
        try:
            arms, q_list, qd_list = joint_state_to_lists(msg, index)
            c.set_measured(q_list, qd_list, T0 + k * MS, stamp, arms)
        except StateError as exc:
            node_reasons.append(str(exc))
        else:
            node_values.append((k, q_list, qd_list))
    replay_reasons = []

    class EveryReason(ReplayCounts):  # the report keeps five; here every refusal is compared
        def reject(self, topic, reason):
            replay_reasons.append(reason)
            super().reject(topic, reason)

    replay_check = controller(state_timeout=0.05)
    states = _decode_states(DEVICE, messages, T0 + np.arange(400) * MS, replay_check, "/joint_states", EveryReason())
    assert len(node_reasons) > 60 and len({r.split(":")[0] for r in node_reasons}) >= 5, node_reasons
    assert sorted(replay_reasons) == sorted(node_reasons)
    assert states.valid.sum() == len(node_values)
    for k, q_list, qd_list in node_values:
        columns = states.updated[k].repeat(6)
        np.testing.assert_array_equal(states.q[k][columns], np.asarray(q_list)[columns])
        if qd_list is not None:
            np.testing.assert_array_equal(states.qd[k][columns], np.asarray(qd_list)[columns])


def test_stale_stamp_is_refused_naming_the_offset_and_the_parameter():
    c = controller(state_timeout=0.05)
    with pytest.raises(StateError, match=r"header.stamp: 0.1000 s old .*check_state_stamps false"):
        c.set_measured([0.1] * 12, None, T0, stamp_ns=T0 - 100 * MS)
    c.set_measured([0.1] * 12, None, T0, stamp_ns=T0 + 5 * MS)  # in the future: not on the node's clock
    c.set_measured([0.1] * 12, None, T0, stamp_ns=T0 - 40 * MS)
    assert c.cycle(T0) is not None
    assert c.watchdog(T0 + 11 * MS).zero  # by its stamp the state is 51 ms old now
    off = controller(state_timeout=0.05, check_stamps=False)
    off.set_measured([0.1] * 12, None, T0, stamp_ns=T0 - 100 * MS)
    assert off.cycle(T0).command
    stale = off.policy.stale_mask(np.array([T0 - 100 * MS, T0 - 10 * MS, 0, T0 + MS]), np.full(4, T0))
    assert stale.tolist() == [True, False, False, False]


def test_empty_trajectory_holds_the_measured_position_of_the_arms_it_names():
    c = controller()
    q_m = np.linspace(-0.3, 0.3, 12)
    c.set_measured(q_m.tolist(), [0.2] * 12, T0)
    rng = np.random.default_rng(0)
    take_fields(fields(NAMES, [0.0], [rng.uniform(-0.5, 0.5, 12) * 0.5], [rng.uniform(-1, 1, 12)],
                       [rng.uniform(-1, 1, 12)]), c, T0)
    moving = c.cycle(T0 + MS).command
    take_fields(fields(NAMES[:6], [], np.zeros((0, 6))), c, T0 + 2 * MS)  # stop the left arm
    out = c.cycle(T0 + 3 * MS)
    np.testing.assert_allclose(out.q[:6], q_m[:6], rtol=0, atol=0)
    np.testing.assert_allclose(out.effort[:6], DEVICE.gravity_forces(q_m)[:6], rtol=0, atol=1e-12)
    assert out.command[6:] == moving[6:] and out.level == Level.OK
    c.setpoints.set_timeout(0.001)
    c.set_measured(q_m.tolist(), [0.2] * 12, T0 + 5_000 * MS)
    assert "left" not in c.cycle(T0 + 5_000 * MS).message  # a hold never times out (the right arm's stream did)
    take_fields(fields([], [], np.zeros((0, 0))), c, T0 + 5_001 * MS)  # no joint names: every arm
    c.set_measured((q_m + 0.1).tolist(), [0.2] * 12, T0 + 5_002 * MS)  # held where the arms were
    np.testing.assert_allclose(c.cycle(T0 + 5_002 * MS).effort, DEVICE.gravity_forces(q_m), rtol=0, atol=1e-12)


def test_trajectory_that_ends_in_the_past_is_refused_naming_its_stamp():
    c = controller()
    c.set_measured([0.0] * 12, None, T0)
    with pytest.raises(StateError, match=r"header.stamp: 999.900000000 s .* ends 0.098 s in the past"):
        take_fields(fields(NAMES, [0.001, 0.002], np.zeros((2, 12)), stamp_ns=T0 - 100 * MS), c, T0)
    take_fields(fields(NAMES, [0.001, 0.2], np.zeros((2, 12)), stamp_ns=T0 - 100 * MS), c, T0)  # still running


def test_replay_arrays_and_node_lists_give_the_same_commands():
    c = controller(torque_scale=0.7)
    rng = np.random.default_rng(4)
    effort = rng.uniform(-120, 120, (50, 12))
    effort[7, 3] = np.nan
    command, saturated, finite = c.policy.commands(effort)
    for row in range(50):
        result = c.policy.command(effort[row].tolist())
        np.testing.assert_array_equal(command[row], result.command)
        assert finite[row] == result.finite
        if result.finite:
            assert [NAMES[k] for k in np.nonzero(saturated[row])[0]] == result.saturated


def test_losses_are_counted_from_the_stamps_of_a_periodic_stream_only():
    rate = InputRate()
    stamps = [T0 + k * MS for k in range(1000) if k not in (10, 11, 12, 500)]  # four states never arrived
    for s in stamps:
        rate.add(s)
    summary = rate.summary()
    assert summary["count"] == 996 and summary["lost"] == 4 and summary["regular"]
    assert summary["interval_s"] == pytest.approx(1e-3)
    rng = np.random.default_rng(0)  # a simulator catching up: irregular, says nothing about losses
    for s in np.cumsum(rng.choice([1, 1, 2, 5], 500)) * MS + T0 + 10 ** 10:
        rate.add(int(s))
    irregular = rate.summary()
    assert irregular["lost"] == 0 and not irregular["regular"]


def test_a_publisher_pausing_is_a_pause_not_losses_and_a_stall_of_the_node_is_losses():
    """Seen in a start-up test: a 500 Hz stream with one 3 s pause was "1495 joint_states lost before
    the node" and "cycle rate 471 Hz below 90 % of the input rate 1966 Hz". A gap longer than the
    pause threshold (the node's state_timeout) after which the next state came as fresh as the others
    is a pause; shorter gaps still count as losses. Review: a stall of the node looks the same in the
    stamps, but the state it takes next is an old one from its queue: that gap stays losses."""
    latency = 300_000  # receipt − stamp of a state taken at once [ns]
    rate = InputRate()
    stamps = [T0 + k * 2 * MS for k in range(500) if k != 100]  # one state lost
    stamps = stamps[:250] + [s + 3 * 10 ** 9 for s in stamps[250:]]  # and a 3 s pause
    for s in stamps:
        rate.add(s, receipt_ns=s + latency)
    summary = rate.summary(pause_ns=50 * MS)
    assert (summary["lost"], summary["pauses"], rate.pauses_total) == (1, 1, 1)
    old = InputRate()  # without a threshold every gap is losses (the old reading)
    for s in stamps:
        old.add(s)
    assert old.summary()["lost"] == 1 + 1500 and old.pauses_total == 0
    # a 100 ms stall of the node at 1 kHz: 90 states dropped from its queue of 10, which it takes in a
    # burst when it runs again, the first of them 10 ms old at receipt
    stalled = InputRate()
    for k in range(1000):
        stamp = T0 + k * MS
        if 400 <= k < 490:
            continue  # dropped: the queue was full
        receipt = stamp + latency if not 490 <= k < 500 else T0 + 500 * MS + (k - 490) * 20_000
        stalled.add(stamp, receipt_ns=receipt)
    summary = stalled.summary(pause_ns=50 * MS)
    assert (summary["lost"], summary["pauses"]) == (90, 0), summary
    assert "90 joint_states lost before the node" in rate_problems(
        trigger="joint_states", period_s=1.0, cycles=910, compute_p99_us=80.0, inputs=summary, rate_hz=1000.0)[2][-1]


def test_rate_rules_warn_on_slow_cycles_long_compute_and_losses():
    healthy = {"count": 1000, "lost": 0, "interval_s": 1e-3, "regular": True}
    assert rate_problems(trigger="joint_states", period_s=1.0, cycles=1000, compute_p99_us=80.0,
                         inputs=healthy, rate_hz=1000.0)[2] == []
    expected, achieved, problems = rate_problems(trigger="joint_states", period_s=1.0, cycles=9, compute_p99_us=120_000.0,
                                                 inputs={"count": 9, "lost": 991, "interval_s": 1e-3, "regular": True},
                                                 rate_hz=1000.0)
    assert (expected, achieved) == (1000.0, 9.0)
    assert any("cycle rate 9 Hz below 90 % of the input rate 1000 Hz" in p for p in problems)
    assert any("compute time (CPU) p99 120000 us above half the cycle period (1.00 ms: the period of the states as "
               "they arrived, 1000 Hz)" in p for p in problems)
    assert any("991 joint_states lost before the node" in p for p in problems)
    timer = rate_problems(trigger="timer", period_s=1.0, cycles=850, compute_p99_us=100.0, inputs=healthy,
                          rate_hz=1000.0)[2]
    assert timer == ["cycle rate 850 Hz below 90 % of the timer rate 1000 Hz"]


def test_waiting_for_a_cpu_is_not_called_compute_time():
    """Issue 28 point 8: a healthy demo said "compute time p99 3884 us" of a cycle that computes
    in ~80 us: the wall time, most of it waiting beside the other processes on two cores. The CPU
    time is judged against half the period, the answer time against the whole period, each named."""
    healthy = {"count": 1000, "lost": 0, "interval_s": 1e-3, "regular": True}
    judge = lambda compute, answer: rate_problems(trigger="joint_states", period_s=1.0, cycles=1000,  # noqa: E731
                                                  compute_p99_us=compute, inputs=healthy, rate_hz=1000.0,
                                                  answer_p99_us=answer)[2]
    assert judge(80.0, 700.0) == []  # late, but before the next state
    waited = judge(80.0, 3884.0)
    assert len(waited) == 1 and waited[0].startswith("answer time p99 3884 us above the cycle period (1.00 ms")
    assert "the compute itself p99 80 us: the cycle waited for a CPU" in waited[0] and "compute time" not in waited[0]
    slow = judge(600.0, 3884.0)  # the cycle itself too slow: said once, as that
    assert len(slow) == 1 and slow[0].startswith("compute time (CPU) p99 600 us above half the cycle period")


def test_cycle_times_keep_cpu_and_wall_apart():
    from lagrange_dynamics.feedforward import CycleTimes
    times = CycleTimes()
    for k in range(100):
        times.add(80_000, 80_000 + 30_000 * k)
    summary = times.summary()
    assert summary["count"] == 100 and summary["p99_us"] == pytest.approx(80.0)
    assert summary["answer_max_us"] == pytest.approx(80.0 + 30.0 * 99) and summary["answer_p99_us"] > 2900.0
    assert times.summary()["count"] == 0  # a new window
    times.add(5_000)
    assert times.summary()["answer_p99_us"] == pytest.approx(5.0)  # without a wall time: the same


def test_losses_by_dds_sequence_number_where_known():
    rate = InputRate()
    for seq in [5, 6, 7, 10, 11, 15]:  # 8, 9, 12, 13, 14 never arrived
        rate.add(0, sequence=seq)
    assert rate.summary()["lost"] == 5
    for seq in [16, 17, 3, 18]:  # a second publisher: the numbers say nothing any more
        rate.add(0, sequence=seq)
    assert rate.summary()["lost"] == 0


@pytest.mark.parametrize("has_velocity", [True, False])
def test_hold_is_gravity_compensation_in_measured_mode_too(has_velocity):
    """Issue 17 point 8: in ``measured`` mode an empty trajectory's hold gives G(q) at the measured
    position, not U(q, q̇) with the Coriolis and friction terms of the measured velocity."""
    c = FeedforwardController(DEVICE, state_source="measured")
    q_m = np.linspace(-0.3, 0.3, 12)
    qd_m = [0.8] * 12 if has_velocity else None
    c.set_measured(q_m.tolist(), qd_m, T0)
    take_fields(fields([], [], np.zeros((0, 0))), c, T0 + MS)  # stop every arm
    q_later = q_m + 0.05  # the arms sag a little: compensation is at the measured position
    c.set_measured(q_later.tolist(), qd_m, T0 + 2 * MS)
    out = c.cycle(T0 + 2 * MS)
    np.testing.assert_allclose(out.effort, DEVICE.gravity_forces(q_later), rtol=0, atol=1e-12)
    assert out.qd == [0.0] * 12 and out.level == Level.OK, out.message
    moving = DEVICE.inverse_dynamics(q_later, np.full(12, 0.8), np.zeros(12))
    assert not np.allclose(moving, out.effort)  # the measured velocity would have changed the torque
