"""Setpoint trajectories sampled the way ros2_control's joint_trajectory_controller samples them.

A trajectory holds K points for m joints (times from its start [s], positions, and optionally
velocities and accelerations: every point carries the same fields). Each segment is interpolated
by what its points carry: positions only → linear; + velocities → cubic; + accelerations → quintic.
If the first point is later than the start, a first segment runs from the state at the start
(the previous setpoint, or the measured state) to it. Before the start the start state is held;
after the last point its position is held with zero velocity and acceleration. A single point at
time 0 is a streaming setpoint, used as it is (missing velocities and accelerations are 0).
No ROS here: :mod:`lagrange_dynamics.ros.ros_io` builds these from messages.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.errors import StateError

__all__ = ["Setpoint", "Trajectory"]


@dataclass(frozen=True)
class Setpoint:
    """Desired joint state, lists of m floats: q [rad | m], q̇, q̈."""

    q: list[float]
    qd: list[float]
    qdd: list[float]


def _segment_coefficients(p0, v0, a0, p1, v1, a1, duration, order: int) -> np.ndarray:
    """Polynomial coefficients c0…c5 (S, 6, m) of S segments of the given order (1, 3 or 5) at once.

    p0 … a1: (S, m) boundary values; duration: (S,) [s].
    """
    h, T = p1 - p0, np.asarray(duration, float)[:, None]
    c = np.zeros((p0.shape[0], 6, p0.shape[1]))
    c[:, 0] = p0
    if order == 1:
        c[:, 1] = h / T
    elif order == 3:
        c[:, 1] = v0
        c[:, 2] = (3.0 * h - (2.0 * v0 + v1) * T) / T ** 2
        c[:, 3] = (-2.0 * h + (v0 + v1) * T) / T ** 3
    else:
        c[:, 1], c[:, 2] = v0, 0.5 * a0
        c[:, 3] = (20.0 * h - (8.0 * v1 + 12.0 * v0) * T - (3.0 * a0 - a1) * T ** 2) / (2.0 * T ** 3)
        c[:, 4] = (-30.0 * h + (14.0 * v1 + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1) * T ** 2) / (2.0 * T ** 4)
        c[:, 5] = (12.0 * h - 6.0 * (v1 + v0) * T + (a1 - a0) * T ** 2) / (2.0 * T ** 5)
    return c


class Trajectory:
    """A validated setpoint trajectory for a fixed set of joints.

    Args:
        start_ns: when time 0 of the trajectory is [ns, node clock].
        times: (K,) seconds from the start, strictly increasing, ≥ 0.
        positions: (K, m). velocities, accelerations: (K, m) or None.
        start_state: the setpoint (q, q̇) at the start, used when times[0] > 0; None holds point 0.

    Raises:
        StateError: naming the bad field (non-increasing times, wrong sizes, non-finite values).
    """

    def __init__(self, start_ns: int, times, positions, velocities=None, accelerations=None,
                 start_state: tuple[list[float], list[float]] | None = None) -> None:
        times = np.asarray(times, float)
        positions = np.atleast_2d(np.asarray(positions, float))
        count, m = positions.shape
        if times.shape != (count,) or count == 0:
            raise StateError(f"points: {times.shape[0]} times for {count} position rows")
        for name, arr in (("time_from_start", times), ("positions", positions),
                          ("velocities", velocities), ("accelerations", accelerations)):
            if arr is not None and not np.isfinite(arr).all():
                raise StateError(f"points[].{name}: non-finite value")
        if times[0] < 0.0:
            raise StateError(f"points[0].time_from_start: negative ({times[0]} s)")
        bad = np.nonzero(np.diff(times) <= 0.0)[0]
        if bad.size:
            k = int(bad[0]) + 1
            raise StateError(f"points[{k}].time_from_start: {times[k]:.9g} s is not after "
                             f"points[{k - 1}] ({times[k - 1]:.9g} s)")
        self.start_ns = int(start_ns)
        self.m = m
        self.streaming = count == 1 and times[0] == 0.0
        self.is_hold = False  # an empty trajectory's hold (Trajectory.hold)
        zeros = np.zeros_like(positions)
        order = 5 if accelerations is not None else (3 if velocities is not None else 1)
        vel = zeros if velocities is None else np.asarray(velocities, float)
        acc = zeros if accelerations is None else np.asarray(accelerations, float)
        if times[0] > 0.0 and start_state is not None:
            times = np.concatenate([[0.0], times])
            positions = np.vstack([start_state[0], positions])
            vel = np.vstack([start_state[1], vel])
            acc = np.vstack([np.zeros(m), acc])
        self.end_time = float(times[-1])
        self.points = count
        self._times = times.tolist()
        self._times_array = times
        self._coefficients = _segment_coefficients(positions[:-1], vel[:-1], acc[:-1], positions[1:], vel[1:],
                                                   acc[1:], np.diff(times), order)  # (S, 6, m)
        self._first = Setpoint(positions[0].tolist(), [0.0] * m, [0.0] * m)
        self._last = Setpoint(positions[-1].tolist(), [0.0] * m, [0.0] * m)
        if self.streaming:
            self._last = Setpoint(positions[0].tolist(), vel[0].tolist(), acc[0].tolist())

    @classmethod
    def hold(cls, start_ns: int, positions) -> "Trajectory":
        """Hold ``positions`` (m,) at rest from ``start_ns`` on, for ever (what an empty trajectory asks for)."""
        trajectory = cls(start_ns, [0.0], [list(positions)])
        trajectory.streaming = False  # a hold never times out
        trajectory.is_hold = True  # gravity compensation in every state_source (policy.model_inputs)
        trajectory._last = Setpoint(list(map(float, positions)), [0.0] * len(positions), [0.0] * len(positions))
        return trajectory

    def sample(self, now_ns: int) -> Setpoint:
        """The setpoint at node time ``now_ns`` [ns]."""
        t = (now_ns - self.start_ns) * 1e-9
        if self.streaming or t >= self.end_time:
            return self._last
        if t <= self._times[0]:
            return self._first
        k = bisect.bisect_right(self._times, t) - 1
        tau = t - self._times[k]
        t2, t3 = tau * tau, tau * tau * tau
        basis = np.array([
            [1.0, tau, t2, t3, t2 * t2, t3 * t2],
            [0.0, 1.0, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2],
            [0.0, 0.0, 2.0, 6.0 * tau, 12.0 * t2, 20.0 * t3],
        ])
        q, qd, qdd = (basis @ self._coefficients[k]).tolist()
        return Setpoint(q, qd, qdd)

    def sample_many(self, now_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The setpoints at node times ``now_ns`` (N,) [ns]: q, q̇, q̈ each (N, m); same values as :meth:`sample`."""
        now_ns = np.asarray(now_ns, dtype=np.int64)
        count = now_ns.shape[0]
        out = [np.tile(np.asarray(v, float), (count, 1)) for v in (self._last.q, self._last.qd, self._last.qdd)]
        if self.streaming or not len(self._coefficients):
            return out[0], out[1], out[2]
        t = (now_ns - self.start_ns) * 1e-9
        before = t <= self._times[0]
        for arr, first in zip(out, (self._first.q, self._first.qd, self._first.qdd)):
            arr[before] = first
        inside = ~before & (t < self.end_time)
        if inside.any():
            ti = t[inside]
            k = np.searchsorted(self._times_array, ti, side="right") - 1
            tau = ti - self._times_array[k]
            t2, t3 = tau * tau, tau * tau * tau
            ones, zeros = np.ones_like(tau), np.zeros_like(tau)
            basis = np.stack([
                np.stack([ones, tau, t2, t3, t2 * t2, t3 * t2], axis=-1),
                np.stack([zeros, ones, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2], axis=-1),
                np.stack([zeros, zeros, 2.0 * ones, 6.0 * tau, 12.0 * t2, 20.0 * t3], axis=-1),
            ], axis=1)  # (Ni, 3, 6)
            values = np.einsum("nrc,ncm->nrm", basis, self._coefficients[k])
            for r, arr in enumerate(out):
                arr[inside] = values[:, r]
        return out[0], out[1], out[2]
