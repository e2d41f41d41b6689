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

__all__ = ["Setpoint", "Trajectory", "TrajectoryPoints"]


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
    c = np.zeros((p0.shape[0], 6, p0.shape[1]))
    if not p0.shape[0]:
        return c  # a single point: no segment (a streaming setpoint, 40 µs of numpy saved)
    h, T = p1 - p0, np.asarray(duration, float)[:, None]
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


class TrajectoryPoints:
    """The part of a trajectory that depends on its points alone: validated arrays and the
    polynomial of every point-to-point segment. The costly part (60 ms for 20,000 points here), so
    the node builds it off the cycle; :meth:`Trajectory.from_points` then adds the start time and the
    start segment in microseconds, when the trajectory becomes active.

    Args:
        times: (K,) seconds from the start, strictly increasing, ≥ 0.
        positions: (K, m). velocities, accelerations: (K, m) or None.

    Raises:
        StateError: naming the bad field (non-increasing times, wrong sizes, non-finite values).
    """

    def __init__(self, times, positions, velocities=None, accelerations=None) -> None:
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
        self.count, self.m = count, m
        self.order = 5 if accelerations is not None else (3 if velocities is not None else 1)
        zeros = np.zeros_like(positions)
        self.times = times
        self.positions = positions
        self.velocities = zeros if velocities is None else np.asarray(velocities, float)
        self.accelerations = zeros if accelerations is None else np.asarray(accelerations, float)
        self.times_list = times.tolist()
        self.coefficients = _segment_coefficients(positions[:-1], self.velocities[:-1], self.accelerations[:-1],
                                                  positions[1:], self.velocities[1:], self.accelerations[1:],
                                                  np.diff(times), self.order)  # (K − 1, 6, m)


def _basis(tau: float) -> np.ndarray:
    """(3, 6): the rows that give q, q̇, q̈ from c0…c5 at ``tau`` [s] into a segment."""
    t2, t3 = tau * tau, tau * tau * tau
    return np.array([
        [1.0, tau, t2, t3, t2 * t2, t3 * t2],
        [0.0, 1.0, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2],
        [0.0, 0.0, 2.0, 6.0 * tau, 12.0 * t2, 20.0 * t3],
    ])


def _basis_many(tau: np.ndarray) -> np.ndarray:
    """(N, 3, 6): :func:`_basis` for each of ``tau`` (N,)."""
    t2, t3 = tau * tau, tau * tau * tau
    ones, zeros = np.ones_like(tau), np.zeros_like(tau)
    return np.stack([
        np.stack([ones, tau, t2, t3, t2 * t2, t3 * t2], axis=-1),
        np.stack([zeros, ones, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2], axis=-1),
        np.stack([zeros, zeros, 2.0 * ones, 6.0 * tau, 12.0 * t2, 20.0 * t3], axis=-1),
    ], axis=1)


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
        self._assemble(start_ns, TrajectoryPoints(times, positions, velocities, accelerations), start_state)

    @classmethod
    def from_points(cls, start_ns: int, points: TrajectoryPoints,
                    start_state: tuple[list[float], list[float]] | None = None) -> "Trajectory":
        """The trajectory of prepared ``points`` starting at ``start_ns`` from ``start_state`` (see the
        class); no point-sized work: microseconds, so it can run where the cycle waits for it."""
        trajectory = cls.__new__(cls)
        trajectory._assemble(start_ns, points, start_state)
        return trajectory

    def _assemble(self, start_ns: int, points: TrajectoryPoints,
                  start_state: tuple[list[float], list[float]] | None) -> None:
        m = points.m
        self.start_ns = int(start_ns)
        self.m = m
        self.points = points.count
        self.streaming = points.count == 1 and points.times[0] == 0.0
        self.is_hold = False  # an empty trajectory's hold (Trajectory.hold)
        self._points = points
        self._times = points.times_list
        self._times_array = points.times
        self._coefficients = points.coefficients
        self._lead = None  # (6, m): the start segment from start_state to point 0, when point 0 is later than 0
        first_q = points.positions[0]
        if points.times[0] > 0.0 and start_state is not None:
            lead = _segment_coefficients(np.asarray([start_state[0]], float), np.asarray([start_state[1]], float),
                                         np.zeros((1, m)), points.positions[:1], points.velocities[:1],
                                         points.accelerations[:1], [points.times[0]], points.order)
            self._lead = lead[0]
            first_q = np.asarray(start_state[0], float)
        self._begin = 0.0 if self._lead is not None else float(points.times[0])  # sample holds _first up to here
        self.end_time = float(points.times[-1])
        self._first = Setpoint(first_q.tolist(), [0.0] * m, [0.0] * m)
        self._last = Setpoint(points.positions[-1].tolist(), [0.0] * m, [0.0] * m)
        if self.streaming:
            self._last = Setpoint(points.positions[0].tolist(), points.velocities[0].tolist(),
                                  points.accelerations[0].tolist())

    @property
    def lead_segment(self) -> tuple[np.ndarray, float] | None:
        """The start segment, from the start state to point 0: its coefficients (6, m) and duration
        (points[0].time_from_start) [s]; None when there is none (see the class)."""
        return None if self._lead is None else (self._lead, float(self._times_array[0]))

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
        if t <= self._begin:
            return self._first
        if self._lead is not None and t < self._times[0]:
            q, qd, qdd = (_basis(t) @ self._lead).tolist()
            return Setpoint(q, qd, qdd)
        k = bisect.bisect_right(self._times, t) - 1
        q, qd, qdd = (_basis(t - self._times[k]) @ self._coefficients[k]).tolist()
        return Setpoint(q, qd, qdd)

    def sample_many(self, now_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The setpoints at node times ``now_ns`` (N,) [ns]: q, q̇, q̈ each (N, m); same values as :meth:`sample`."""
        now_ns = np.asarray(now_ns, dtype=np.int64)
        count = now_ns.shape[0]
        out = [np.tile(np.asarray(v, float), (count, 1)) for v in (self._last.q, self._last.qd, self._last.qdd)]
        if self.streaming or (not len(self._coefficients) and self._lead is None):
            return out[0], out[1], out[2]
        t = (now_ns - self.start_ns) * 1e-9
        before = t <= self._begin
        for arr, first in zip(out, (self._first.q, self._first.qd, self._first.qdd)):
            arr[before] = first
        moving = ~before & (t < self.end_time)
        if self._lead is not None:
            lead = moving & (t < self._times[0])
            if lead.any():
                values = np.einsum("nrc,cm->nrm", _basis_many(t[lead]), self._lead)
                for r, arr in enumerate(out):
                    arr[lead] = values[:, r]
            moving &= ~lead
        if moving.any():
            ti = t[moving]
            k = np.searchsorted(self._times_array, ti, side="right") - 1
            values = np.einsum("nrc,ncm->nrm", _basis_many(ti - self._times_array[k]), self._coefficients[k])
            for r, arr in enumerate(out):
                arr[moving] = values[:, r]
        return out[0], out[1], out[2]
