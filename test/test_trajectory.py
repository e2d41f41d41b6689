"""Trajectory sampling: batched equals single-sample, and the segment kinds interpolate exactly."""

import re

import numpy as np
import pytest
from ros_harness import interpolation_reference

from lagrange_dynamics import StateError
from lagrange_dynamics.feedforward import Trajectory


@pytest.mark.parametrize("order", [1, 3, 5])
def test_sample_many_equals_sample_and_reference(order):
    rng = np.random.default_rng(order)
    p, v, a = rng.uniform(-1, 1, (3, 4, 5))
    traj = Trajectory(1_000_000_000, [0.5, 1.0, 2.5, 4.0], p, v if order >= 3 else None, a if order == 5 else None,
                      start_state=(list(rng.uniform(-1, 1, 5)), list(rng.uniform(-1, 1, 5))))
    times = np.sort(rng.integers(0, 6_000_000_000, 500))
    q, qd, qdd = traj.sample_many(times)
    for k, t in enumerate(times):
        sp = traj.sample(int(t))
        np.testing.assert_allclose([sp.q, sp.qd, sp.qdd], [q[k], qd[k], qdd[k]], rtol=0, atol=1e-12)
    t = 1_000_000_000 + 1_700_000_000  # inside segment 1.0 … 2.5
    zeros = np.zeros(5)
    ref = interpolation_reference(0.7, 1.5, (p[1], v[1] if order >= 3 else zeros, a[1] if order == 5 else zeros),
                                  (p[2], v[2] if order >= 3 else zeros, a[2] if order == 5 else zeros), order)
    sp = traj.sample(t)
    np.testing.assert_allclose([sp.q, sp.qd, sp.qdd], ref, rtol=0, atol=1e-12)


def test_streaming_setpoint_is_constant():
    traj = Trajectory(0, [0.0], [[1.0, 2.0]], [[0.5, 0.5]], [[0.1, 0.2]])
    assert traj.streaming
    q, qd, qdd = traj.sample_many(np.array([0, 10**12]))
    np.testing.assert_array_equal(q, [[1.0, 2.0]] * 2)
    np.testing.assert_array_equal(qdd, [[0.1, 0.2]] * 2)


@pytest.mark.parametrize("times, message", [([1.0, 0.5], "points[1].time_from_start"), ([-1.0], "negative")])
def test_bad_times_are_named(times, message):
    with pytest.raises(StateError, match=re.escape(message)):
        Trajectory(0, times, [[0.0]] * len(times))
