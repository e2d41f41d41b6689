"""The rules every torque command obeys: one home, called by the node (lists) and by replay ((N, n) arrays).

Per cycle, in this order (README "Safety behaviour"):

1. **Plausible input.** A measured state (q, q̇) or a setpoint (q_d, q̇_d, q̈_d) outside the model's
   ``position_limits``, ``velocity_limit`` or ``acceleration_limit`` widened by ``limit_margin``
   is bad input: rejected and named like a malformed message, never turned into torque. An
   estimate is an input too: the compensation's q̇ (differentiated from positions when not
   measured) and q̈̂ outside the same bounds are not used — that arm gets its compensation at rest,
   k_g G(q), for that cycle (WARN, naming joint and value). The
   margin widens a position range [lo, hi] to [lo − m·(hi − lo), hi + m·(hi − lo)] and a bound b
   to (1 + m)·b. Joints without limits are only checked for finiteness.
2. **Fresh input.** A state whose ``header.stamp`` is on the node's clock (non-zero, not in the
   future) and older than ``state_timeout`` at compute time is stale: not answered.
3. **Model inputs by mode.** ``setpoint``: (q_d, q̇_d, q̈_d); ``measured``: (q, q̇, q̈_d), with q̇_d
   where the velocity is not measured; no fresh setpoint: gravity compensation U(q, 0). A hold (an
   empty trajectory) is gravity compensation in both: U(q_held, 0) with ``setpoint``, U(q, 0) with
   ``measured`` (never the Coriolis and friction terms at the measured velocity).
4. **Finite output first.** If any P of a cycle is not finite, the whole command is zero (ERROR):
   the check comes before scaling and clamping, so ±inf can never become ±effort_limit.
5. **Scale, then clamp** to ``effort_limit`` (WARN, counted per joint).

Units: rad, rad/s, rad/s², N m (m, m/s, m/s², N for prismatic joints). Joint vectors are in the
device's joint order (``Device.joint_names``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ModelError, SetpointLimitError, StateError
from lagrange_dynamics.feedforward.checks import check_settings_given
from lagrange_dynamics.feedforward.segment_extrema import HULL_ORDERS, bernstein, extrema as segment_extrema, hull_of

__all__ = ["CommandResult", "CyclePolicy", "SAMPLE_TOLERANCE", "STATE_SOURCES", "check_device_limits", "model_inputs",
           "model_inputs_many", "placeholder_position"]

STATE_SOURCES = ("setpoint", "measured")
# A sampled setpoint is outside a bound b when beyond it by more than SAMPLE_TOLERANCE · max(1, |b|):
# what the sampler's rounding can add to a segment whose extrema were checked exact at take.
SAMPLE_TOLERANCE = 1e-9
_QUANTITIES = ("position", "velocity", "acceleration")


@dataclass
class CommandResult:
    """The command of one cycle: ``command`` (n,) list, ``saturated`` joint names, ``finite``: P was finite."""

    command: list[float]
    saturated: list[str]
    finite: bool


def model_inputs(state_source: str, q: list[float], qd: list[float] | None,
                 setpoint: tuple[list[float], list[float], list[float]], hold: bool = False
                 ) -> tuple[list[float], list[float], list[float]]:
    """Rule 3 for one arm, lists: the (q, q̇, q̈) the model gets. ``qd`` None = velocity not measured;
    ``hold``: the setpoint is an empty trajectory's hold (q̇_d = q̈_d = 0)."""
    q_d, qd_d, qdd_d = setpoint
    if state_source == "measured":
        return q, (qd_d if hold or qd is None else qd), qdd_d
    return q_d, qd_d, qdd_d


def model_inputs_many(state_source: str, q: np.ndarray, qd: np.ndarray, has_qd: np.ndarray,
                      setpoint: tuple[np.ndarray, np.ndarray, np.ndarray], hold: bool = False
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rule 3 for one arm, arrays: q, qd (N, m); has_qd (N,) bool; setpoint (q_d, q̇_d, q̈_d) each (N, m);
    ``hold``: the setpoint is an empty trajectory's hold."""
    q_d, qd_d, qdd_d = setpoint
    if state_source == "measured":
        return q, np.where(np.asarray(has_qd)[:, None] & (not hold), qd, qd_d), qdd_d
    return q_d, qd_d, qdd_d


def placeholder_position(device: Device) -> np.ndarray:
    """(n,) the q an arm never measured is reported with (``~/torques`` of a zero or a stopped arm,
    node and replay alike): 0 clipped into the model's ``position_limits`` [rad | m]. Never turned
    into torque: an arm without a state gets zero."""
    limits = np.asarray(device.position_limits, float)
    return np.clip(np.zeros(device.n), limits[:, 0], limits[:, 1])


def check_device_limits(device: Device) -> None:
    """The limits every command rule relies on are numbers (never NaN): effort limits > 0 (inf: none),
    velocity and acceleration limits > 0, position limits lower < upper. A model loaded from YAML or
    URDF is checked where it is read (naming the element); this is the last guard before a motor,
    for a model built any other way. Raises ModelError naming the joint and limit."""
    checks = (("effort_limit", device.effort_limit), ("velocity_limit", device.velocity_limit),
              ("acceleration_limit", device.acceleration_limit))
    for name, values in checks:
        for joint, value in zip(device.joint_names, np.asarray(values, float)):
            if not value > 0.0:  # NaN fails this too
                raise ModelError(f"joint {joint}: {name} must be > 0 (inf: none), got {value}")
    for joint, (lower, upper) in zip(device.joint_names, np.asarray(device.position_limits, float)):
        if not lower < upper:
            raise ModelError(f"joint {joint}: position_limits must be lower < upper, got [{lower}, {upper}]")


def _unit(joint_is_revolute: bool, order: int) -> str:
    base = "rad" if joint_is_revolute else "m"
    return base + ("", "/s", "/s²")[order]


class CyclePolicy:
    """Plausibility limits, staleness, and the command rules of one device (see the module docstring).

    Args:
        device: the model (its limits and effort limits). torque_scale: factor in [0, 2].
        limit_margin: ≥ 0, the fraction the plausibility limits are widened by.
        state_timeout: [s] > 0, the age at which a stamped state is stale.
    """

    def __init__(self, device: Device, torque_scale: float = 1.0, limit_margin: float = 0.05,
                 state_timeout: float = 0.05) -> None:
        self.device = device
        self.joint_names = list(device.joint_names)
        check_device_limits(device)
        self._revolute = np.concatenate([c.params.revolute > 0 for c in device.arms.values()]).tolist()
        self._effort = device.effort_limit.tolist()
        self._effort_array = np.asarray(device.effort_limit, float)
        self.torque_scale = 1.0
        self.limit_margin = 0.05
        self.state_timeout_ns = 0
        #: changes whenever the plausibility bounds do (a limit_margin set): a trajectory validated
        #: off the cycle's lock against one generation is activated only under the same one
        self.bounds_generation = 0
        self.configure(torque_scale=torque_scale, limit_margin=limit_margin, state_timeout=state_timeout)

    @staticmethod
    def check_settings(*, torque_scale: float | None = None, limit_margin: float | None = None,
                       state_timeout: float | None = None) -> None:
        """Raise ValueError naming the first invalid setting (None = not being changed)."""
        check_settings_given(torque_scale=torque_scale, limit_margin=limit_margin, state_timeout=state_timeout)

    def configure(self, *, torque_scale: float | None = None, limit_margin: float | None = None,
                  state_timeout: float | None = None) -> None:
        """Change settings, all or none (raises ValueError naming the invalid one)."""
        self.check_settings(torque_scale=torque_scale, limit_margin=limit_margin, state_timeout=state_timeout)
        if torque_scale is not None:
            self.torque_scale = float(torque_scale)
        if state_timeout is not None:
            self.state_timeout_ns = int(state_timeout * 1e9)
        if limit_margin is not None:
            self.limit_margin = float(limit_margin)
            d = self.device
            lower, upper = d.position_limits[:, 0], d.position_limits[:, 1]
            span = np.where(np.isfinite(upper - lower), upper - lower, 0.0)
            self.lower = lower - self.limit_margin * span  # (n,) widened bounds; ±inf where none
            self.upper = upper + self.limit_margin * span
            self.velocity_bound = d.velocity_limit * (1.0 + self.limit_margin)
            self.acceleration_bound = d.acceleration_limit * (1.0 + self.limit_margin)
            self._lower, self._upper = self.lower.tolist(), self.upper.tolist()
            self._vel, self._acc = self.velocity_bound.tolist(), self.acceleration_bound.tolist()
            self._has_position = bool(np.isfinite(self.lower).any() or np.isfinite(self.upper).any())
            self._has_velocity = bool(np.isfinite(self.velocity_bound).any())
            self._has_acceleration = bool(np.isfinite(self.acceleration_bound).any())
            slack = lambda b: SAMPLE_TOLERANCE * np.maximum(1.0, np.abs(np.where(np.isfinite(b), b, 0.0)))  # noqa: E731
            self._sample_bounds = ((self.lower - slack(self.lower), self.upper + slack(self.upper)),
                                   (-(self.velocity_bound + slack(self.velocity_bound)),
                                    self.velocity_bound + slack(self.velocity_bound)),
                                   (-(self.acceleration_bound + slack(self.acceleration_bound)),
                                    self.acceleration_bound + slack(self.acceleration_bound)))  # (lo, hi) (n,) each
            self._sample_bounds_list = tuple((lo.tolist(), hi.tolist()) for lo, hi in self._sample_bounds)
            widened = ((self.lower, self.upper), (-self.velocity_bound, self.velocity_bound),
                       (-self.acceleration_bound, self.acceleration_bound))
            self._row_bounds = np.stack([np.stack([widened[r][side] for r in HULL_ORDERS])[:, None, :]
                                         for side in (0, 1)])  # (2, 15, 1, n): each Bernstein row's bounds
            self.bounds_generation += 1

    # --- rule 1: plausible input -----------------------------------------------------------------------
    def _describe(self, what: str, order: int, k: int, value: float) -> str:
        j = self.joint_names[k]
        unit = _unit(self._revolute[k], order)
        if order == 0:
            bound = f"position_limits [{self.device.position_limits[k, 0]:.6g}, {self.device.position_limits[k, 1]:.6g}]"
        elif order == 1:
            bound = f"velocity_limit {self.device.velocity_limit[k]:.6g}"
        else:
            bound = f"acceleration_limit {self.device.acceleration_limit[k]:.6g}"
        return (f"{what}: {j} = {value:.6g} {unit} is outside the model's {bound} {unit} "
                f"(+ limit_margin {self.limit_margin:g})")

    def state_violation(self, q: Sequence[float], qd: Sequence[float] | None,
                        indices: Sequence[int] | None = None) -> str | None:
        """Rule 1, lists: q, q̇ (n,) in device order (q̇ None: not measured) → the reason naming the
        first joint outside its limits, or None. ``indices``: check only these joints (None: all)."""
        joints = range(len(q)) if indices is None else indices
        if self._has_position:
            lower, upper = self._lower, self._upper
            for k in joints:
                if not lower[k] <= q[k] <= upper[k]:
                    return self._describe("position", 0, k, q[k])
        if qd is not None and self._has_velocity:
            bound = self._vel
            for k in joints:
                if abs(qd[k]) > bound[k]:
                    return self._describe("velocity", 1, k, qd[k])
        return None

    def check_state(self, q: Sequence[float], qd: Sequence[float] | None,
                    indices: Sequence[int] | None = None) -> None:
        """:meth:`state_violation`, raised as a StateError (the node's cycle)."""
        reason = self.state_violation(q, qd, indices)
        if reason is not None:
            raise StateError(reason)

    def state_violations(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Rule 1, arrays: q, qd (N, n) → bad (N,) bool (each bad row's reason: :meth:`state_violation`)."""
        return ((q < self.lower) | (q > self.upper)).any(axis=1) | (np.abs(qd) > self.velocity_bound).any(axis=1)

    def stale_reason(self, age_ns: int) -> str:
        """Why a state whose stamp is ``age_ns`` old at receipt is refused (rule 2; node and replay)."""
        age = age_ns * 1e-9
        return (f"header.stamp: {age:.4f} s old at receipt, more than state_timeout {self.state_timeout_ns * 1e-9:g} s "
                f"(a backlog, or a driver clock {age:.4f} s behind the node's: set check_state_stamps false "
                "if the driver's clock is not the node's)")

    def estimate_violation(self, indices: Sequence[int], qd: Sequence[float], qdd: Sequence[float]) -> str | None:
        """Rule 1 for estimates, lists: q̇ (estimated from positions, or measured) and q̈̂ (estimated)
        (m,) on the device joints ``indices`` are inputs too: the reason naming the first joint
        outside its velocity or acceleration bound, or None when they are plausible."""
        for order, values, bound in ((1, qd, self._vel), (2, qdd, self._acc)):
            for value, k in zip(values, indices):
                if not abs(value) <= bound[k]:  # NaN is outside too
                    return self._describe("estimated " + ("velocity" if order == 1 else "acceleration"), order, k,
                                          value)
        return None

    def estimate_violations(self, part: slice, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Rule 1 for estimates, arrays: q̇, q̈̂ (N, m) on the device joints ``part`` → (N,) bool, outside."""
        with np.errstate(invalid="ignore"):
            ok = (np.abs(qd) <= self.velocity_bound[part]).all(axis=1) & \
                (np.abs(qdd) <= self.acceleration_bound[part]).all(axis=1)
        return ~ok

    def check_setpoints(self, indices: Sequence[int], positions: np.ndarray, velocities: np.ndarray | None,
                        accelerations: np.ndarray | None) -> None:
        """Rule 1 for a trajectory's points, (K, m) arrays on the device joints ``indices``: raise
        SetpointLimitError (a StateError) naming the first point and joint outside the limits."""
        idx = np.asarray(indices, dtype=int)
        checks = [("positions", 0, positions, lambda a: (a < self.lower[idx]) | (a > self.upper[idx]))]
        if velocities is not None:
            checks.append(("velocities", 1, velocities, lambda a: np.abs(a) > self.velocity_bound[idx]))
        if accelerations is not None:
            checks.append(("accelerations", 2, accelerations, lambda a: np.abs(a) > self.acceleration_bound[idx]))
        for name, order, values, outside in checks:
            bad = outside(values)
            if bad.any():
                point, column = np.unravel_index(int(np.argmax(bad)), bad.shape)
                raise SetpointLimitError(self._describe(f"points[{point}].{name}", order, int(idx[column]),
                                                        float(values[point, column])))

    def check_segments(self, indices: Sequence[int], coefficients: np.ndarray, durations: np.ndarray,
                       starts: np.ndarray, labels: Sequence[str] | None = None) -> None:
        """Rule 1 for what a trajectory samples between its points: every segment polynomial's
        extrema over the whole segment (:mod:`lagrange_dynamics.feedforward.segment_extrema`: the
        Bernstein hull first, exact extrema where the hull leaves a bound) against the same widened
        bounds as :meth:`check_setpoints`; raise SetpointLimitError naming the first segment (then
        position before velocity before acceleration), the joint, the extreme value and the limit,
        with ``at_s`` where the sampler reaches it.

        Args:
            indices: device index of each of the m trajectory joints.
            coefficients: (S, 6, m) c0…c5 of each segment (:mod:`lagrange_dynamics.feedforward.trajectory`).
            durations: (S,) [s] > 0. starts: (S,) each segment's start [s from the trajectory's start].
            labels: each segment's name in the message; default ``segments[k] (points[k] → points[k+1])``.
        """
        coefficients = np.asarray(coefficients, float)
        if not coefficients.shape[0]:
            return
        idx = np.asarray(indices, dtype=int)
        durations, starts = np.asarray(durations, float), np.asarray(starts, float)
        rows = bernstein(coefficients, durations)  # (15, S, m)
        bounds = (self.lower[idx], self.upper[idx]), (-self.velocity_bound[idx], self.velocity_bound[idx]), \
            (-self.acceleration_bound[idx], self.acceleration_bound[idx])
        low_rows, high_rows = self._row_bounds[..., idx]  # (15, 1, m) each
        if ((rows >= low_rows) & (rows <= high_rows)).all():
            return  # every hull inside its bounds (the usual case: a few array operations)
        first = None  # (segment, order, column, value, at [s into the segment])
        hulls = hull_of(rows)
        for order in range(3):
            lo, hi = bounds[order]
            hull_lo, hull_hi = hulls[order]
            segments, columns = np.nonzero(~((hull_lo >= lo) & (hull_hi <= hi)))  # NaN is suspect too (row-major)
            if not segments.size or (first is not None and segments[0] >= first[0]):
                continue
            # Exact extrema of the suspects alone, each (segment, joint) as a one-joint segment.
            low, low_at, high, high_at = (v[:, 0] for v in segment_extrema(
                coefficients[segments, :, columns][:, :, None], durations[segments], order))
            below, above = ~(low >= lo[columns]), ~(high <= hi[columns])
            bad = np.nonzero(below | above)[0]
            if not bad.size:
                continue
            k = int(bad[0])  # the first suspect is the first segment, then the first joint
            segment, column = int(segments[k]), int(columns[k])
            if first is not None and segment >= first[0]:
                continue
            over = high[k] - hi[column] if above[k] else -np.inf
            under = lo[column] - low[k] if below[k] else -np.inf
            value, at = (high[k], high_at[k]) if above[k] and not under > over else (low[k], low_at[k])
            first = (segment, order, column, float(value), float(at))
        if first is None:
            return
        segment, order, column, value, at = first
        label = labels[segment] if labels is not None else f"segments[{segment}] (points[{segment}] → points[{segment + 1}])"
        t = float(starts[segment]) + at
        raise SetpointLimitError(self._describe(f"{label}: {_QUANTITIES[order]} at time_from_start {t:.6g} s", order,
                                                int(idx[column]), value), at_s=t)

    def setpoint_violation(self, indices: Sequence[int], q: Sequence[float], qd: Sequence[float],
                           qdd: Sequence[float]) -> str | None:
        """Rule 1 at sample time, lists: a sampled setpoint (m,) each on the device joints ``indices``
        → the reason naming the first joint beyond its bound by more than SAMPLE_TOLERANCE (a
        streamed setpoint after the limits changed, say), or None. The cycle's check."""
        for order, values in enumerate((q, qd, qdd)):
            lo, hi = self._sample_bounds_list[order]
            for value, k in zip(values, indices):
                if not lo[k] <= value <= hi[k]:  # NaN is outside too
                    return self._describe(f"sampled setpoint {_QUANTITIES[order]}", order, k, value)
        return None

    def setpoint_violations(self, part: slice | Sequence[int], q: np.ndarray, qd: np.ndarray,
                            qdd: np.ndarray) -> np.ndarray:
        """Rule 1 at sample time, arrays: q, q̇, q̈ (N, m) on the device joints ``part`` → (N,) bool,
        outside (:meth:`setpoint_violation` per row; replay's check)."""
        ok = np.ones(np.shape(q)[0], dtype=bool)
        with np.errstate(invalid="ignore"):
            for (lo, hi), values in zip(self._sample_bounds, (q, qd, qdd)):
                ok &= ((values >= lo[part]) & (values <= hi[part])).all(axis=1)
        return ~ok

    # --- rule 2: fresh input ---------------------------------------------------------------------------------
    def stamp_age_ns(self, stamp_ns: int, now_ns: int) -> int | None:
        """Age of a state stamp on the node's clock [ns]; None when the stamp is zero or in the future."""
        if stamp_ns <= 0 or stamp_ns > now_ns:
            return None
        return now_ns - stamp_ns

    def is_stale(self, stamp_ns: int, now_ns: int) -> bool:
        """Rule 2 for one state: its stamp is on the node's clock and older than ``state_timeout``."""
        age = self.stamp_age_ns(stamp_ns, now_ns)
        return age is not None and age > self.state_timeout_ns

    def fresh_until_ns(self, received_ns: int, stamp_ns: int, check_stamps: bool) -> int:
        """The watchdog's rule for one arm, scalars: the last node time [ns] at which its state,
        received at ``received_ns`` with ``header.stamp`` ``stamp_ns``, is fresh — ``state_timeout``
        after its receipt, or after its stamp where that is on the node's clock (non-zero, not after
        its receipt) and ``check_stamps``. Stale after it: that arm gets zero, and when no arm is
        fresh the node sends its one zero command."""
        until = received_ns + self.state_timeout_ns
        if check_stamps and 0 < stamp_ns <= received_ns:
            until = min(until, stamp_ns + self.state_timeout_ns)
        return until

    def fresh_until_many(self, received_ns: np.ndarray, stamp_ns: np.ndarray, check_stamps: bool) -> np.ndarray:
        """:meth:`fresh_until_ns`, arrays of any one shape [ns] (replay's (N, A) per arm)."""
        received, stamp = np.asarray(received_ns, np.int64), np.asarray(stamp_ns, np.int64)
        until = received + self.state_timeout_ns
        if check_stamps:
            on_clock = (stamp > 0) & (stamp <= received)
            until = np.where(on_clock, np.minimum(until, stamp + self.state_timeout_ns), until)
        return until

    def stale_mask(self, stamp_ns: np.ndarray, now_ns: np.ndarray) -> np.ndarray:
        """Rule 2, arrays: stamps and compute times (N,) [ns] → stale (N,) bool."""
        stamp_ns, now_ns = np.asarray(stamp_ns, np.int64), np.asarray(now_ns, np.int64)
        return (stamp_ns > 0) & (stamp_ns <= now_ns) & (now_ns - stamp_ns > self.state_timeout_ns)

    # --- rules 4 and 5: the command --------------------------------------------------------------------------
    def command(self, effort: Sequence[float]) -> CommandResult:
        """Rules 4–5, list: P (n,) → the command (zeros if any P is not finite), clamped names."""
        if not all(map(math.isfinite, effort)):
            return CommandResult([0.0] * len(effort), [], False)
        scale, limits = self.torque_scale, self._effort
        command = [p * scale for p in effort]
        saturated = []
        for k, limit in enumerate(limits):
            value = command[k]
            if value > limit:
                command[k] = limit
                saturated.append(self.joint_names[k])
            elif value < -limit:
                command[k] = -limit
                saturated.append(self.joint_names[k])
        if not all(map(math.isfinite, command)):  # cannot happen with validated limits: never sent all the same
            return CommandResult([0.0] * len(effort), [], False)
        return CommandResult(command, saturated, True)

    def commands(self, effort: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rules 4–5, arrays: P (N, n) → command (N, n), saturated (N, n) bool, finite (N,) bool."""
        effort = np.asarray(effort, float)
        finite = np.isfinite(effort).all(axis=1)
        with np.errstate(over="ignore"):  # a finite P whose scaled value overflows is clamped like any other
            scaled = np.where(finite[:, None], effort, 0.0) * self.torque_scale
        saturated = np.abs(scaled) > self._effort_array
        command = np.clip(scaled, -self._effort_array, self._effort_array)
        finite &= np.isfinite(command).all(axis=1)  # cannot fail with validated limits: never sent all the same
        return np.where(finite[:, None], command, 0.0), saturated, finite
