"""Excitation: a periodic motion whose torques show the base parameters well (Swevers et al. 1997).

Each joint follows a finite Fourier series of ``H`` harmonics of ω_f = 2π f (one period 1/f):

    q_j(t) = q0_j + Σ_l [ a_jl/(ω_f l) sin(ω_f l t) − b_jl/(ω_f l) cos(ω_f l t) ]

with exact q̇, q̈; periodic, so repeated periods average noise and the recording may start at any
period boundary. The quality of a motion is the condition number of the base regressor stacked
over one period (:mod:`.base_parameters`, columns scaled to unit norm: the units of the
parameters should not decide); the coefficients are optimised for it (scipy ``minimize``,
Powell, from the best of several random multi-sines) inside the model's position, velocity and
acceleration limits times a fraction: every candidate is scaled down until it fits. The reached
condition number is reported against the first random multi-sine's. numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from lagrange_dynamics.dynamics.regressor import regressor
from lagrange_dynamics.identification.base_parameters import BaseParameters, base_parameters
from lagrange_dynamics.model import ArmSpec

__all__ = ["FourierExcitation", "condition_number", "optimise_excitation"]


@dataclass
class FourierExcitation:
    """A Fourier-series motion of n joints: ``a``, ``b`` (H, n) [rad/s | m/s], ``q0`` (n,), ``base_hz``."""

    a: np.ndarray
    b: np.ndarray
    q0: np.ndarray
    base_hz: float

    @property
    def period(self) -> float:
        return 1.0 / self.base_hz

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, q̇, q̈ (N, n) at times t (N,) [s]."""
        w = 2 * np.pi * self.base_hz * np.arange(1, self.a.shape[0] + 1)
        s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
        q = self.q0 + s @ (self.a / w[:, None]) - c @ (self.b / w[:, None])
        return q, c @ self.a + s @ self.b, -s @ (self.a * w[:, None]) + c @ (self.b * w[:, None])

    def to_dict(self) -> dict:
        return {"base_hz": self.base_hz, "q0": self.q0.tolist(), "a": self.a.tolist(), "b": self.b.tolist(),
                "form": "q = q0 + sum_l a_l/(w l) sin(w l t) - b_l/(w l) cos(w l t), w = 2 pi base_hz"}


def _bounds(spec: ArmSpec, fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper) positions, |q̇| and |q̈| bounds, times ``fraction`` about the range's middle."""
    lower, upper, velocity, acceleration = [], [], [], []
    for link in spec.links:
        revolute = link.type == "revolute"
        lo, hi = link.position_limits
        lo, hi = (lo if np.isfinite(lo) else (-np.pi if revolute else -0.5)), (hi if np.isfinite(hi) else (np.pi if revolute else 0.5))
        middle, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * fraction
        lower.append(middle - half)
        upper.append(middle + half)
        velocity.append(fraction * (link.velocity_limit if np.isfinite(link.velocity_limit) else (3.0 if revolute else 1.0)))
        acceleration.append(fraction * (link.acceleration_limit if np.isfinite(link.acceleration_limit)
                                        else (30.0 if revolute else 10.0)))
    return np.array(lower), np.array(upper), np.array(velocity), np.array(acceleration)


def _fit_to_limits(motion: FourierExcitation, bounds, samples: int = 2000) -> FourierExcitation:
    """The motion scaled (every coefficient by one factor per joint) to just keep the bounds
    (checked on ``samples`` points of a period: 400 per harmonic at the default)."""
    lower, upper, velocity, acceleration = bounds
    t = np.linspace(0.0, motion.period, samples, endpoint=False)
    q, qd, qdd = motion.sample(t)
    excursion = np.maximum(np.abs(q - motion.q0).max(axis=0), 1e-12)
    room = np.minimum(upper - motion.q0, motion.q0 - lower)
    factor = np.minimum.reduce([room / excursion, velocity / np.maximum(np.abs(qd).max(axis=0), 1e-12),
                                acceleration / np.maximum(np.abs(qdd).max(axis=0), 1e-12)])
    factor *= 0.99  # peaks between the samples
    return FourierExcitation(motion.a * factor, motion.b * factor, motion.q0, motion.base_hz)


def condition_number(spec: ArmSpec, motion: FourierExcitation, base: BaseParameters, samples: int = 100) -> float:
    """cond of the base regressor stacked over one period (columns scaled to unit norm)."""
    t = np.linspace(0.0, motion.period, samples, endpoint=False)
    w = base.regressor(regressor(spec, *motion.sample(t))).reshape(-1, base.count)
    norms = np.linalg.norm(w, axis=0)
    s = np.linalg.svd(w / np.where(norms > 0, norms, 1.0), compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def optimise_excitation(spec: ArmSpec, harmonics: int = 5, base_hz: float = 0.1, fraction: float = 0.5,
                        candidates: int = 8, iterations: int = 300, seed: int = 0, samples: int = 100,
                        q0: np.ndarray | None = None) -> tuple[FourierExcitation, float, float]:
    """(the optimised motion, its condition number, the first random multi-sine's), within the
    model's limits × ``fraction``; ``iterations`` bounds Powell's function evaluations; ``q0`` the
    centre of the motion (default: the middle of the position limits)."""
    rng = np.random.default_rng(seed)
    base = base_parameters(spec)
    bounds = _bounds(spec, fraction)
    n = len(spec.links)
    q0 = 0.5 * (bounds[0] + bounds[1]) if q0 is None else np.asarray(q0, float)

    def motion(x: np.ndarray) -> FourierExcitation:
        a, b = x.reshape(2, harmonics, n)
        return _fit_to_limits(FourierExcitation(a, b, q0, base_hz), bounds)

    def cost(x: np.ndarray) -> float:
        return np.log(condition_number(spec, motion(x), base, samples))

    starts = [rng.uniform(-1.0, 1.0, 2 * harmonics * n) for _ in range(candidates)]
    scores = [cost(x) for x in starts]
    random_condition = float(np.exp(scores[0]))
    best = starts[int(np.argmin(scores))]
    result = minimize(cost, best, method="Powell", options={"maxfev": iterations, "xtol": 1e-3, "ftol": 1e-4})
    x = result.x if result.fun <= min(scores) else best
    found = motion(x)
    return found, condition_number(spec, found, base, samples), random_condition
