"""Transparency compensation of a hand controller, from the measured state only, and force feedback.

A haptic master exists so that the operator does not feel it: its weight, friction, Coriolis
forces and inertia are cancelled, and only the rendered force of the remote side remains. Per
arm, every cycle:

    τ = k_g G(q) + k_f F̃(q̇) + k_c C(q, q̇) q̇ + k_m M(q) q̈̂ + s · J(q)ᵀ w

* G(q) = U(q, 0), the gravity torque; C(q, q̇) q̇ = U(q, q̇) − U(q, 0) − F(q̇), the Coriolis and
  centrifugal torque; M(q) q̈̂ = P(q, 0, q̈̂) − G(q) (all from the generated recursion, exact).
* F̃(q̇) = viscous q̇ + coulomb · sat(q̇ / v_band): the model's friction with the sign function
  of its Coulomb term replaced by a ramp of width ``friction_band`` around zero velocity — a
  sign would chatter between ±coulomb on encoder noise at rest.
* q̈̂: the measured velocity differentiated by a causal first-order filter (a backward difference
  through a one-pole low pass of cut-off f_c): q̈̂_k = a q̈̂_{k−1} + (1 − a)(q̇_k − q̇_{k−1}) / Δt_k,
  a = exp(−2π f_c Δt_k), Δt_k from the states' stamps (their receipt time where unstamped).
  Without a measured velocity, q̇ itself comes from the same filter on q. It lags by about
  1/(2π f_c): 8 ms at the default 20 Hz.
* w = (f, m): a wrench from the remote side, [N, N m], at the tool point, in the arm's base or
  tool axes; J the matching geometric Jacobian (:meth:`~lagrange_dynamics.dynamics.chain.Chain.jacobian`);
  s = ``force_feedback_scale``.

Default gains: gravity 1, friction 0, Coriolis 0, inertia 0. Gravity compensation is exact and
costs nothing in stability. Friction and inertia compensation feed measured signals back as
torque: over-compensated friction, or an acceleration estimate that is noisy or late (q̈̂ is a
differentiated, filtered encoder signal), inject energy and make the device buzz or drift, so they
are for the user to raise carefully, with the device's real friction identified. Coriolis forces
are small at hand speeds. No ROS here: the controller calls these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lagrange_dynamics.dynamics.friction import coulomb_shape_of, friction_torque
from lagrange_dynamics.feedforward.checks import check_setting

__all__ = ["CompensationGains", "DerivativeEstimator", "VelocityDifferentiator", "compensation_torque",
           "compensation_torques", "derivative_estimator", "force_feedback", "smooth_friction", "wrench_is_fresh"]


@dataclass(frozen=True)
class CompensationGains:
    """Per-term gains in [0, 1]; ``friction_band`` [rad/s | m/s] > 0; ``cutoff_hz`` > 0."""

    gravity: float = 1.0
    friction: float = 0.0
    coriolis: float = 0.0
    inertia: float = 0.0
    friction_band: float = 0.01
    cutoff_hz: float = 20.0

    def __post_init__(self) -> None:
        checked = {name: check_setting(f"compensation_{name}", getattr(self, name))
                   for name in ("gravity", "friction", "coriolis", "inertia")}
        checked["friction_band"] = check_setting("friction_band", self.friction_band)
        checked["cutoff_hz"] = check_setting("acceleration_cutoff_hz", self.cutoff_hz)
        for name, value in checked.items():  # floats, whatever real number type they came as
            object.__setattr__(self, name, value)


class VelocityDifferentiator:
    """The causal filtered derivative of one arm's signal (module docstring), reset by large gaps.

    Args:
        n: joints. cutoff_hz: f_c [Hz]. max_gap_s: a longer gap between samples restarts the filter.
    """

    def __init__(self, n: int, cutoff_hz: float, max_gap_s: float = 0.2) -> None:
        self.n = n
        self.cutoff_hz = float(cutoff_hz)
        self._max_gap_ns = int(max_gap_s * 1e9)
        self._last: list[float] | None = None
        self._last_ns = 0
        self.derivative = [0.0] * n

    def update(self, values: Sequence[float], t_ns: int) -> list[float]:
        """Take a sample at ``t_ns`` [ns]; returns the filtered derivative (per second)."""
        values = list(values)
        if self._last is None or not 0 < t_ns - self._last_ns <= self._max_gap_ns:
            self.derivative = [0.0] * self.n
        else:
            dt = (t_ns - self._last_ns) * 1e-9
            a = math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
            b = (1.0 - a) / dt
            self.derivative = [a * d + b * (v - p) for d, v, p in zip(self.derivative, values, self._last)]
        self._last, self._last_ns = values, t_ns
        return self.derivative


class DerivativeEstimator:
    """One arm's q̇ (measured, else filtered from q) and q̈̂ (the module docstring's filter), stepped
    by each accepted state: the node's controller and replay step the same class, state by state.

    Args:
        n: the arm's joints. cutoff_hz: f_c [Hz].
    """

    def __init__(self, n: int, cutoff_hz: float) -> None:
        self.cutoff_hz = float(cutoff_hz)
        self._velocity = VelocityDifferentiator(n, cutoff_hz)
        self._acceleration = VelocityDifferentiator(n, cutoff_hz)
        #: the estimates after the newest state, (n,) [rad/s | m/s] and [rad/s² | m/s²]
        self.qd, self.qdd = [0.0] * n, [0.0] * n

    def update(self, q: Sequence[float], qd: Sequence[float] | None, stamp_ns: int,
               received_ns: int) -> tuple[list[float], list[float]]:
        """Take one accepted state of the arm: q (n,), qd (n,) or None (not measured); its header
        stamp (0: none) and receipt time [ns]. Returns (q̇, q̈̂), each (n,)."""
        t_ns = stamp_ns or received_ns  # the states' stamps; their receipt time where unstamped
        velocity = list(qd) if qd is not None else list(self._velocity.update(q, t_ns))
        self.qd, self.qdd = velocity, list(self._acceleration.update(velocity, t_ns))
        return self.qd, self.qdd


def derivative_estimator(estimators: dict, arm: str, n: int, cutoff_hz: float) -> DerivativeEstimator:
    """The arm's estimator in ``estimators`` (arm → :class:`DerivativeEstimator`), made anew when
    there is none or its cut-off is not ``cutoff_hz``: a changed cut-off restarts the filters (the
    estimate held until then stays the newest)."""
    estimator = estimators.get(arm)
    if estimator is None or estimator.cutoff_hz != float(cutoff_hz):
        estimator = estimators[arm] = DerivativeEstimator(n, cutoff_hz)
    return estimator


def smooth_friction(qd: Sequence[float], viscous: Sequence[float], coulomb: Sequence[float],
                    band: float) -> list[float]:
    """F̃(q̇) = viscous q̇ + coulomb · sat(q̇ / band) [N m | N] (module docstring)."""
    return [v * x + c * max(-1.0, min(1.0, x / band)) for x, v, c in zip(qd, viscous, coulomb)]


def model_friction(qd: Sequence[float], viscous: Sequence[float], coulomb: Sequence[float],
                   coulomb_velocity: Sequence[float]) -> list[float]:
    """The model's own friction, viscous q̇ + coulomb s(q̇), as the recursion has it (dynamics/friction.py)."""
    return [v * x + c * coulomb_shape_of(x, w) for x, v, c, w in zip(qd, viscous, coulomb, coulomb_velocity)]


def compensation_torque(generated, params, q: list[float], qd: list[float], qdd_hat: list[float],
                        gains: CompensationGains) -> list[float]:
    """τ (n,) [N m | N] without force feedback: k_g G + k_f F̃ + k_c C q̇ + k_m M q̈̂.

    Args:
        generated: the arm's recursion, ``Chain.dynamics`` (``gravity_list``, ``inverse_dynamics_list``).
        params: the arm's ChainParameters (its friction: viscous, coulomb, coulomb_velocity (n,)).
    """
    viscous, coulomb = params.viscous, params.coulomb
    n = len(q)
    zeros = [0.0] * n
    gravity = generated.gravity_list(q)
    tau = [gains.gravity * g for g in gravity]
    if gains.friction:
        tau = [t + gains.friction * f for t, f in zip(tau, smooth_friction(qd, viscous, coulomb, gains.friction_band))]
    if gains.coriolis:
        with_velocity = generated.inverse_dynamics_list(q, qd, zeros)
        friction = model_friction(qd, viscous, coulomb, params.coulomb_velocity)
        tau = [t + gains.coriolis * (u - g - f) for t, u, g, f in zip(tau, with_velocity, gravity, friction)]
    if gains.inertia:
        inertial = generated.inverse_dynamics_list(q, zeros, qdd_hat)
        tau = [t + gains.inertia * (p - g) for t, p, g in zip(tau, inertial, gravity)]
    return tau


def compensation_torques(chain, q: np.ndarray, qd: np.ndarray, qdd_hat: np.ndarray,
                         gains: CompensationGains) -> np.ndarray:
    """:func:`compensation_torque` for N samples of one arm at once (replay): q, qd, qdd_hat (N, n) → (N, n).

    Args:
        chain: the arm's :class:`~lagrange_dynamics.dynamics.chain.Chain`.
    """
    viscous, coulomb = chain.params.viscous, chain.params.coulomb
    zeros = np.zeros_like(q)
    gravity = chain.gravity_forces(q)
    tau = gains.gravity * gravity
    if gains.friction:
        tau = tau + gains.friction * (viscous * qd + coulomb * np.clip(qd / gains.friction_band, -1.0, 1.0))
    if gains.coriolis:
        friction = friction_torque(qd, viscous, coulomb, chain.params.coulomb_velocity)
        tau = tau + gains.coriolis * (chain.inverse_dynamics(q, qd, zeros) - gravity - friction)
    if gains.inertia:
        tau = tau + gains.inertia * (chain.inverse_dynamics(q, zeros, qdd_hat) - gravity)
    return tau


def wrench_is_fresh(received_ns, now_ns, timeout_ns: int):
    """The force feedback's freshness rule (node and replay): a wrench taken at ``received_ns`` is
    used at ``now_ns`` while ``now_ns − received_ns ≤ timeout_ns`` [ns]; ints or arrays."""
    return np.asarray(now_ns) - np.asarray(received_ns) <= timeout_ns


def force_feedback(chain, q: np.ndarray, wrench: np.ndarray, frame: str, scale: float) -> np.ndarray:
    """s · J(q)ᵀ w, the joint torques that render wrench ``w`` (6,) [N, N m] at the tool point.

    Args:
        chain: the arm (:class:`~lagrange_dynamics.dynamics.chain.Chain`).
        q: (n,) or (N, n) joint positions. frame: ``base`` or ``tool``, the axes of ``w``.
        scale: ``force_feedback_scale``.

    Returns:
        (n,) or (N, n) [N m | N], the node's cycle (one state) and replay (a batch) alike.
    """
    return scale * chain.wrench_torques(q, wrench, frame)  # one state on Python floats, a batch with numpy
