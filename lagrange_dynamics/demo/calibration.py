"""The demo's gravity calibration: the simulated device held still at poses, its holding torques fitted.

What a haptic device's maker does before compensation can render forces faithfully: hold the
device at rest at a set of poses, read the torques that hold it, and fit the gravity parameters
to them (:mod:`lagrange_dynamics.identification.gravity`). Here the device is the demo's plant
(the model with honest errors, :mod:`.plant`), held by a computed-torque PD on the *model*,

    τ = G_model(q) + M_model(q) (K_p (q* − q) − K_d q̇),   K_p = ω², K_d = 2ω (critically damped),

integrated with RK4 from rest at the target until every joint is still (|q̇| below ``still``).
At rest the plant's equations give τ = G_plant(q), whatever the model's error: that pair
(q, τ) is the measurement. The poses: ``count`` random ones within ``spread`` of the home pose,
inside the model's position limits. On a real device the same fit takes recorded holds (the node
has no hold controller yet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.identification.gravity import GravityFit, fit_device_gravity
from lagrange_dynamics.model import DeviceSpec

__all__ = ["Holds", "calibrate_gravity", "hold_poses", "simulate_holds"]


@dataclass(frozen=True)
class Holds:
    """Where the device came to rest (K, n) [rad | m], the torques holding it there (K, n)
    [N m | N], the largest |q̇| left at the end, and the simulated time [s]."""

    q: np.ndarray
    effort: np.ndarray
    residual_speed: float
    seconds: float


def hold_poses(model: Device, home: np.ndarray, count: int, spread: float = 0.6, seed: int = 0) -> np.ndarray:
    """(count, n) poses: home + uniform ±spread [rad] (±spread/5 [m] on prismatic joints), inside the limits."""
    rng = np.random.default_rng(seed)
    scale = np.where(model.revolute, spread, spread / 5.0)
    poses = home + rng.uniform(-1.0, 1.0, (count, model.n)) * scale
    lower, upper = model.position_limits[:, 0], model.position_limits[:, 1]
    return np.clip(poses, lower + 0.05 * scale, upper - 0.05 * scale)


def simulate_holds(plant: Device, model: Device, targets: np.ndarray, omega: float = 20.0, step: float = 0.002,
                   seconds: float = 2.0, still: float = 1e-9) -> Holds:
    """Hold ``plant`` at ``targets`` (K, n) with the PD above until still (module docstring)."""
    kp, kd = omega ** 2, 2.0 * omega
    zero = np.zeros_like(targets)

    def torque(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return model.inverse_dynamics(q, zero, kp * (targets - q) - kd * qd)  # G + M a at q̇ = 0

    def derivative(q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return qd, plant.forward_dynamics(q, qd, effort)

    q, qd = targets.copy(), zero.copy()
    t = 0.0
    while True:
        effort = torque(q, qd)  # held over the step, as a drive would
        k1 = derivative(q, qd, effort)
        k2 = derivative(q + 0.5 * step * k1[0], qd + 0.5 * step * k1[1], effort)
        k3 = derivative(q + 0.5 * step * k2[0], qd + 0.5 * step * k2[1], effort)
        k4 = derivative(q + step * k3[0], qd + step * k3[1], effort)
        q = q + step / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        qd = qd + step / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        t += step
        speed = float(np.abs(qd).max())
        if (t >= seconds and speed < still) or t >= 10 * seconds:
            return Holds(q, torque(q, qd), speed, t)


def calibrate_gravity(plant: Device, model: Device, home: np.ndarray, count: int = 40,
                      seed: int = 0) -> tuple[DeviceSpec, dict[str, GravityFit], Holds]:
    """Holds at ``count`` poses on the plant, then the model's gravity fitted to them."""
    holds = simulate_holds(plant, model, hold_poses(model, home, count, seed=seed))
    spec, fits = fit_device_gravity(model.spec, holds.q, holds.effort)
    return spec, fits, holds
