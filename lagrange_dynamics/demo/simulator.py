"""Forward simulation of a device: q̈ = M⁻¹ (P − U) (the library's forward dynamics), RK4.

No ROS: the ``lagrange_device_sim`` node steps it from a timer. The applied torque is the commanded
feedforward plus the device's own PD tracking loop, held for the step as a digital joint
controller would (zero-order hold), clamped to the effort limits.
"""

from __future__ import annotations

import numpy as np

from lagrange_dynamics.dynamics.device import Device

__all__ = ["DeviceSimulator", "default_gains"]


def default_gains(device: Device, q: np.ndarray, bandwidth_hz: float = 4.0,
                  damping: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """PD gains (kp [N m/rad], kd [N m s/rad]) per joint from M's diagonal at q: ω = 2π·bandwidth."""
    omega = 2.0 * np.pi * bandwidth_hz
    inertia = np.concatenate([np.diag(chain.mass_matrix(q[device.slices[name]]))
                              for name, chain in device.arms.items()])
    return inertia * omega ** 2, 2.0 * damping * inertia * omega


class DeviceSimulator:
    """State (q, q̇) of every joint of ``device`` (the plant), advanced by :meth:`step`.

    Args:
        device: the plant (see :func:`~lagrange_dynamics.demo.plant.perturbed_spec`).
        q0: (n,) start position, at rest. kp, kd: (n,) PD gains (zeros: no joint controller).
        dt: step [s].
    """

    def __init__(self, device: Device, q0: np.ndarray, kp: np.ndarray, kd: np.ndarray, dt: float = 1e-3) -> None:
        self.device = device
        self.q = np.array(q0, float)
        self.qd = np.zeros(device.n)
        self.kp, self.kd, self.dt = np.asarray(kp, float), np.asarray(kd, float), dt
        self.time = 0.0
        self.applied = np.zeros(device.n)
        self._parts = [(device.slices[name], chain) for name, chain in device.arms.items()]
        self._limit = device.effort_limit

    def acceleration(self, q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> np.ndarray:
        """q̈ = M(q)⁻¹ (P − U(q, q̇)) for every arm (a linear solve per arm)."""
        out = np.empty(self.device.n)
        for part, chain in self._parts:
            out[part] = chain.forward_dynamics(q[part], qd[part], effort[part])
        return out

    def step(self, feedforward: np.ndarray, q_d: np.ndarray | None = None, qd_d: np.ndarray | None = None) -> None:
        """Advance by dt with feedforward (n,) plus PD towards (q_d, q̇_d) when given."""
        effort = np.array(feedforward, float)
        if q_d is not None:
            effort += self.kp * (q_d - self.q) + self.kd * ((qd_d if qd_d is not None else 0.0) - self.qd)
        effort = np.clip(effort, -self._limit, self._limit)
        self.applied = effort
        q, qd, dt = self.q, self.qd, self.dt
        k1v, k1a = qd, self.acceleration(q, qd, effort)
        k2v, k2a = qd + 0.5 * dt * k1a, self.acceleration(q + 0.5 * dt * k1v, qd + 0.5 * dt * k1a, effort)
        k3v, k3a = qd + 0.5 * dt * k2a, self.acceleration(q + 0.5 * dt * k2v, qd + 0.5 * dt * k2a, effort)
        k4v, k4a = qd + dt * k3a, self.acceleration(q + dt * k3v, qd + dt * k3a, effort)
        self.q = q + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self.qd = qd + dt / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        self.time += dt

    def kinetic_energy(self) -> float:
        """Σ over arms of ½ q̇ᵀ M q̇ [J]."""
        return float(sum(chain.kinetic_energy(self.q[self.device.slices[name]], self.qd[self.device.slices[name]])
                         for name, chain in self.device.arms.items()))
