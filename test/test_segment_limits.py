"""Every sampled setpoint obeys the rules a point obeys (issue 27 point 2), with injected time.

The segment polynomials' extrema against closed-form values; a trajectory whose lead segment (from
the start state to its first point) or a segment between points leaves the limits is refused at
take, naming segment, joint, value and limit, and the arm keeps its previous setpoint source; a
sampled setpoint outside the limits at cycle time (the limits narrowed after take) gives that arm
gravity compensation with ERROR; the trajectory feedforward node checks the segments between
points. A property test: every accepted trajectory samples inside the limits everywhere, and
every refused one reaches outside where the refusal says. Over real DDS: test_segment_limits_process.py.
"""

import re
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.errors import SetpointLimitError, StateError
from lagrange_dynamics.feedforward import FeedforwardController, Level
from lagrange_dynamics.feedforward.effort_trajectory import point_efforts
from lagrange_dynamics.feedforward.messages import TrajectoryFields, take_fields, trajectory_intake
from lagrange_dynamics.feedforward.policy import SAMPLE_TOLERANCE
from lagrange_dynamics.feedforward.segment_extrema import extrema, hull
from lagrange_dynamics.feedforward.trajectory import TrajectoryPoints

DEVICE = load_device(default_model_path())
NAMES = list(DEVICE.joint_names)
LEFT = NAMES[:6]
MS = 1_000_000
T0 = 1_000_000_000_000
PRISMATIC = np.arange(12) % 6 == 2
Q = np.where(PRISMATIC, 0.1, 0.3)  # a plausible posture


def fields(joints, times, positions, velocities=None, accelerations=None, stamp_ns=0) -> TrajectoryFields:
    count = len(times)
    empty = np.zeros((count, 0))
    as_rows = lambda values: empty if values is None else np.asarray(values, float).reshape(count, -1)  # noqa: E731
    return TrajectoryFields(stamp_ns, list(joints), np.asarray(times, float),
                            np.asarray(positions, float).reshape(count, len(joints)), as_rows(velocities),
                            as_rows(accelerations), empty)


def one_segment(times, positions, velocities=None, accelerations=None):
    """(coefficients (S, 6, 1), durations (S,)) of a one-joint trajectory."""
    col = lambda v: None if v is None else np.asarray(v, float)[:, None]  # noqa: E731
    points = TrajectoryPoints(times, col(positions), col(velocities), col(accelerations))
    return points.coefficients, np.diff(points.times)


def ranges(coefficients, durations, derivative):
    low, low_at, high, high_at = extrema(coefficients, durations, derivative)
    return low[0, 0], low_at[0, 0], high[0, 0], high_at[0, 0]


# --- the extrema, against closed forms -------------------------------------------------------------------
def test_cubic_rest_to_rest_extrema_are_the_closed_forms():
    """q = p0 + h (3s² − 2s³): q̇ peaks at 1.5 h/T at T/2; q̈ = ±6 h/T² at the ends (the issue's lead segment)."""
    h, T = 0.5, 0.02
    c, d = one_segment([0.0, T], [0.3, 0.3 + h], [0.0, 0.0])
    assert ranges(c, d, 0) == pytest.approx((0.3, 0.0, 0.3 + h, T), rel=1e-12, abs=1e-15)
    low, _, high, high_at = ranges(c, d, 1)
    assert high == pytest.approx(1.5 * h / T, rel=1e-12) and high_at == pytest.approx(T / 2, rel=1e-9)
    assert low == pytest.approx(0.0, abs=1e-9)
    assert ranges(c, d, 2) == pytest.approx((-6 * h / T ** 2, T, 6 * h / T ** 2, 0.0), rel=1e-12)


def test_cubic_overshoot_between_points_is_found_inside_the_segment():
    """From 0 to 0 with q̇ = v at both ends: q = vT(s − 3s² + 2s³), extrema at s = (1 ∓ 1/√3)/2,
    q = ±vT/(6√3): both points are at 0, the segment is not."""
    v, T = 2.0, 0.5
    c, d = one_segment([0.0, T], [0.0, 0.0], [v, v])
    s_max, s_min = (1 - 1 / np.sqrt(3)) / 2, (1 + 1 / np.sqrt(3)) / 2
    low, low_at, high, high_at = ranges(c, d, 0)
    assert high == pytest.approx(v * T / (6 * np.sqrt(3)), rel=1e-12)
    assert low == pytest.approx(-v * T / (6 * np.sqrt(3)), rel=1e-12)
    assert (high_at, low_at) == pytest.approx((s_max * T, s_min * T), rel=1e-9)
    low, low_at, high, high_at = ranges(c, d, 1)  # q̇ = v(1 − 6s + 6s²): minimum −v/2 at T/2
    assert (low, low_at, high) == pytest.approx((-v / 2, T / 2, v), rel=1e-12)


def test_quintic_rest_to_rest_extrema_are_the_closed_forms():
    """q = p0 + h (10s³ − 15s⁴ + 6s⁵): q̇ peaks at 15h/(8T) at T/2; q̈ = ±10h/(√3 T²) at s = 1/2 ∓ √3/6."""
    h, T = 0.8, 0.4
    c, d = one_segment([0.0, T], [-0.2, -0.2 + h], [0.0, 0.0], [0.0, 0.0])
    low, _, high, high_at = ranges(c, d, 1)
    assert high == pytest.approx(15 * h / (8 * T), rel=1e-12) and high_at == pytest.approx(T / 2, rel=1e-9)
    assert low == pytest.approx(0.0, abs=1e-9)
    low, low_at, high, high_at = ranges(c, d, 2)
    peak = 10 * h / (np.sqrt(3) * T ** 2)
    assert (high, low) == pytest.approx((peak, -peak), rel=1e-12)
    assert (high_at, low_at) == pytest.approx(((0.5 - np.sqrt(3) / 6) * T, (0.5 + np.sqrt(3) / 6) * T), rel=1e-9)


def test_quintic_position_extrema_at_the_roots_of_a_quartic_velocity():
    """q̇ = 5 (τ − 1/5)(τ − 4/5)(τ² + 1) on [0, 9/10]: two real roots inside, a complex pair; q from its
    integral, exact in fractions: the maximum at 1/5 and the minimum at 4/5, beyond both ends."""
    r1, r2, T = Fraction(1, 5), Fraction(4, 5), Fraction(9, 10)
    velocity = [5 * r1 * r2, -5 * (r1 + r2), 5 * (r1 * r2 + 1), -5 * (r1 + r2), Fraction(5)]  # ascending powers
    position = [Fraction(0)] + [a / (k + 1) for k, a in enumerate(velocity)]  # q(0) = 0
    q = lambda t: sum(a * t ** k for k, a in enumerate(position))  # noqa: E731
    assert q(r1) > max(q(Fraction(0)), q(T)) and q(r2) < min(q(Fraction(0)), q(T))  # the interior wins
    coefficients = np.array([float(a) for a in position])[None, :, None]
    low, low_at, high, high_at = ranges(coefficients, np.array([float(T)]), 0)
    assert high == pytest.approx(float(q(r1)), rel=1e-13) and high_at == pytest.approx(0.2, abs=1e-9)
    assert low == pytest.approx(float(q(r2)), rel=1e-13) and low_at == pytest.approx(0.8, abs=1e-9)


def test_a_double_root_and_a_constant_segment_are_handled():
    """q̇ = (τ − ½)² touches zero (rounding may split the root into a complex pair): q is monotone,
    its extrema are the ends; a constant segment has its value everywhere."""
    coefficients = np.array([0.0, 0.25, -0.5, 1.0 / 3.0, 0.0, 0.0])[None, :, None]  # ∫ (τ − ½)² dτ
    assert ranges(coefficients, np.array([1.0]), 0) == pytest.approx((0.0, 0.0, 1 / 12, 1.0), abs=1e-15)
    low, _, high, high_at = ranges(coefficients, np.array([1.0]), 1)  # q̇ itself: 0 at ½, ¼ at both ends
    assert low == pytest.approx(0.0, abs=1e-15) and high == pytest.approx(0.25, abs=1e-15)
    c, d = one_segment([0.0, 2.0], [0.4, 0.4], [0.0, 0.0], [0.0, 0.0])
    assert ranges(c, d, 0)[::2] == pytest.approx((0.4, 0.4), abs=1e-15)
    assert ranges(c, d, 2)[::2] == pytest.approx((0.0, 0.0), abs=1e-15)


@pytest.mark.parametrize("order", [1, 3, 5])
def test_the_hull_contains_the_exact_range_and_the_exact_range_contains_dense_samples(order):
    rng = np.random.default_rng(order)
    count = 200
    times = np.cumsum(rng.uniform(0.002, 0.3, count))
    rows = rng.uniform(-1, 1, (3, count, 4))
    points = TrajectoryPoints(times, rows[0], rows[1] if order > 1 else None, rows[2] if order > 3 else None)
    durations = np.diff(points.times)
    for r, (hull_low, hull_high) in enumerate(hull(points.coefficients, durations)):
        low, _, high, _ = extrema(points.coefficients, durations, r)
        scale = max(1.0, float(np.abs(hull_high).max()))
        assert (hull_low <= low + 1e-12 * scale).all() and (hull_high >= high - 1e-12 * scale).all()
        for k in range(0, count - 1, 17):
            tau = np.linspace(0.0, durations[k], 501)
            basis = np.stack([tau ** j for j in range(6)], axis=1)
            derivative = np.polynomial.polynomial.polyder(points.coefficients[k], r, axis=0)
            values = basis[:, :derivative.shape[0]] @ derivative  # (501, 4)
            assert (values.max(axis=0) <= high[k] + 1e-12 * scale).all()
            assert (values.min(axis=0) >= low[k] - 1e-12 * scale).all()


# --- refusal at take ------------------------------------------------------------------------------------
def the_issue_example():
    """One point 0.5 rad from the measured pose (revolute joints; the prismatic ones stay) at 20 ms,
    at rest: inside every position and velocity limit, a cubic lead of 37.5 rad/s and 7500 rad/s²."""
    target = Q + np.where(PRISMATIC, 0.0, 0.5)
    return fields(NAMES, [0.02], [target], [np.zeros(12)])


def test_the_issue_example_is_refused_at_take_naming_lead_joint_value_and_limit():
    c = FeedforwardController(DEVICE, state_source="measured")
    c.set_measured(Q.tolist(), [0.0] * 12, T0)
    previous = fields(NAMES, [0.0], [Q], [np.zeros(12)], [np.full(12, 1.0)])  # streaming, at the measured pose
    take_fields(previous, c, T0)
    before = c.active_trajectories()
    with pytest.raises(SetpointLimitError) as refused:
        take_fields(the_issue_example(), c, T0 + MS)
    message = str(refused.value)
    assert message.startswith("segments[lead] (the start state → points[0]): velocity")
    assert "left_joint_1 = 37.5 rad/s is outside the model's velocity_limit 10 rad/s (+ limit_margin 0.05)" in message
    assert refused.value.at_s == pytest.approx(0.01)
    assert c.active_trajectories() == before  # the arms keep their previous setpoint source
    out = c.cycle(T0 + 2 * MS)
    np.testing.assert_allclose(out.qd, np.full(12, 0.0))  # measured, at rest: the streaming setpoint's q̈_d drives
    assert not out.saturated


def test_the_lead_starts_at_the_current_setpoint_where_there_is_one():
    """0.3 rad in 100 ms from rest: a cubic of 4.5 rad/s and 180 rad/s² (bound 210), taken. The same
    point from a streaming setpoint moving away at 5 rad/s: q̈(0) = 2 (3h − 2 v0 T) / T² = 380 rad/s²,
    refused: the lead starts at the current setpoint's q, q̇, not at the measured state."""
    target = Q + np.where(PRISMATIC, 0.0, 0.3)
    point = fields(NAMES, [0.1], [target], [np.zeros(12)])
    c = FeedforwardController(DEVICE)
    c.set_measured(Q.tolist(), [0.0] * 12, T0)
    take_fields(point, c, T0)
    c = FeedforwardController(DEVICE)
    c.set_measured(Q.tolist(), [0.0] * 12, T0)
    take_fields(fields(NAMES, [0.0], [Q], [np.where(PRISMATIC, 0.0, -5.0)]), c, T0)
    with pytest.raises(SetpointLimitError, match=re.escape("segments[lead] (the start state → points[0]): "
                                                            "acceleration at time_from_start 0 s: left_joint_1 = 380 rad/s²")):
        take_fields(point, c, T0 + MS)


def test_a_segment_between_points_is_refused_naming_its_index():
    """Points at rest well inside the limits, 0.4 rad apart in 50 ms: cubic peak 12 rad/s > 10.5."""
    c = FeedforwardController(DEVICE)
    c.set_measured(Q.tolist(), [0.0] * 12, T0)
    positions = np.stack([Q, Q, Q + np.where(PRISMATIC, 0.0, 0.4)])
    with pytest.raises(SetpointLimitError, match=re.escape("segments[1] (points[1] → points[2]): velocity at "
                                                            "time_from_start 1.025 s: left_joint_1 = 12 rad/s")):
        take_fields(fields(NAMES, [0.0, 1.0, 1.05], positions, np.zeros((3, 12))), c, T0)
    assert c.active_trajectories() == {}
    with pytest.raises(SetpointLimitError, match=r"segments\[1\].*acceleration at time_from_start 1 s: "
                                                 r"left_joint_1 = 960 rad/s²"):
        c.configure(limit_margin=0.25)  # 12 rad/s passes now; 6 · 0.4 / 0.05² = 960 rad/s² does not
        take_fields(fields(NAMES, [0.0, 1.0, 1.05], positions, np.zeros((3, 12))), c, T0)


def test_position_overshoot_of_a_quintic_is_refused():
    """Both points at 0.5 m on the prismatic joint (bound 0.55 m with the margin), leaving at 2 m/s:
    the quintic goes over the bound between them."""
    c = FeedforwardController(DEVICE)
    c.set_measured(Q.tolist(), [0.0] * 12, T0)
    p = np.tile(Q, (2, 1))
    p[:, 2] = 0.5
    v = np.zeros((2, 12))
    v[0, 2] = 1.9
    with pytest.raises(SetpointLimitError) as refused:
        take_fields(fields(NAMES, [0.0, 0.3], p, v, np.zeros((2, 12))), c, T0)
    found = re.search(r"^segments\[0\] \(points\[0\] → points\[1\]\): position at time_from_start ([0-9.]+) s: "
                      r"left_joint_3 = ([0-9.]+) m is outside the model's position_limits \[-0.5, 0.5\] m", str(refused.value))
    assert found, refused.value
    points = TrajectoryPoints([0.0, 0.3], p[:, 2:3], v[:, 2:3], np.zeros((2, 1)))
    tau = np.linspace(0.0, 0.3, 300_001)
    dense = sum(points.coefficients[0, j, 0] * tau ** j for j in range(6))
    assert float(found[2]) == pytest.approx(dense.max(), rel=1e-6) and dense.max() > 0.55
    assert float(found[1]) == pytest.approx(tau[np.argmax(dense)], abs=1e-5)


# --- fall-back at sample time ---------------------------------------------------------------------------
def test_a_sampled_setpoint_outside_narrowed_limits_gives_gravity_with_error():
    """A streaming setpoint at 10.4 rad/s, legal with limit_margin 0.05 (bound 10.5); limit_margin
    set to 0 (bound 10): that arm gets gravity compensation at the measured q, ERROR naming joint and
    value; the other arm runs on its setpoint."""
    c = FeedforwardController(DEVICE)
    q_m = Q + 0.01
    c.set_measured(q_m.tolist(), [0.0] * 12, T0)
    qd = np.where(PRISMATIC, 0.0, 0.5)
    qd[1] = 10.4
    take_fields(fields(NAMES, [0.0], [Q], [qd], [np.zeros(12)]), c, T0)
    assert c.cycle(T0 + MS).level == Level.OK
    c.configure(limit_margin=0.0)
    out = c.cycle(T0 + 2 * MS)
    assert out.level == Level.ERROR
    assert "left: sampled setpoint velocity: left_joint_2 = 10.4 rad/s is outside the model's velocity_limit 10 rad/s" \
        in out.message and out.message.endswith("gravity compensation")
    np.testing.assert_allclose(out.effort[:6], DEVICE.gravity_forces(q_m)[:6], rtol=0, atol=1e-12)
    right = DEVICE.inverse_dynamics(Q, qd, np.zeros(12))[6:]
    np.testing.assert_allclose(out.effort[6:], right, rtol=0, atol=1e-9)
    assert c.counters.implausible_setpoints == 1
    c.configure(limit_margin=0.05)
    assert c.cycle(T0 + 3 * MS).level == Level.OK  # inside again: the setpoint drives again


def test_the_sample_check_lists_and_arrays_agree_and_allow_only_rounding():
    c = FeedforwardController(DEVICE, limit_margin=0.0)
    policy = c.policy
    rng = np.random.default_rng(3)
    part = DEVICE.slices["right"]
    indices = list(range(12))[part]
    bound = DEVICE.velocity_limit[part]
    q = np.tile(Q[part], (400, 1))
    qd = rng.uniform(-1.0, 1.0, (400, 6)) * bound * (1 + rng.choice([0.0, 0.5, 2.0, 4.0], (400, 1)) * SAMPLE_TOLERANCE)
    qdd = np.zeros((400, 6))
    qd[5, 0] = np.nan
    arrays = policy.setpoint_violations(part, q, qd, qdd)
    lists = [policy.setpoint_violation(indices, q[k].tolist(), qd[k].tolist(), qdd[k].tolist()) is not None
             for k in range(400)]
    assert arrays.tolist() == lists
    assert arrays[5] and 0 < arrays.sum() < 400
    at_bound = np.tile(bound * (1 + 0.9 * SAMPLE_TOLERANCE), (1, 1))
    assert not policy.setpoint_violations(part, q[:1], at_bound, qdd[:1]).any()  # rounding: not a fault


# --- the trajectory feedforward node's check ------------------------------------------------------------
def test_effort_trajectories_check_the_segments_between_points():
    """No current state there: the lead segment is JTC's; the segments between points are checked."""
    c = FeedforwardController(DEVICE)
    positions = np.stack([Q, Q + np.where(PRISMATIC, 0.0, 2.0)])  # 2 rad in 0.25 s at rest: 12 rad/s, 192 rad/s²
    fast = fields(NAMES, [1.0, 1.25], positions, np.zeros((2, 12)))
    with pytest.raises(SetpointLimitError, match=re.escape("segments[0] (points[0] → points[1]): velocity")):
        point_efforts(fast, DEVICE, c.policy)
    slow = fields(NAMES, [0.02, 1.25], positions, np.zeros((2, 12)))  # 0.02 s from JTC's state: not ours to check
    assert point_efforts(slow, DEVICE, c.policy).effort.shape == (2, 12)


# --- the property -----------------------------------------------------------------------------------------
def _outside(policy, part, q, qd, qdd, shrink: float) -> np.ndarray:
    """(N,) rows with a value beyond its bound narrowed by ``shrink`` (a fraction of the bound)."""
    narrow = lambda b: b - shrink * np.maximum(1.0, np.abs(np.where(np.isfinite(b), b, 0.0)))  # noqa: E731
    lower, upper = policy.lower[part], policy.upper[part]
    return ((q < -narrow(-lower)) | (q > narrow(upper)) | (np.abs(qd) > narrow(policy.velocity_bound[part]))
            | (np.abs(qdd) > narrow(policy.acceleration_bound[part]))).any(axis=1)


@st.composite
def trajectories(draw):
    """A left-arm trajectory: 1–4 points inside the limits (positions, and velocities and
    accelerations, scaled towards them by drawn factors), linear, cubic or quintic, 5 ms to 2 s
    apart, reached from a measured state inside the limits."""
    order = draw(st.sampled_from([1, 3, 5]))
    count = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    reach = draw(st.sampled_from([0.05, 0.3, 0.8, 1.0]))  # of the position range
    speed = draw(st.sampled_from([0.01, 0.1, 0.5, 1.0]))  # of the velocity and acceleration bounds
    rng = np.random.default_rng(seed)
    part = DEVICE.slices["left"]
    lo, hi = DEVICE.position_limits[part, 0], DEVICE.position_limits[part, 1]
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    pick = lambda n, bound, scale: rng.uniform(-1, 1, (n, 6)) * bound * scale  # noqa: E731
    positions = centre + pick(count, half, reach)
    velocities = pick(count, DEVICE.velocity_limit[part], speed) if order > 1 else None
    accelerations = pick(count, DEVICE.acceleration_limit[part], speed) if order > 3 else None
    first = draw(st.sampled_from([0.0, 0.005, 0.02, 0.2, 1.0]))
    gaps = rng.uniform(0.005, draw(st.sampled_from([0.05, 0.4, 2.0])), count - 1)
    times = first + np.concatenate([[0.0], np.cumsum(gaps)])
    q0 = centre + pick(1, half, reach)[0]
    qd0 = pick(1, DEVICE.velocity_limit[part], speed)[0]
    return fields(LEFT, times, positions, velocities, accelerations), q0, qd0


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(trajectories())
def test_accepted_trajectories_sample_inside_the_limits_and_refused_ones_reach_outside(case):
    trajectory_fields, q0, qd0 = case
    c = FeedforwardController(DEVICE)
    q, qd = Q.copy(), np.zeros(12)
    q[:6], qd[:6] = q0, qd0
    c.set_measured(q.tolist(), qd.tolist(), T0)
    part = DEVICE.slices["left"]
    try:
        take_fields(trajectory_fields, c, T0)
    except SetpointLimitError as exc:
        assert exc.at_s is not None, exc  # the points are inside: a segment was refused
        unchecked = trajectory_intake(trajectory_fields, c.setpoints, T0, None, c.measured).trajectory
        at_ns = T0 + int(round(exc.at_s * 1e9))
        sq, sqd, sqdd = unchecked.sample_many(np.array([at_ns - 1, at_ns, at_ns + 1]))
        # Where the refusal says, the sampler is outside the limits (to the rounding of the time in
        # ns; at a segment's end the sampler holds the neighbouring state, so 1 ns either side too).
        assert _outside(c.policy, part, sq, sqd, sqdd, shrink=1e-6).any(), (str(exc), sq, sqd, sqdd)
        event("refused: " + str(exc).split(":")[0].split(" (")[0] + " " + str(exc).split(": ")[1].split(" at")[0])
        return
    event("accepted")
    active = c.setpoints.active_trajectories()["left"].trajectory
    end = float(trajectory_fields.times[-1])
    now = T0 + (np.linspace(0.0, end + 0.01, 20_001) * 1e9).astype(np.int64)
    sq, sqd, sqdd = active.sample_many(now)
    assert not c.policy.setpoint_violations(part, sq, sqd, sqdd).any()  # never the sample-time fall-back
    assert not _outside(c.policy, part, sq, sqd, sqdd, shrink=-SAMPLE_TOLERANCE).any()


def test_refused_trajectories_are_refused_the_same_way_through_the_node_path():
    """prepare_trajectory + activate_trajectory (the node's two steps) refuse what take_fields does."""
    from lagrange_dynamics.feedforward.messages import activate_trajectory, prepare_trajectory
    c = FeedforwardController(DEVICE)
    c.set_measured(Q.tolist(), [0.0] * 12, T0)
    prepared = prepare_trajectory(the_issue_example(), c.setpoints, c.policy)  # the points alone pass
    with pytest.raises(SetpointLimitError, match=r"segments\[lead\]"):
        activate_trajectory(prepared, c.setpoints, T0, c.measured, c.policy)
    assert isinstance(SetpointLimitError("x"), StateError)  # every existing refusal path catches it

