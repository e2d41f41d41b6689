"""A smooth, non-trivial setpoint motion for every joint: sums of sines, faded in.

q_d(t) = q0 + r(t) Σ_k a_k sin(ω_k t + φ_k), with r a quintic fade-in over ``ramp`` seconds
(r, r′, r″ = 0 at t = 0, so a device at rest at q0 starts on the trajectory); q̇_d and q̈_d are the
exact derivatives. Amplitudes stay inside the joints' ranges (revolute ±``amplitude`` rad,
prismatic ±``stroke`` m).
"""

from __future__ import annotations

import numpy as np

from lagrange_dynamics.dynamics.device import Device

__all__ = ["SumOfSines"]


class SumOfSines:
    """Args: device; q0 (n,); amplitude [rad]; stroke [m]; ramp [s]; seed."""

    def __init__(self, device: Device, q0: np.ndarray, amplitude: float = 0.5, stroke: float = 0.06,
                 ramp: float = 1.0, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        n = device.n
        revolute = np.concatenate([chain.params.revolute for chain in device.arms.values()])
        scale = np.where(revolute > 0, amplitude, stroke)
        self.q0 = np.asarray(q0, float)
        self.omega = 2 * np.pi * rng.uniform(0.15, 0.6, (3, n))  # three components per joint
        self.phase = rng.uniform(0, 2 * np.pi, (3, n))
        weights = rng.uniform(0.5, 1.0, (3, n))
        self.amp = scale * weights / weights.sum(axis=0)  # |Σ| ≤ scale
        self.ramp = ramp

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_d, q̇_d, q̈_d at time(s) t [s] since the start: (n,) or (N, n)."""
        t = np.asarray(t, float)
        tt = t[..., None, None]
        s = np.sin(self.omega * tt + self.phase)
        c = np.cos(self.omega * tt + self.phase)
        f = (self.amp * s).sum(-2)
        fd = (self.amp * self.omega * c).sum(-2)
        fdd = (-self.amp * self.omega ** 2 * s).sum(-2)
        x = np.clip(t / self.ramp, 0.0, 1.0)[..., None]
        inside = ((t > 0) & (t < self.ramp))[..., None]
        r = x ** 3 * (10 - 15 * x + 6 * x ** 2)
        rd = np.where(inside, 30 * x ** 2 * (1 - x) ** 2 / self.ramp, 0.0)
        rdd = np.where(inside, 60 * x * (1 - x) * (1 - 2 * x) / self.ramp ** 2, 0.0)
        return self.q0 + r * f, rd * f + r * fd, rdd * f + 2 * rd * fd + r * fdd
